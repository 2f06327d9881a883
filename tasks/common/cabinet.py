"""A procedural three-drawer cabinet (top, middle, bottom), built with ManiSkill's ArticulationBuilder.

Cabinet frame: origin on the table at the centre of the footprint, +x points from the
front (the side facing the robot) to the back. Drawers slide along -x.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sapien
from maniskill_dda.tasks.common.builders import add_box, material, yaw_quat
from maniskill_dda.tasks.common.named_objects import NamedObject, choices

from maniskill_dda.geometry import grasp_quat, quat_to_matrix

DRAWER_NAMES = ("top", "middle", "bottom")
# Rotates the local x axis (SAPIEN's cylinder axis) onto y.
X_TO_Y = np.array([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])


@dataclass(frozen=True)
class CabinetGeometry:
    """Dimensions of the cabinet (metres)."""

    depth: float = 0.30
    width: float = 0.36
    plinth: float = 0.12  # keeps the bottom handle high enough for a horizontal Panda hand
    slot: float = 0.10
    wall: float = 0.01
    travel: float = 0.25
    handle_reach: float = 0.05  # how far the handle bar stands off the drawer front

    @property
    def height(self) -> float:
        return self.plinth + 3 * self.slot + 4 * self.wall

    @property
    def inner_width(self) -> float:
        """Outer width of a drawer tray (between the cabinet's side walls, less a running gap)."""
        return self.width - 2 * self.wall - 0.006

    @property
    def tray_depth(self) -> float:
        """Length of a drawer tray along the rail, from the front panel to the back wall's outer face."""
        return self.depth - self.wall - 0.01

    @property
    def tray_height(self) -> float:
        """Nominal height of a drawer tray, from the floor's underside; the walls stop 2 cm short of it."""
        return self.slot - 0.012

    def slot_center_z(self, drawer: int) -> float:
        """Height of the centre of drawer `drawer` (0 = top)."""
        k = 2 - drawer  # count slots from the bottom
        return self.plinth + self.wall + k * (self.slot + self.wall) + self.slot / 2


GEOM = CabinetGeometry()
BODY_COLOR = [0.55, 0.42, 0.3, 1.0]
DRAWER_COLOR = [0.78, 0.66, 0.5, 1.0]
HANDLE_COLOR = [0.2, 0.2, 0.22, 1.0]


def build_cabinet(scene, name: str = "cabinet", g: CabinetGeometry = GEOM):
    """Build the cabinet articulation (fixed base, three prismatic drawers)."""
    ab = scene.create_articulation_builder()
    ab.initial_pose = sapien.Pose(p=[0.3, 0, 0])
    body = ab.create_link_builder()
    body.set_name(f"{name}_body")
    d, w, h, t = g.depth, g.width, g.height, g.wall
    add_box(body, [d / 2, w / 2, g.plinth / 2], BODY_COLOR, sapien.Pose(p=[0, 0, g.plinth / 2]))
    add_box(body, [d / 2, w / 2, t / 2], BODY_COLOR, sapien.Pose(p=[0, 0, h - t / 2]))
    for s in (-1, 1):
        add_box(body, [d / 2, t / 2, h / 2], BODY_COLOR, sapien.Pose(p=[0, s * (w / 2 - t / 2), h / 2]))
    add_box(body, [t / 2, w / 2, h / 2], BODY_COLOR, sapien.Pose(p=[d / 2 - t / 2, 0, h / 2]))
    for k in range(1, 3):  # shelves between the slots
        z = g.plinth + k * (g.slot + t) + t / 2
        add_box(body, [d / 2, w / 2, t / 2], BODY_COLOR, sapien.Pose(p=[0, 0, z]))
    add_box(body, [d / 2, w / 2, t / 2], BODY_COLOR, sapien.Pose(p=[0, 0, g.plinth + t / 2]))

    inner_w, tray_d, tray_h = g.inner_width, g.tray_depth, g.tray_height
    for i, dname in enumerate(DRAWER_NAMES):
        link = ab.create_link_builder(body)
        link.set_name(f"{name}_drawer_{dname}")
        # Drawer frame: at the centre of its front panel; tray extends towards +x.
        add_box(link, [0.008, inner_w / 2 + 0.002, g.slot / 2 - 0.002], DRAWER_COLOR, sapien.Pose(p=[0, 0, 0]))
        add_box(link, [tray_d / 2, inner_w / 2, 0.004], DRAWER_COLOR,
                sapien.Pose(p=[tray_d / 2, 0, -tray_h / 2 + 0.004]))
        for s in (-1, 1):
            add_box(link, [tray_d / 2, 0.004, tray_h / 2 - 0.01], DRAWER_COLOR,
                    sapien.Pose(p=[tray_d / 2, s * (inner_w / 2 - 0.004), -0.01]))
        add_box(link, [0.004, inner_w / 2, tray_h / 2 - 0.01], DRAWER_COLOR,
                sapien.Pose(p=[tray_d - 0.004, 0, -0.01]))
        # Handle: a horizontal bar along y on two posts, standing off the front.
        r = g.handle_reach
        # A round bar: the pinch holds whatever the approach pitch.
        bar = link
        bar.add_cylinder_collision(pose=sapien.Pose(p=[-r, 0, 0], q=X_TO_Y), radius=0.009, half_length=0.065)
        bar.add_cylinder_visual(pose=sapien.Pose(p=[-r, 0, 0], q=X_TO_Y), radius=0.009, half_length=0.065,
                                material=material(HANDLE_COLOR))
        for s in (-1, 1):
            add_box(link, [r / 2, 0.008, 0.008], HANDLE_COLOR, sapien.Pose(p=[-r / 2, s * 0.052, 0]))
        front_x = -d / 2 - 0.008
        link.set_joint_name(f"{name}_joint_{dname}")
        link.set_joint_properties(
            "prismatic",
            limits=[[0.0, g.travel]],
            # The joint's x axis points to -x of the cabinet: positive q opens the drawer.
            pose_in_parent=sapien.Pose(p=[front_x, 0, g.slot_center_z(i)], q=[0, 0, 0, 1]),
            pose_in_child=sapien.Pose(q=[0, 0, 0, 1]),
            friction=0.0,
            damping=5.0,
        )
    return ab.build(name=name, fix_root_link=True)


def place_cabinet(cabinet, x: float, y: float, yaw: float) -> None:
    """Put the cabinet at (x, y) on the table, rotated by `yaw`, with every drawer closed."""
    cabinet.set_pose(sapien.Pose(p=[x, y, 0.0], q=yaw_quat(yaw)))
    cabinet.set_qpos(np.zeros(3, dtype=np.float32)[None])
    cabinet.set_qvel(np.zeros(3, dtype=np.float32)[None])


def drawer_link(cabinet, drawer: int):
    """The link of drawer `drawer` (0 = top)."""
    return cabinet.links_map[f"{cabinet.name}_drawer_{DRAWER_NAMES[drawer]}"]


def drawer_qpos(cabinet, drawer: int) -> float:
    """How far drawer `drawer` is open (metres)."""
    return float(cabinet.get_qpos()[0, drawer].item())


def tray_interior(g: CabinetGeometry = GEOM) -> tuple[np.ndarray, np.ndarray]:
    """Corners (low, high) of the inside of a drawer's tray in its link frame, from the floor to the wall tops.

    The link frame is at the centre of the drawer front; the tray extends towards +x. The
    front panel is 0.016 m thick, the floor and the walls 0.008 m.
    """
    low = np.array([0.008, -(g.inner_width / 2 - 0.008), -g.tray_height / 2 + 0.008])
    high = np.array([g.tray_depth - 0.008, g.inner_width / 2 - 0.008, g.tray_height / 2 - 0.02])
    return low, high


def drawer_to_world(cabinet, drawer: int, local: np.ndarray) -> np.ndarray:
    """World position of a point given in the link frame of drawer `drawer`."""
    raw = drawer_link(cabinet, drawer).pose.raw_pose[0].cpu().numpy().astype(np.float64)
    return raw[:3] + quat_to_matrix(raw[3:]) @ np.asarray(local, dtype=np.float64)


def world_to_drawer(cabinet, drawer: int, point: np.ndarray) -> np.ndarray:
    """A world point expressed in the link frame of drawer `drawer`."""
    raw = drawer_link(cabinet, drawer).pose.raw_pose[0].cpu().numpy().astype(np.float64)
    return quat_to_matrix(raw[3:]).T @ (np.asarray(point, dtype=np.float64) - raw[:3])


def in_tray(cabinet, drawer: int, point: np.ndarray, g: CabinetGeometry = GEOM) -> bool:
    """Whether a world point lies inside the tray of drawer `drawer` (see `tray_interior`)."""
    low, high = tray_interior(g)
    local = world_to_drawer(cabinet, drawer, point)
    return bool(np.all(local >= low) and np.all(local <= high))


def handle_grasp_frame(cabinet, drawer: int, g: CabinetGeometry = GEOM) -> tuple[np.ndarray, np.ndarray]:
    """(handle bar centre, inward direction) in the world frame for drawer `drawer`."""
    raw = drawer_link(cabinet, drawer).pose.raw_pose[0].cpu().numpy().astype(np.float64)
    rot = quat_to_matrix(raw[3:])
    # The drawer frame is parallel to the cabinet frame: its +x points inward.
    inward = rot[:, 0]
    centre = raw[:3] - inward * g.handle_reach
    return centre, inward


def handle_grasp_quat(handle: np.ndarray, inward: np.ndarray, pitch: float) -> np.ndarray:
    """TCP orientation for grasping a horizontal handle bar, fingers closing vertically.

    The approach points `inward`, pitched down by `pitch` radians (the round bar does not
    care): above ~0.2 m the Panda cannot keep its hand level that far forward within its
    joint limits.
    """
    approach = np.cos(pitch) * inward + np.sin(pitch) * np.array([0.0, 0.0, -1.0])
    return grasp_quat(approach, np.array([0.0, 0.0, -1.0]))


def choose_handle_pitch(handle: np.ndarray, inward: np.ndarray, standoff: float, pull: float,
                        kinematics=None, joint_state=None) -> float:
    """Pick the approach pitch for: pre-grasp `standoff` m in front, a straight approach, a straight pull.

    Without kinematics: a height rule. With them (PandaIK and the current joints) the moves
    are replayed by IK, as the executor will run them: the pre-grasp solved from the current
    joints, then both straight lines in 2 cm steps, each warm-started from the last. The
    first candidate pitch with no IK failure and no branch jump wins.
    """
    default = float(np.clip((handle[2] - 0.2) / 0.2 * 0.4, 0.0, 0.4))
    if kinematics is None:
        return default
    # Offsets towards the robot along the rail: pre-grasp, down to the handle, out to the pull.
    line = np.concatenate([np.arange(standoff, 0.0, -0.02), np.arange(0.0, pull, 0.02), [pull]])
    for pitch in (default, 0.2, 0.0, 0.1, 0.3, 0.4):
        q = handle_grasp_quat(handle, inward, pitch)
        cur = kinematics.solve(np.concatenate([handle - line[0] * inward, q]), joint_state())
        for d in line[1:]:
            if cur is None:
                break
            nxt = kinematics.solve(np.concatenate([handle - d * inward, q]), cur, restarts=False)
            cur = None if nxt is None or np.abs(nxt[:7] - cur[:7]).max() > 0.3 else nxt
        if cur is not None:
            return pitch
    return default


def drawer_objects(cabinet, drawer: int, g: CabinetGeometry = GEOM) -> dict[str, NamedObject]:
    """The three drawers as named objects ("top drawer", ...), the named `drawer` the referent: each has two
    points, the centre of its handle bar (where a hand grasps it) and of its tray (where an item goes), and a
    grasp of its handle holds the drawer's link."""
    low, high = tray_interior(g)
    names = [f"{name} drawer" for name in DRAWER_NAMES]
    points = {name: np.stack([handle_grasp_frame(cabinet, i, g)[0], drawer_to_world(cabinet, i, (low + high) / 2)])
              for i, name in enumerate(names)}
    return choices(points, names[drawer], grasp={name: drawer_link(cabinet, i) for i, name in enumerate(names)})
