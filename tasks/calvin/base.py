"""The base class of the CALVIN-mirror tasks: a Panda at a play desk, a static and a gripper camera.

The robot, its rest pose and the top-down TCP orientations are the RLBench mirror's
(`tasks/common/base.py`), so that the keypose executor, the IK and the pose helpers of
`tasks/common/` serve both families. What differs: the cameras (CALVIN's `static` and
`gripper`, each with its own default size), the desk (its colour comes from the environment
variant), and the episode (a play-table episode is not one fixed instruction; see
`play_table.py`).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np
import sapien
import torch
from mani_skill.agents.robots import Panda
from mani_skill.envs.sapien_env import BaseEnv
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
from maniskill_dda.tasks.common.base import REST_QPOS, ROBOT_BASE, RLBenchMirrorEnv
from maniskill_dda.tasks.common.builders import add_box

from maniskill_dda.actions import Keypose
from maniskill_dda.observation import PosedObservation, build_observation

# The gripper camera sits where the RLBench mirror's wrist camera does: on the hand, looking
# along the TCP's approach axis.
GRIPPER_CAMERA_POSE = sapien.Pose(p=[0.04, 0.0, 0.02], q=[0.7071068, 0.0, -0.7071068, 0.0])


class CalvinMirrorEnv(BaseEnv):
    """Base of the CALVIN-mirror tasks (not registered itself).

    Keyword arguments beyond ManiSkill's own:
        cameras: which of `static`, `gripper` to render (default both).
        static_size / gripper_size: square resolution of each camera (defaults 128 and 84,
            small enough for a 2-core CPU).
        image_size: if given, the resolution of both cameras (what the collection tools pass).
        render_every_step: if False, `step` returns only the proprio state and the cameras
            render only when `posed_observation()` is called.
    """

    SUPPORTED_ROBOTS = ["panda"]
    agent: Panda
    #: the cameras a task can render (what the evaluator checks a policy's cameras against)
    available_cameras: tuple[str, ...] = CALVIN_CAMERAS
    #: which evaluation episode runner plays this task: chains of instructions, built later
    episode_kind: str = "calvin_chain"
    #: predictions allowed per subtask (the expert's keypose budget)
    max_keyposes: int = 25

    def __init__(
        self,
        *args,
        robot_uids: str = "panda",
        cameras: Sequence[str] = CALVIN_CAMERAS,
        static_size: int = STATIC_SIZE,
        gripper_size: int = GRIPPER_SIZE,
        image_size: int | None = None,
        render_every_step: bool = True,
        **kwargs,
    ) -> None:
        cameras = tuple(cameras)
        unknown = [c for c in cameras if c not in CALVIN_CAMERAS]
        if unknown or not cameras:
            raise ValueError(f"unknown camera(s) {unknown or cameras}; choose from {list(CALVIN_CAMERAS)}")
        if image_size is not None:
            static_size = gripper_size = int(image_size)
        for name, size in (("static_size", static_size), ("gripper_size", gripper_size)):
            if int(size) < 16:
                raise ValueError(f"{name} must be at least 16 pixels, got {size}")
        if kwargs.get("num_envs", 1) != 1:
            raise ValueError("CALVIN-mirror tasks run one environment per process (num_envs=1)")
        self.cameras = cameras
        self.camera_sizes = {"static": int(static_size), "gripper": int(gripper_size)}
        self.render_every_step = render_every_step
        self.instruction = ""
        # Set by the expert runner (maniskill_dda.data.expert.run_expert), as for RLBench tasks.
        self.kinematics = None
        self.joint_state = None
        kwargs.setdefault("control_mode", "pd_joint_pos")
        kwargs.setdefault("sim_backend", "physx_cpu")
        super().__init__(*args, robot_uids=robot_uids, **kwargs)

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

    def _load_agent(self, options: dict):
        super()._load_agent(options, sapien.Pose(p=list(ROBOT_BASE)))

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
        add_box(stand, [0.2, 0.2, DESK_THICKNESS / 2], (0.3, 0.3, 0.32, 1.0),
                pose=sapien.Pose(p=[ROBOT_BASE[0] - 0.05, 0.0, -DESK_THICKNESS / 2]))
        stand.initial_pose = sapien.Pose()
        self.stand = stand.build_static(name="robot_stand")
        ground = self.scene.create_actor_builder()
        add_box(ground, [3.0, 3.0, 0.01], [0.35, 0.35, 0.38], pose=sapien.Pose(p=[0, 0, -0.77]))
        ground.initial_pose = sapien.Pose()
        self.ground = ground.build_static(name="ground")
        self._load_objects(options)

    def _load_objects(self, options: dict) -> None:
        """Build the task's actors and articulations (once per reconfiguration)."""

    # ------------------------------------------------------------- episodes
    @property
    def rng(self) -> np.random.RandomState:
        """The episode's numpy RNG (seeded by the reset seed)."""
        return self._episode_rng

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        self.agent.robot.set_pose(sapien.Pose(p=list(ROBOT_BASE)))
        self.agent.reset(torch.tensor(REST_QPOS, dtype=torch.float32)[None])
        self._initialize_task(self._episode_rng, options)

    def _initialize_task(self, rng: np.random.RandomState, options: dict) -> None:
        """Randomise the scene from `rng` (seeded from the episode seed) and pick the instruction."""
        raise NotImplementedError

    # ------------------------------------------------------------- success
    def _success(self) -> bool:
        """Whether the current state solves the current instruction."""
        raise NotImplementedError

    def evaluate(self) -> dict:
        return dict(success=torch.tensor([bool(self._success())], device=self.device))

    def compute_dense_reward(self, obs, action, info):
        return info["success"].float()

    def compute_normalized_dense_reward(self, obs, action, info):
        return info["success"].float()

    # ------------------------------------------------------------- observations
    def get_obs(self, info: dict | None = None, unflattened: bool = False):
        if not self.render_every_step and self._obs_mode not in ("none", "state", "state_dict"):
            # Skip the cameras between decision points; see `posed_observation`.
            if info is None:
                info = self.get_info()
            return self._get_obs_state_dict(info)
        return super().get_obs(info, unflattened)

    # Not RLBench-specific: the RLBench base's own methods, shared rather than rewritten.
    render_sensors = RLBenchMirrorEnv.render_sensors
    proprio_state = RLBenchMirrorEnv.proprio_state
    tcp_position = RLBenchMirrorEnv.tcp_position
    pose_of = staticmethod(RLBenchMirrorEnv.pose_of)

    def posed_observation(self, proprio_history: np.ndarray | None = None) -> PosedObservation:
        """Render the cameras and build the posed RGB-D observation contract (as the RLBench base does)."""
        data, params = self.render_sensors()
        proprio = proprio_history if proprio_history is not None else self.proprio_state()[None]
        return build_observation(data, params, proprio, self.instruction, self.cameras)

    # ------------------------------------------------------------- expert
    def expert_keyposes(self) -> Iterator[Keypose]:
        """The scripted expert of the current instruction: keyposes computed from the current state."""
        raise NotImplementedError
