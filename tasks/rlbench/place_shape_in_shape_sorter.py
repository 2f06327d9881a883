"""RLB-PlaceShapeInShapeSorter-v1: put the named shape through its hole into the shape sorter (RLBench's
place_shape_in_shape_sorter)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import sapien
import torch
from mani_skill.utils.building.actor_builder import ActorBuilder
from maniskill_dda.tasks.common.builders import (
    add_box,
    add_vertical_cylinder,
    material,
    sample_separated_xy_one_by_one,
    yaw_quat,
)
from maniskill_dda.tasks.common.held_object import hold_still, pose_in_tcp, tcp_for_object
from maniskill_dda.tasks.common.motion import straight_hops
from maniskill_dda.tasks.common.named_objects import NamedObject, choices, world_points
from maniskill_dda.tasks.common.panda_env import ROBOT_BASE
from maniskill_dda.tasks.common.poses import down_quat, nearest_symmetric_yaw, place_actor, wrap_angle, yaw_of
from maniskill_dda.tasks.common.registry import register_task
from maniskill_dda.tasks.rlbench.base import RLBenchMirrorEnv

from maniskill_dda.actions import Keypose
from maniskill_dda.geometry import quat_to_matrix

SHAPE_HEIGHT = 0.04
SHAPE_DENSITY = 400.0
CLEARANCE = 0.003  # hole outline beyond the shape's, on every side
CYLINDER_HOLE_SIDES = 16  # the round hole is a regular polygon around the clearance circle
FILL_SLICE = 0.002  # thickness of the plate boxes along a slanted hole edge


def regular_polygon(n: int, circumradius: float, phase: float = 0.0) -> np.ndarray:
    """(n, 2) vertices, counter-clockwise, of a regular polygon centred at the origin."""
    a = phase + 2 * np.pi * np.arange(n) / n
    return circumradius * np.stack([np.cos(a), np.sin(a)], -1)


@dataclass(frozen=True)
class Shape:
    """A sorter shape: its footprint, how it is grasped and how its hole is cut.

    `symmetry` is the footprint's yaw symmetry (0: round). The fingers close along the shape-frame angle
    `closing` (+ k * `grasp_symmetry`); the TCP goes `grasp_offset` along that direction from the centre
    (the triangle is pinched between a face and the opposite vertex, so the middle of that span is off-centre).
    """

    name: str
    kind: str  # "box" | "cylinder" | "prism" | "cross"
    size: float  # box/cross: half side / half arm length; cylinder: radius; prism: circumradius
    color: tuple[float, float, float]
    symmetry: float
    closing: float
    grasp_symmetry: float
    sides: int = 0  # prism
    phase: float = 0.0  # prism: angle of the first vertex
    arm_half_width: float = 0.0  # cross
    grasp_offset: float = 0.0

    def outline(self, grow: float = 0.0) -> np.ndarray:
        """The convex footprint (n, 2), grown outwards by `grow` on every side (box, cylinder, prism)."""
        if self.kind == "box":
            h = self.size + grow
            return np.array([[h, h], [-h, h], [-h, -h], [h, -h]])
        if self.kind == "cylinder":
            n = CYLINDER_HOLE_SIDES
            return regular_polygon(n, (self.size + grow) / np.cos(np.pi / n), np.pi / n)
        inradius = self.size * np.cos(np.pi / self.sides)
        return regular_polygon(self.sides, (inradius + grow) / np.cos(np.pi / self.sides), self.phase)


SHAPES: tuple[Shape, ...] = (
    Shape("cube", "box", 0.02, (0.9, 0.2, 0.15), np.pi / 2, 0.0, np.pi / 2),
    Shape("cylinder", "cylinder", 0.02, (0.2, 0.45, 0.9), 0.0, 0.0, 0.0),
    Shape("triangular prism", "prism", 0.029, (0.15, 0.7, 0.3), 2 * np.pi / 3, 0.0, np.pi / 3, sides=3,
          grasp_offset=0.029 / 4),
    Shape("cross", "cross", 0.026, (0.95, 0.75, 0.1), np.pi / 2, 0.0, np.pi / 2, arm_half_width=0.008),
    Shape("hexagonal prism", "prism", 0.0231, (0.6, 0.25, 0.75), np.pi / 3, np.pi / 6, np.pi / 3, sides=6),
)

# Sorter frame: origin on the table under the centre of the top; the holes lie along local y.
SORTER_HALF = (0.06, 0.19)
SORTER_TOP = 0.10
PLATE = 0.01
WALL = 0.01
HOLE_PITCH = 0.07
CELL_HALF = (0.045, HOLE_PITCH / 2)  # the plate around one hole: x (across the sorter), y (along it)
SORTER_COLOR = (0.55, 0.4, 0.28)
INTERIOR_LOW = np.array([-(SORTER_HALF[0] - WALL), -(SORTER_HALF[1] - WALL), 0.0])
INTERIOR_HIGH = np.array([SORTER_HALF[0] - WALL, SORTER_HALF[1] - WALL, SORTER_TOP - PLATE])

SORTER_X, SORTER_Y, SORTER_YAW = (0.02, 0.08), (-0.05, 0.05), 0.3
SHAPE_LOW, SHAPE_HIGH = np.array([-0.28, -0.26]), np.array([-0.02, 0.26])
SORTER_CLEARANCE = 0.16  # shape centres this far in front of the sorter's centre line: room for the hand
SHAPE_SEPARATION = 0.095
MAX_REACH = 0.76

GRASP_DEPTH = 0.016  # TCP below the shape's top
PRE_GRASP = 0.07
CARRY_GAP = 0.02  # held shape's bottom above the sorter's top while carried over it
INSERT_DEPTH = 0.011  # the shape's bottom below the sorter's top when let go (just through the plate)
RETREAT = 0.08
MAX_RESTING_SPEED = 0.2


def hole_shift(shape: Shape) -> np.ndarray:
    """Where the shape's centre sits in its cell when through the hole: the hole's bounding box is centred."""
    if shape.kind == "cross":
        return np.zeros(2)
    poly = shape.outline(CLEARANCE)
    return -(poly.min(0) + poly.max(0)) / 2


def hole_centre(index: int) -> np.ndarray:
    """Where (sorter frame, on the top face) the centre of shape `index` passes through its hole."""
    shift = hole_shift(SHAPES[index])
    return np.array([shift[0], (index - (len(SHAPES) - 1) / 2) * HOLE_PITCH + shift[1], SORTER_TOP])


# ----------------------------------------------------------------- plate with holes
def _offset_polygon_fill(poly: np.ndarray, cell: tuple[float, float]) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Boxes (centre xy, half sizes xy, yaw) covering the cell [-cx, cx] x [-cy, cy] minus a convex polygon.

    Four strips cover the cell outside the polygon's bounding box; every slanted edge gets one box on its
    outer side covering the part of the bounding box beyond that edge.
    """
    lo, hi = poly.min(0), poly.max(0)
    cx, cy = cell
    boxes = [
        (np.array([(lo[0] - cx) / 2, 0.0]), np.array([(lo[0] + cx) / 2, cy]), 0.0),
        (np.array([(hi[0] + cx) / 2, 0.0]), np.array([(cx - hi[0]) / 2, cy]), 0.0),
        (np.array([(lo[0] + hi[0]) / 2, (lo[1] - cy) / 2]), np.array([(hi[0] - lo[0]) / 2, (lo[1] + cy) / 2]), 0.0),
        (np.array([(lo[0] + hi[0]) / 2, (hi[1] + cy) / 2]), np.array([(hi[0] - lo[0]) / 2, (cy - hi[1]) / 2]), 0.0),
    ]
    corners = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        t = (b - a) / np.linalg.norm(b - a)
        normal = np.array([t[1], -t[0]])  # outward for a counter-clockwise polygon
        if min(abs(normal[0]), abs(normal[1])) < 1e-9:
            continue  # on the bounding box: the strips cover outside it
        d0 = float(a @ normal)
        depth = float((corners @ normal).max()) - d0
        if depth <= 1e-9:
            continue
        # The part of the bounding box beyond this edge, in thin slices parallel to it: the bounding
        # rectangle of a thin slice overshoots the bounding box by little.
        k = int(np.ceil(depth / FILL_SLICE))
        for j in range(k):
            piece = _clip(_clip(corners, -normal, -(d0 + depth * j / k)), normal, d0 + depth * (j + 1) / k)
            if len(piece) < 3:
                continue
            along = piece @ t
            t_lo, t_hi = float(along.min()), float(along.max())
            mid = d0 + depth * (j + 0.5) / k
            centre = normal * mid + t * (t_lo + t_hi) / 2
            half = np.array([depth / k / 2, (t_hi - t_lo) / 2])
            boxes.append((centre, half, float(np.arctan2(normal[1], normal[0]))))
    return boxes


