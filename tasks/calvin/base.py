"""The base class of the CALVIN-mirror tasks: a Panda at a play desk, a static and a gripper camera.

The robot, its rest pose, rendering on demand and the observation contract are the shared
:class:`~maniskill_dda.tasks.common.panda_env.PandaTableEnv`, as for the RLBench mirror, so
that the keypose executor, the IK and the pose helpers of `tasks/common/` serve both
families. What differs: the cameras (CALVIN's `static` and `gripper`, each with its own
default size), the desk (its colour comes from the environment variant), and the episode (a
play-table episode is not one fixed instruction; see `play_table.py`).
"""

from __future__ import annotations

from collections.abc import Sequence

import sapien
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from maniskill_dda.tasks.calvin.constants import (
    CALVIN_CAMERAS,
    DESK_THICKNESS,
    DESK_X,
    DESK_Y,
    GRIPPER_SIZE,
    STATIC_EYE,
    STATIC_SIZE,
    STATIC_TARGET,
)
from maniskill_dda.tasks.common.builders import add_box
from maniskill_dda.tasks.common.panda_env import HAND_CAMERA_POSE, ROBOT_BASE, PandaTableEnv

# The gripper camera sits where the RLBench mirror's wrist camera does: on the hand, looking
# along the TCP's approach axis.
GRIPPER_CAMERA_POSE = HAND_CAMERA_POSE
# Half width (y) of the robot's stand: narrow enough that a hand reaching the drawer's knob beside it
# (the drawer hangs under the desk edge at |y| of 0.30-0.37 m) passes above nothing.
STAND_HALF_WIDTH = 0.14


class CalvinMirrorEnv(PandaTableEnv):
    """Base of the CALVIN-mirror tasks (not registered itself).

    Keyword arguments beyond ManiSkill's own:
        cameras: which of `static`, `gripper` to render (default both).
        static_size / gripper_size: square resolution of each camera (defaults 128 and 84,
            small enough for a 2-core CPU).
        image_size: if given, the resolution of both cameras (what the collection tools pass).
        render_every_step: if False, `step` returns only the proprio state and the cameras
            render only when `posed_observation()` is called.
    """

    #: the cameras a task can render (what the evaluator checks a policy's cameras against)
    available_cameras: tuple[str, ...] = CALVIN_CAMERAS
    #: which evaluation episode runner plays this task: chains of instructions (`evaluation/chain_episode.py`)
    episode_kind: str = "calvin_chain"
    #: predictions allowed per subtask (the expert's keypose budget)
    max_keyposes: int = 25
    #: subtasks per evaluated chain (CALVIN: 5)
    chain_length: int = 5
    #: env steps allowed per subtask of a chain (CALVIN: 360)
    max_subtask_steps: int = 360

    def __init__(
        self,
        *args,
        cameras: Sequence[str] = CALVIN_CAMERAS,
        static_size: int = STATIC_SIZE,
        gripper_size: int = GRIPPER_SIZE,
        image_size: int | None = None,
        **kwargs,
    ) -> None:
        if image_size is not None:
            static_size = gripper_size = int(image_size)
        for name, size in (("static_size", static_size), ("gripper_size", gripper_size)):
            if int(size) < 16:
                raise ValueError(f"{name} must be at least 16 pixels, got {size}")
        self.camera_sizes = {"static": int(static_size), "gripper": int(gripper_size)}
        super().__init__(*args, cameras=cameras, **kwargs)

    # ------------------------------------------------------------- scene
    @property
    def _default_sensor_configs(self):
        configs = []
        for name in self.cameras:
            s = self.camera_sizes[name]
            if name == "gripper":
                configs.append(CameraConfig("gripper", GRIPPER_CAMERA_POSE, s, s, fov=1.2, near=0.01, far=3.0,
                                            mount=self.agent.robot.links_map["panda_hand"]))
            else:
                configs.append(CameraConfig("static", sapien_utils.look_at(list(STATIC_EYE), list(STATIC_TARGET)),
                                            s, s, fov=1.0, near=0.01, far=3.0))
        return configs

    @property
    def _default_human_render_camera_configs(self):
        pose = sapien_utils.look_at([0.6, 0.7, 0.8], [-0.1, 0.0, 0.05])
        return CameraConfig("render_camera", pose, 384, 384, fov=1.0, near=0.01, far=10.0)

    def desk_colors(self) -> tuple[Sequence[float], Sequence[float], int]:
        """(desktop colour, trim colour, number of trim stripes) of this environment."""
        return (0.7, 0.55, 0.38, 1.0), (0.45, 0.32, 0.2, 1.0), 3

    def _load_scene(self, options: dict):
        top, trim, stripes = self.desk_colors()
        desk = self.scene.create_actor_builder()
        (x0, x1), (y0, y1) = DESK_X, DESK_Y
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        add_box(desk, [(x1 - x0) / 2, (y1 - y0) / 2, DESK_THICKNESS / 2], top,
                pose=sapien.Pose(p=[cx, cy, -DESK_THICKNESS / 2]))
        # The "texture": thin visual stripes across the desk's back part, a count per variant.
        for k in range(stripes):
            x = x1 - 0.03 - 0.035 * k
            desk.add_box_visual(pose=sapien.Pose(p=[x, cy, 0.0002]), half_size=[0.008, (y1 - y0) / 2, 0.0002],
                                material=sapien.render.RenderMaterial(base_color=list(trim), roughness=0.7))
        for s in (-1, 1):  # edge strips along the sides
            desk.add_box_visual(pose=sapien.Pose(p=[cx, cy + s * ((y1 - y0) / 2 - 0.015), 0.0002]),
                                half_size=[(x1 - x0) / 2, 0.015, 0.0002],
                                material=sapien.render.RenderMaterial(base_color=list(trim), roughness=0.7))
        desk.initial_pose = sapien.Pose()
        self.desk = desk.build_static(name="desk")
        # The robot's own stand, level with the desk, and the floor far below.
        stand = self.scene.create_actor_builder()
        add_box(stand, [0.2, STAND_HALF_WIDTH, DESK_THICKNESS / 2], (0.3, 0.3, 0.32, 1.0),
                pose=sapien.Pose(p=[ROBOT_BASE[0] - 0.05, 0.0, -DESK_THICKNESS / 2]))
        stand.initial_pose = sapien.Pose()
        self.stand = stand.build_static(name="robot_stand")
        self._build_ground()
        self._load_objects(options)

    # ------------------------------------------------------------- episodes
    def _initialize_episode(self, env_idx, options: dict):
        self._reset_robot()
        self._initialize_task(self._episode_rng, options)
