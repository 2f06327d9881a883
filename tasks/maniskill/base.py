"""The base of the ManiSkill tabletop family: ManiSkill's own task classes behind this project's task contract.

A task of this family is a subclass of ManiSkill's env class (``PickCubeEnv``, ...) with
:class:`ManiSkillTabletopTask` in front of it and :class:`~maniskill_dda.tasks.rlbench.base.RLBenchMirrorEnv`
behind it::

    class PickCube(ManiSkillTabletopTask, PickCubeEnv, RLBenchMirrorEnv): ...

so the MRO takes, in this order, what this family changes (cameras, robot, the episode's
instruction, the expert), everything of ManiSkill's task (its table scene, objects,
randomisation, ``evaluate()``: success is the task's own), and then what the RLBench mirror
offers every task (the four cameras and their image size, variations and instruction
paraphrases, posed observations, proprioception, rendering only on request, named objects).
ManiSkill places the robot at the same base (x = -0.615) and the table top at z = 0 as the
RLBench mirror, so the mirror's four cameras see the same workspace.

The expert is ManiSkill's shipped Panda solution for the task (``solution``, a module of
``mani_skill.examples.motionplanning.panda.solutions``), run through
:class:`~maniskill_dda.tasks.maniskill.solution_expert.SolutionKeyposes`: each motion it asks
for is a keypose of this project's executor.
"""

from __future__ import annotations

from collections.abc import Iterator

import sapien
from mani_skill.envs.sapien_env import BaseEnv
from maniskill_dda.tasks.common.panda_env import ROBOT_BASE
from maniskill_dda.tasks.common.registry import TASKS, register_task
from maniskill_dda.tasks.maniskill.solution_expert import SolutionKeyposes
from maniskill_dda.tasks.rlbench.base import RLBenchMirrorEnv

from maniskill_dda.actions import Keypose

FAMILY = "maniskill"
#: a task of this family is a single-instruction task and may run as long as an RLBench-mirror one
MAX_EPISODE_STEPS = 1500


class ManiSkillTabletopTask:
    """The family's front class (see the module docstring); a task sets `env_class`, `solution`, `_instructions`.

    Keyword arguments are the RLBench mirror's (`cameras`, `image_size`, `render_every_step`,
    `success_every_step`) and ManiSkill's; the robot is always the plain ``panda``.
    """

    #: ManiSkill's task class this task wraps (also its base class)
    env_class: type
    #: ManiSkill's id of the wrapped task ("PickCube-v1")
    maniskill_id: str
    #: the module of ``mani_skill.examples.motionplanning.panda.solutions`` that solves it
    solution: str
    #: paraphrases of the task's one instruction
    _instructions: tuple[str, ...] = ()
    num_variations = 1
    SUPPORTED_ROBOTS = ["panda"]
    # The RLBench mirror's four cameras (ManiSkill's own `base_camera` is replaced).
    _default_sensor_configs = RLBenchMirrorEnv._default_sensor_configs

    def __init__(self, *args, robot_uids: str = "panda", **kwargs) -> None:
        if robot_uids != "panda":
            raise ValueError(f"the ManiSkill tabletop family runs the plain 'panda' robot, "
                             f"got robot_uids={robot_uids!r}; leave robot_uids out")
        self._solution_run: SolutionKeyposes | None = None
        super().__init__(*args, robot_uids=robot_uids, **kwargs)

    # ------------------------------------------------------------- instruction
    @classmethod
    def instructions(cls, variation: int) -> list[str]:
        """The paraphrases of the task's instruction (the family has one variation per task)."""
        cls.check_variation(variation)
        return list(cls._instructions)

    @classmethod
    def variation_name(cls, variation: int) -> str:
        """The wrapped ManiSkill task's id (the only variation)."""
        cls.check_variation(variation)
        return cls.maniskill_id

    # ------------------------------------------------------------- scene
    def _load_agent(self, options: dict, *args, **kwargs) -> None:
        # ManiSkill's tasks pass their base pose (the mirror's ROBOT_BASE) to a `super()` that here is the
        # mirror's, which takes none: load the agent as BaseEnv does, at that pose.
        BaseEnv._load_agent(self, options, sapien.Pose(p=list(ROBOT_BASE)))

    # ------------------------------------------------------------- episodes
    def _initialize_episode(self, env_idx, options: dict) -> None:
        if self._solution_run is not None:  # an expert left running by an episode that ended early
            self._solution_run.abort()
            self._solution_run = None
        self._episode_env_idx = env_idx
        # The mirror's episode start: variation and paraphrase from the seed, then `_initialize_task`.
        RLBenchMirrorEnv._initialize_episode(self, env_idx, options)

    def _reset_robot(self) -> None:
        """Nothing: ManiSkill's table scene puts the robot at its rest pose (with its joint noise)."""

    def _initialize_task(self, rng, options: dict) -> None:
        """ManiSkill's own randomisation of the task."""
        self.env_class._initialize_episode(self, self._episode_env_idx, options)

    def get_info(self) -> dict:
        info = super().get_info()
        if "success" not in info:
            # ManiSkill's observation extras read evaluate()'s keys (e.g. `is_grasped`) at every step.
            info.update(self.evaluate())
        return info

    # ------------------------------------------------------------- expert
    def expert_keyposes(self) -> Iterator[Keypose]:
        """ManiSkill's shipped solution for the task, one keypose per motion it asks for."""
        self._solution_run = SolutionKeyposes(self, self.solution)
        yield from self._solution_run.keyposes()

    def set_wrong_outcome(self) -> None:
        """Set up a plausible but wrong final state (for the test that it is not a success)."""
        raise NotImplementedError


def maniskill_task(uid: str):
    """Class decorator: register a task of this family (``@register_task(uid, family="maniskill")``) and list it
    with the single-instruction tasks (`TASKS`) that `mdda tasks`, collection and evaluation offer."""

    def wrap(cls: type) -> type:
        cls = register_task(uid, max_episode_steps=MAX_EPISODE_STEPS, family=FAMILY)(cls)
        TASKS[uid] = cls
        return cls

    return wrap
