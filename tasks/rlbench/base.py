"""The base class of every RLBench-mirror task: a Panda on a table, four cameras, variations.

A task subclass provides the scene (`_load_objects`), the per-episode randomisation
(`_initialize_task`), the success test (`_success`), its variations (`num_variations`,
`instructions`), a scripted expert (`expert_keyposes`) and its named objects
(`declare_objects`: each object an instruction can name, its world points and its role, the
referent being the one the variation's instance word picks; privileged state that the
evaluator records and never gives a policy, see `tasks/common/named_objects.py`). The robot,
rendering on demand and the observation contract are the shared
:class:`~maniskill_dda.tasks.common.panda_env.PandaTableEnv`;
what is RLBench's lives here: the four cameras, the table, and an episode that is one
variation with one instruction paraphrase.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import sapien
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from maniskill_dda.tasks.common.builders import add_box
from maniskill_dda.tasks.common.panda_env import HAND_CAMERA_POSE, PandaTableEnv

RLBENCH_CAMERAS: tuple[str, ...] = ("front", "left_shoulder", "right_shoulder", "wrist")

_CAMERA_POSES = {
    # eye, look-at target (world frame); the robot stands at x = -0.615 facing +x.
    "front": ([0.75, 0.0, 0.85], [-0.1, 0.0, 0.1]),  # high enough to see over the cabinet
    "left_shoulder": ([-0.35, 0.55, 0.6], [0.1, 0.0, 0.05]),
    "right_shoulder": ([-0.35, -0.55, 0.6], [0.1, 0.0, 0.05]),
}


class RLBenchMirrorEnv(PandaTableEnv):
    """Base of the RLBench-mirror tasks (not registered itself).

    Keyword arguments beyond ManiSkill's own:
        cameras: which of `front`, `left_shoulder`, `right_shoulder`, `wrist` to render.
        image_size: square resolution of every camera (default 128).
        render_every_step: if False, `step` returns only the proprio state and cameras
            render only when `posed_observation()` is called (collection and evaluation
            set it False; a camera render costs ~50 ms on a CPU).

    Reset options: `variation` (int) and `template` (int) pin the variation and the
    instruction paraphrase; otherwise both are drawn from the episode seed.
    """

    #: predictions allowed per evaluation episode (and the expert's keypose budget): the
    #: RLBench protocol's 25 for every RLBench-mirror task
    max_keyposes: int = 25
    available_cameras: tuple[str, ...] = RLBENCH_CAMERAS

    def __init__(
        self,
        *args,
        cameras: Sequence[str] = RLBENCH_CAMERAS,
        image_size: int = 128,
        **kwargs,
    ) -> None:
        if int(image_size) < 16:
            raise ValueError(f"image_size must be at least 16 pixels, got {image_size}")
        self.image_size = int(image_size)
        self.variation = 0
        self.template = 0
        super().__init__(*args, cameras=cameras, **kwargs)

    # ------------------------------------------------------------- variations
    @classmethod
    def instructions(cls, variation: int) -> list[str]:
        """The paraphrase templates of a variation (filled in)."""
        raise NotImplementedError

    @classmethod
    def variation_name(cls, variation: int) -> str:
        """A short human-readable name of a variation."""
        return str(variation)

    # ------------------------------------------------------------- scene
    @property
    def _default_sensor_configs(self):
        s = self.image_size
        configs = []
        for name in self.cameras:
            if name == "wrist":
                configs.append(CameraConfig("wrist", HAND_CAMERA_POSE, s, s, fov=1.2, near=0.01, far=3.0,
                                            mount=self.agent.robot.links_map["panda_hand"]))
            else:
                eye, target = _CAMERA_POSES[name]
                configs.append(CameraConfig(name, sapien_utils.look_at(eye, target), s, s, fov=1.0,
                                            near=0.01, far=3.0))
        return configs

    @property
    def _default_human_render_camera_configs(self):
        pose = sapien_utils.look_at([0.9, 0.7, 0.75], [0.0, 0.0, 0.15])
        return CameraConfig("render_camera", pose, 384, 384, fov=1.0, near=0.01, far=10.0)

    def _load_scene(self, options: dict):
        table = self.scene.create_actor_builder()
        add_box(table, [0.7, 0.8, 0.025], [0.72, 0.62, 0.48], pose=sapien.Pose(p=[-0.1, 0, -0.025]))
        table.initial_pose = sapien.Pose()
        self.table = table.build_static(name="table")
        self._build_ground()
        self._load_objects(options)

    # ------------------------------------------------------------- episodes
    def _initialize_episode(self, env_idx, options: dict):
        rng = self._episode_rng
        # Draw both numbers whether or not options pin them, so the rest of the episode's
        # randomness is identical either way.
        drawn_variation = int(rng.randint(self.num_variations))
        drawn_template = int(rng.randint(1 << 30))
        variation = options.get("variation", drawn_variation)
        self.variation = self.check_variation(variation)
        templates = self.instructions(self.variation)
        template = options.get("template", drawn_template % len(templates))
        if not 0 <= int(template) < len(templates):
            raise ValueError(f"template {template} out of range: variation {self.variation} has {len(templates)}")
        self.template = int(template)
        self.instruction = templates[self.template]
        self._reset_robot()
        self._initialize_task(rng, options)

    def _initialize_task(self, rng: np.random.RandomState, options: dict) -> None:
        """Randomise object poses and colours for the current `self.variation`."""
        raise NotImplementedError
