"""The shared base of every task family: a Panda at a table, one env per process, posed observations on demand.

:class:`PandaTableEnv` holds what the RLBench mirror (`tasks/rlbench/base.py`) and the CALVIN
mirror (`tasks/calvin/base.py`) have in common: the robot and its rest pose, camera-name
validation against the family's ``available_cameras``, rendering only when
``posed_observation()`` asks (``render_every_step=False``), the proprioception layout,
success as the reward, and the pose helpers. A family adds its cameras, its scene and how an
episode starts; a task adds its objects, randomisation, success test and expert.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np
import sapien
import torch
from mani_skill.agents.robots import Panda
from mani_skill.envs.sapien_env import BaseEnv
from maniskill_dda.tasks.common.named_objects import NamedObject, referent_of

from maniskill_dda.actions import Keypose
from maniskill_dda.geometry import grasp_quat
from maniskill_dda.observation import PosedObservation, build_observation

ROBOT_BASE = (-0.615, 0.0, 0.0)
REST_QPOS = np.array([0.0, np.pi / 8, 0.0, -5 * np.pi / 8, 0.0, 3 * np.pi / 4, np.pi / 4, 0.04, 0.04])
# A TCP pointing straight down with the fingers closing along world y.
TOP_DOWN = grasp_quat(np.array([0.0, 0.0, -1.0]), np.array([0.0, 1.0, 0.0]))
# The same grasp turned half a turn about z: the rest pose's own TCP orientation, which
# keeps joint 7 mid-range (TOP_DOWN sits pi away from it in joint 7).
REST_DOWN = grasp_quat(np.array([0.0, 0.0, -1.0]), np.array([0.0, -1.0, 0.0]))
#: Where a hand-mounted camera sits on ``panda_hand``, looking along the TCP's approach axis.
HAND_CAMERA_POSE = sapien.Pose(p=[0.04, 0.0, 0.02], q=[0.7071068, 0.0, -0.7071068, 0.0])


class PandaTableEnv(BaseEnv):
    """Base of every task family (not registered itself).

    Keyword arguments beyond ManiSkill's own:
        cameras: which of the family's ``available_cameras`` to render (default: all).
        render_every_step: if False, `step` returns only the proprio state and cameras
            render only when `posed_observation()` is called (collection and evaluation
            set it False; a camera render costs ~50 ms on a CPU).
        success_every_step: if False, the info of `step` and `reset` carries no
            ``success``: the success test runs only when `evaluate()` is called (the
            bookkeeping it reads, `_track_state`, still runs at every step). The
            evaluator sets it False, since it asks `evaluate()` after each keypose and never
            reads the per-step value, while a contact-based test (``is_grasping``, a
            hung mug) costs about as much as the physics of a step. Collection keeps it
            True: ManiSkill's recorder stores the per-step success in the trajectory.
    """

    SUPPORTED_ROBOTS = ["panda"]
    agent: Panda
    num_variations: int = 1
    #: the benchmark's own variation count where this mirror's differs (None: the same), for `mdda tasks`
    benchmark_variations: int | None = None
    #: the task id whose scene, expert and success test this task shares, asking other variations of it (None:
    #: none). A policy trained on one of the two can be evaluated on the other (`check_policy_fits`).
    variant_of: str | None = None
    #: predictions allowed per evaluation episode (and the expert's keypose budget)
    max_keyposes: int = 25
    #: the share of seeds the scripted expert must solve (the generic tests, `mdda check-task`'s default): 0.9 for
    #: the experts written here; a task whose expert comes from elsewhere states its measured rate
    expert_success_floor: float = 0.9
    #: the cameras a task can render (what the evaluator checks a policy's cameras against)
    available_cameras: tuple[str, ...] = ()
    #: which evaluation episode runner plays this task (maniskill_dda.evaluation.episode.EPISODE_RUNNERS)
    episode_kind: str = "single_instruction"

    def __init__(
        self,
        *args,
        robot_uids: str = "panda",
        cameras: Sequence[str] | None = None,
        render_every_step: bool = True,
        success_every_step: bool = True,
        **kwargs,
    ) -> None:
        cameras = tuple(self.available_cameras if cameras is None else cameras)
        unknown = [c for c in cameras if c not in self.available_cameras]
        if unknown or not cameras:
            raise ValueError(f"unknown camera(s) {unknown or cameras}; choose from {list(self.available_cameras)}")
        if kwargs.get("num_envs", 1) != 1:
            raise ValueError(f"{type(self).__name__} runs one environment per process (num_envs=1)")
        self.cameras = cameras
        self.render_every_step = render_every_step
        self.success_every_step = success_every_step
        self.instruction = ""
        # Set by the expert runner: robot kinematics (PandaIK) and a joint-state getter, so an
        # expert can choose among equivalent grasps the one the arm can actually execute.
        self.kinematics = None
        self.joint_state = None
        kwargs.setdefault("control_mode", "pd_joint_pos")
        kwargs.setdefault("sim_backend", "physx_cpu")
        super().__init__(*args, robot_uids=robot_uids, **kwargs)

    @classmethod
    def check_variation(cls, variation: int) -> int:
        """Validate a variation index, raising a ValueError that names the valid range."""
        if not isinstance(variation, (int, np.integer)) or not 0 <= int(variation) < cls.num_variations:
            raise ValueError(
                f"variation {variation!r} is out of range for {cls.__name__}: "
                f"choose an integer in [0, {cls.num_variations - 1}]"
            )
        return int(variation)

    # ------------------------------------------------------------- scene
    def _load_agent(self, options: dict):
        super()._load_agent(options, sapien.Pose(p=list(ROBOT_BASE)))

    def _load_objects(self, options: dict) -> None:
        """Build the task's actors and articulations (once per reconfiguration)."""

    def _build_ground(self) -> None:
        """The floor, well below any table top."""
        from maniskill_dda.tasks.common.builders import add_box

        ground = self.scene.create_actor_builder()
        add_box(ground, [3.0, 3.0, 0.01], [0.35, 0.35, 0.38], pose=sapien.Pose(p=[0, 0, -0.77]))
        ground.initial_pose = sapien.Pose()
        self.ground = ground.build_static(name="ground")

    def _reset_robot(self) -> None:
        """Put the Panda at its base pose and rest configuration."""
        self.agent.robot.set_pose(sapien.Pose(p=list(ROBOT_BASE)))
        self.agent.reset(torch.tensor(REST_QPOS, dtype=torch.float32)[None])

    # ------------------------------------------------------------- episodes
    @property
    def rng(self) -> np.random.RandomState:
        """The episode's numpy RNG (seeded by the reset seed)."""
        return self._episode_rng

    def _initialize_task(self, rng: np.random.RandomState, options: dict) -> None:
        """Randomise the scene from `rng` (seeded from the episode seed)."""
        raise NotImplementedError

    # ------------------------------------------------------------- success
    def _success(self) -> bool:
        """Whether the current state solves the current instruction."""
        raise NotImplementedError

    def evaluate(self) -> dict:
        """ManiSkill's evaluation: the bookkeeping brought up to date, then the success test."""
        self._track_state()
        return dict(success=torch.tensor([bool(self._success())], device=self.device))

    def _track_state(self) -> None:
        """Per-step bookkeeping that the success test reads (an order of presses, a chain's progress).

        Runs at every step and reset whether or not the success test does, so skipping the test
        (``success_every_step=False``) changes no outcome, and before every `evaluate()`. It must
        be idempotent: `evaluate()` after a step runs it again in the same state."""

    def get_info(self) -> dict:
        if self.success_every_step:
            return super().get_info()  # it calls evaluate(), which tracks the state once
        self._track_state()
        return dict(elapsed_steps=self.elapsed_steps)

    def compute_dense_reward(self, obs, action, info):
        return (info["success"] if "success" in info else self.evaluate()["success"]).float()

    def compute_normalized_dense_reward(self, obs, action, info):
        return self.compute_dense_reward(obs, action, info)

    # ------------------------------------------------------------- observations
    def get_obs(self, info: dict | None = None, unflattened: bool = False):
        if not self.render_every_step and self._obs_mode not in ("none", "state", "state_dict"):
            # Skip the cameras between decision points; see `posed_observation`.
            if info is None:
                info = self.get_info()
            return self._get_obs_state_dict(info)
        return super().get_obs(info, unflattened)

    def render_sensors(self) -> tuple[dict, dict]:
        """Render every camera now: (sensor_data, sensor_param) in ManiSkill's layout."""
        if self._obs_mode in ("none", "state", "state_dict"):
            raise RuntimeError(
                f"obs_mode '{self._obs_mode}' has no cameras; create the env with obs_mode='rgb+depth+segmentation'"
            )
        return self._get_obs_sensor_data(), self.get_sensor_params()

    def proprio_state(self) -> np.ndarray:
        """[x, y, z, qw, qx, qy, qz, gripper openness] of the TCP now."""
        pose = self.agent.tcp.pose.raw_pose[0].cpu().numpy()
        q = self.agent.robot.get_qpos()[0].cpu().numpy()
        openness = float(np.clip((q[7] + q[8]) / 0.08, 0.0, 1.0))
        return np.concatenate([pose, [openness]]).astype(np.float32)

    def posed_observation(self, proprio_history: np.ndarray | None = None) -> PosedObservation:
        """Render the cameras and build the posed RGB-D observation contract."""
        data, params = self.render_sensors()
        proprio = proprio_history if proprio_history is not None else self.proprio_state()[None]
        return build_observation(data, params, proprio, self.instruction, self.cameras)

    # ------------------------------------------------------------- expert
    def expert_keyposes(self) -> Iterator[Keypose]:
        """The scripted expert: yields keyposes one by one, each computed from the current state."""
        raise NotImplementedError

    # ------------------------------------------------------------- named objects (privileged, for the record)
    def declare_objects(self) -> dict[str, NamedObject] | None:
        """The task's named objects now, by name (see :mod:`maniskill_dda.tasks.common.named_objects`):
        privileged simulator state that the evaluator records at every prediction and never gives a
        policy. None: the task declares none (the evaluator then records no named-object fields)."""
        return None

    def named_objects(self) -> dict[str, np.ndarray]:
        """Each named object's current world points (k, 3; one point for most objects) by name; empty
        when the task declares none."""
        return {name: obj.points for name, obj in (self.declare_objects() or {}).items()}

    def referent(self) -> str | None:
        """The name of the named object that the current instruction's instance word picks, or None
        where the instruction names no particular object."""
        return referent_of(self.declare_objects() or {})

    def grasped(self, objects: dict[str, NamedObject] | None = None) -> tuple[str, object] | None:
        """(name, entity) of the named object the gripper holds now (``agent.is_grasping`` on each
        declared grasp entity, from `objects` or a fresh declaration), or None."""
        objects = self.declare_objects() if objects is None else objects
        for name, obj in (objects or {}).items():
            for entity in obj.grasp_entities:
                if bool(self.agent.is_grasping(entity)[0]):
                    return name, entity
        return None

    # ------------------------------------------------------------- helpers
    def tcp_position(self) -> np.ndarray:
        """Current TCP position (3,)."""
        return self.agent.tcp.pose.p[0].cpu().numpy().astype(np.float64)

    @staticmethod
    def pose_of(entity) -> tuple[np.ndarray, np.ndarray]:
        """(position, wxyz quaternion) of an actor or link, as float64 numpy."""
        raw = entity.pose.raw_pose[0].cpu().numpy().astype(np.float64)
        return raw[:3], raw[3:]