def _clip(poly: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """The part of a convex polygon where p . normal <= offset (Sutherland-Hodgman, one half-plane)."""
    out = []
    for i in range(len(poly)):
        p, q = poly[i], poly[(i + 1) % len(poly)]
        sp, sq = p @ normal - offset, q @ normal - offset
        if sp <= 0:
            out.append(p)
        if sp * sq < 0:
            out.append(p + (q - p) * sp / (sp - sq))
    return np.array(out).reshape(-1, 2)


def _cross_fill(arm: float, width: float, cell: tuple[float, float]) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Boxes covering the cell minus a plus-shaped hole (arm half length `arm`, arm half width `width`)."""
    square = np.array([[arm, arm], [-arm, arm], [-arm, -arm], [arm, -arm]])
    boxes = _offset_polygon_fill(square, cell)
    corner_half = (arm - width) / 2
    for sx in (-1, 1):
        for sy in (-1, 1):
            c = np.array([sx * (width + corner_half), sy * (width + corner_half)])
            boxes.append((c, np.array([corner_half, corner_half]), 0.0))
    return boxes


def hole_fill(shape: Shape) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Plate boxes around the hole of `shape` in its cell (cell-centred frame, hole CLEARANCE wider than it)."""
    if shape.kind == "cross":
        return _cross_fill(shape.size + CLEARANCE, shape.arm_half_width + CLEARANCE, CELL_HALF)
    return _offset_polygon_fill(shape.outline(CLEARANCE) + hole_shift(shape), CELL_HALF)


def build_sorter(scene, name: str = "shape_sorter"):
    """A kinematic hollow box (no floor: the table is its floor) whose top plate has one hole per shape."""
    b = scene.create_actor_builder()
    hx, hy = SORTER_HALF
    wall_h = (SORTER_TOP - PLATE) / 2
    for s in (-1, 1):
        add_box(b, [WALL / 2, hy, wall_h], SORTER_COLOR, sapien.Pose(p=[s * (hx - WALL / 2), 0, wall_h]))
        add_box(b, [hx - WALL, WALL / 2, wall_h], SORTER_COLOR, sapien.Pose(p=[0, s * (hy - WALL / 2), wall_h]))
    z = SORTER_TOP - PLATE / 2
    cx, rows = CELL_HALF[0], len(SHAPES) * CELL_HALF[1]  # the cells span x in [-cx, cx], y in [-rows, rows]
    for s in (-1, 1):
        add_box(b, [(hx - cx) / 2, hy, PLATE / 2], SORTER_COLOR, sapien.Pose(p=[s * (hx + cx) / 2, 0, z]))
        add_box(b, [cx, (hy - rows) / 2, PLATE / 2], SORTER_COLOR, sapien.Pose(p=[0, s * (hy + rows) / 2, z]))
    for i, shape in enumerate(SHAPES):
        cy = (i - (len(SHAPES) - 1) / 2) * HOLE_PITCH
        for centre, half, yaw in hole_fill(shape):
            add_box(b, [half[0], half[1], PLATE / 2], SORTER_COLOR,
                    sapien.Pose(p=[centre[0], cy + centre[1], z], q=yaw_quat(yaw)))
    b.initial_pose = sapien.Pose(p=[0.3, 0.0, 0.0])
    return b.build_kinematic(name=name)


# ----------------------------------------------------------------- shapes
class PrismActorBuilder(ActorBuilder):
    """ManiSkill's actor builder plus upright convex prisms made from a polygon (no mesh file)."""

    def __init__(self) -> None:
        super().__init__()
        self._convex: list[tuple[np.ndarray, float]] = []

    def add_convex_prism(self, outline: np.ndarray, half_height: float, color, density: float) -> None:
        """An upright prism over a convex counter-clockwise `outline` (n, 2), centred on the origin."""
        n = len(outline)
        top = np.concatenate([outline, np.full((n, 1), half_height)], 1)
        bottom = np.concatenate([outline, np.full((n, 1), -half_height)], 1)
        self._convex.append((np.concatenate([top, bottom]).astype(np.float32), density))
        verts, normals, tris = [], [], []

        def face(points, normal):
            k = len(verts)
            verts.extend(points)
            normals.extend([normal] * len(points))
            tris.extend([[k, k + j, k + j + 1] for j in range(1, len(points) - 1)])

        face(list(top), [0.0, 0.0, 1.0])
        face(list(bottom[::-1]), [0.0, 0.0, -1.0])
        for i in range(n):
            j = (i + 1) % n
            e = outline[j] - outline[i]
            face([bottom[i], bottom[j], top[j], top[i]], [e[1] / np.linalg.norm(e), -e[0] / np.linalg.norm(e), 0.0])
        v = np.array(verts, dtype=np.float32)
        self._procedural_shapes.append(sapien.render.RenderShapeTriangleMesh(
            v, np.array(tris, dtype=np.uint32), np.array(normals, dtype=np.float32),
            np.zeros((len(v), 2), dtype=np.float32), material(color)))

    def build_physx_component(self, link_parent=None):
        component = super().build_physx_component(link_parent)
        for vertices, density in self._convex:
            shape = sapien.physx.PhysxCollisionShapeConvexMesh(
                vertices=vertices, scale=np.ones(3, dtype=np.float32), material=sapien.physx.get_default_material())
            shape.set_collision_groups(self.collision_groups)
            shape.set_density(density)
            component.attach(shape)
        return component


def build_shape(scene, index: int):
    """A dynamic shape actor, origin at its centre."""
    s = SHAPES[index]
    b = PrismActorBuilder().set_scene(scene)
    h = SHAPE_HEIGHT / 2
    if s.kind == "box":
        add_box(b, [s.size, s.size, h], s.color, density=SHAPE_DENSITY)
    elif s.kind == "cylinder":
        add_vertical_cylinder(b, s.size, h, s.color, density=SHAPE_DENSITY)
    elif s.kind == "cross":
        add_box(b, [s.size, s.arm_half_width, h], s.color, density=SHAPE_DENSITY)
        add_box(b, [s.arm_half_width, s.size, h], s.color, density=SHAPE_DENSITY)
    else:
        b.add_convex_prism(s.outline(), h, s.color, SHAPE_DENSITY)
    b.initial_pose = sapien.Pose(p=[-0.2, -0.3 + 0.12 * index, h])
    return b.build(name=s.name.replace(" ", "_"))


@register_task("RLB-PlaceShapeInShapeSorter-v1")
class PlaceShapeInShapeSorterEnv(RLBenchMirrorEnv):
    """
    **Task Description:**
    A shape sorter (a hollow box, 0.12 x 0.38 m and 0.10 m tall, with five holes in a row in its top) stands
    on the table and five 4 cm tall shapes lie in front of it: a cube, a cylinder, a triangular prism, a cross
    and a hexagonal prism. The robot must pick up the named shape, turn it to match its hole and put it
    through the hole into the sorter. RLBench's five shapes are a cube, a cylinder, a triangular prism, a star
    and a moon; the star and the moon are replaced by a cross (two boxes) and a hexagonal prism, which can be
    built from primitives and convex prisms without mesh files while keeping one non-convex and one
    many-sided shape.

    **Randomizations:**
    - the variation (the shape, one of 5) and the instruction paraphrase, from the episode seed
    - the sorter's centre, x in [0.02, 0.08] m and y in [-0.05, 0.05] m, and its yaw in [-0.3, 0.3] rad
      (holes along y)
    - the shapes' positions, x in [-0.28, -0.02] m and y in [-0.26, 0.26] m, at least 0.16 m in front of the
      sorter's centre line, at most 0.76 m from the robot base and pairwise at least 0.095 m apart, and their
      yaws

    **Success Conditions:**
    - the named shape's centre lies inside the sorter (between its walls, below its 1 cm top plate) and the
      robot does not grasp it; as in RLBench, which tests the shape against a sensor inside the sorter, the
      way in is not checked (a shape fits only its own hole, except that the cylinder would also fit the
      cube's and the hexagon's holes)
    - every hole is 3 mm wider than its shape on every side (the round hole is a 16-sided polygon around a
      circle 3 mm wider than the cylinder), tight like RLBench's holes: a shape passes only within about 3 mm
      of its hole's centre and, turned, within about 9 degrees (cube), 7 (triangular prism), 6.7 (cross) or
      25 (hexagonal prism) of its hole's orientation
    """

    num_variations = len(SHAPES)

    @classmethod
    def instructions(cls, variation: int) -> list[str]:
        s = SHAPES[variation].name
        return [
            f"put the {s} in the shape sorter",
            f"pick up the {s} and put it in the shape sorter",
            f"place the {s} into its slot in the shape sorter",
            f"slot the {s} into the shape sorter",
        ]

    @classmethod
    def variation_name(cls, variation: int) -> str:
        return SHAPES[variation].name

    def _load_objects(self, options: dict) -> None:
        self.sorter = build_sorter(self.scene)
        self.shapes = [build_shape(self.scene, i) for i in range(len(SHAPES))]

    @property
    def target(self):
        """The named shape's actor."""
        return self.shapes[self.variation]

    def _initialize_task(self, rng: np.random.RandomState, options: dict) -> None:
        centre = np.array([rng.uniform(*SORTER_X), rng.uniform(*SORTER_Y)])
        yaw = rng.uniform(-SORTER_YAW, SORTER_YAW)
        self.sorter.set_pose(sapien.Pose(p=[centre[0], centre[1], 0.0], q=yaw_quat(yaw)))
        forward = np.array([np.cos(yaw), np.sin(yaw)])
        base = np.array(ROBOT_BASE[:2])
        for _ in range(1000):
            xy = rng.uniform(SHAPE_LOW, SHAPE_HIGH, size=(len(SHAPES), 2))
            d = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(len(SHAPES))
            if (d.min() >= SHAPE_SEPARATION and np.all((xy - centre) @ forward <= -SORTER_CLEARANCE)
                    and np.all(np.linalg.norm(xy - base, axis=1) <= MAX_REACH)):
                break
        else:  # a sorter pose that leaves little room: place the shapes one at a time
            xy = sample_separated_xy_one_by_one(
                rng, len(SHAPES), SHAPE_LOW, SHAPE_HIGH, SHAPE_SEPARATION,
                accept=lambda p: (p - centre) @ forward <= -SORTER_CLEARANCE and np.linalg.norm(p - base) <= MAX_REACH)
        yaws = rng.uniform(-np.pi, np.pi, size=len(SHAPES))
        for shape, p, a in zip(self.shapes, xy, yaws, strict=True):
            place_actor(shape, [p[0], p[1], SHAPE_HEIGHT / 2], yaw_quat(a))

    # ------------------------------------------------------------- success
    def to_sorter(self, point: np.ndarray) -> np.ndarray:
        """A world point in the sorter frame."""
        pos, quat = self.pose_of(self.sorter)
        return quat_to_matrix(quat).T @ (np.asarray(point, float) - pos)

    def in_sorter(self, actor) -> bool:
        """Whether the actor's centre lies inside the sorter, below its top plate."""
        local = self.to_sorter(self.pose_of(actor)[0])
        return bool(np.all(local >= INTERIOR_LOW) and np.all(local <= INTERIOR_HIGH))

    def _success(self) -> bool:
        shape = self.target
        return (self.in_sorter(shape) and not bool(self.agent.is_grasping(shape)[0])
                and float(torch.linalg.norm(shape.linear_velocity[0])) <= MAX_RESTING_SPEED)

    def declare_objects(self) -> dict[str, NamedObject]:
        """The five shapes by name (their centres), the named one the referent, each grasped; the shape sorter
        (its holes), which the shape goes through."""
        shapes = {s.name: self.pose_of(actor)[0] for s, actor in zip(SHAPES, self.shapes, strict=True)}
        grasp = {s.name: actor for s, actor in zip(SHAPES, self.shapes, strict=True)}
        objects = choices(shapes, SHAPES[self.variation].name, grasp=grasp)
        objects["shape sorter"] = NamedObject(world_points(self.sorter, [hole_centre(i) for i in range(len(SHAPES))]))
        return objects

    # ------------------------------------------------------------- expert
    def expert_keyposes(self) -> Iterator[Keypose]:
        s = SHAPES[self.variation]
        shape = self.target
        pos, quat = self.pose_of(shape)
        psi = yaw_of(quat)
        sorter_pos, sorter_quat = self.pose_of(self.sorter)
        hole_yaw = yaw_of(sorter_quat)
        # Fingers closing along the shape-frame angle s.closing + k * s.grasp_symmetry (hand yaw = closing angle
        # - pi/2): of those the one nearest the sorter's length, so that the long hand does not reach over the
        # sorter (and nearest the rest orientation, whose fingers close along y).
        if s.grasp_symmetry > 0:
            hand_yaw = nearest_symmetric_yaw(psi + s.closing - np.pi / 2, s.grasp_symmetry, hole_yaw)
        else:
            hand_yaw = hole_yaw
        closing = hand_yaw + np.pi / 2
        direction = np.array([np.cos(closing), np.sin(closing), 0.0])
        if s.grasp_offset:
            # towards the triangle's vertex on this closing line (the opposite side is a face)
            rel = wrap_angle(closing - psi - s.closing)
            nearest_vertex = np.round(rel / s.symmetry) * s.symmetry
            if abs(wrap_angle(rel - nearest_vertex)) > 1e-3:
                direction = -direction
        grasp_q = down_quat(hand_yaw)
        grasp = np.array([pos[0], pos[1], pos[2] + SHAPE_HEIGHT / 2 - GRASP_DEPTH]) + s.grasp_offset * direction
        tcp = self.tcp_position()
        yield from straight_hops(tcp, grasp + [0, 0, PRE_GRASP], self.pose_of(self.agent.tcp)[1], grasp_q, True)
        yield Keypose(grasp, grasp_q, False)
        lift_z = SORTER_TOP + CARRY_GAP + (grasp[2] - (pos[2] - SHAPE_HEIGHT / 2))
        yield Keypose([grasp[0], grasp[1], lift_z], grasp_q, False)
        # Align by how the shape actually sits in the hand.
        tcp_pose = self.pose_of(self.agent.tcp)
        shape_pose = self.pose_of(shape)
        held = pose_in_tcp(tcp_pose, shape_pose)
        sorter_rot = quat_to_matrix(sorter_quat)
        now = yaw_of(shape_pose[1])
        turn = 0.0 if s.symmetry == 0 else nearest_symmetric_yaw(hole_yaw - now, s.symmetry)
        goal_rot = quat_to_matrix(yaw_quat(turn)) @ quat_to_matrix(shape_pose[1])
        hole = sorter_pos + sorter_rot @ hole_centre(self.variation)
        above, place_q = tcp_for_object(hole + [0, 0, CARRY_GAP + SHAPE_HEIGHT / 2], goal_rot, held)
        inserted, _ = tcp_for_object(hole + [0, 0, SHAPE_HEIGHT / 2 - INSERT_DEPTH], goal_rot, held)
        yield from straight_hops(self.tcp_position(), above, tcp_pose[1], place_q, False)
        yield Keypose(inserted, place_q, False)
        yield Keypose(inserted, place_q, True)
        yield Keypose(inserted + [0, 0, RETREAT], place_q, True)


def wrong_outcome(env) -> None:
    """Drop another shape inside the sorter, at rest on the table under the top; the named one stays out."""
    base = env.unwrapped
    wrong = (base.variation + 1) % len(SHAPES)
    pos, quat = base.pose_of(base.sorter)
    spot = pos + quat_to_matrix(quat) @ np.array([0.0, hole_centre(wrong)[1], SHAPE_HEIGHT / 2 + 0.001])
    place_actor(base.shapes[wrong], spot, quat)
    hold_still(env)
