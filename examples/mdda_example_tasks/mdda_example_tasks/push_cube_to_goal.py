"""Example-PushCubeToGoal-v1: push a cube, without grasping it, onto the goal disc of the named colour."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import sapien
from maniskill_dda.tasks.common.builders import add_vertical_cylinder, build_box_actor, set_color
from maniskill_dda.tasks.common.motion import straight_hops
from maniskill_dda.tasks.common.named_objects import NamedObject, choices
from maniskill_dda.tasks.common.palette import COLOR_NAMES, rgba
from maniskill_dda.tasks.common.panda_env import ROBOT_BASE
from maniskill_dda.tasks.common.poses import MAX_REACH, down_quat, nearest_symmetric_yaw, place_block, yaw_of
from maniskill_dda.tasks.common.registry import register_task
from maniskill_dda.tasks.rlbench.base import RLBenchMirrorEnv

from maniskill_dda.actions import Keypose

#: the colours a goal can have; the variation is the index of the named one
GOAL_COLOURS: tuple[str, ...] = ("red", "green", "blue", "yellow", "purple", "orange")
NUM_GOALS = 3
CUBE_HALF = 0.022
CUBE_COLOUR = [0.8, 0.8, 0.8, 1.0]
GOAL_RADIUS = 0.045
GOAL_HALF_THICKNESS = 0.001
GOAL_DISTANCE = (0.12, 0.18)  # cube centre to each goal centre at reset (m)
# Between the cube face and the TCP when the closed fingers touch it: half the finger pad depth.
FINGER_HALF_DEPTH = 0.012
BACK_OFF = 0.03  # the push starts this far behind the contact point
PUSH_HEIGHT = 0.02  # TCP height while pushing: the closed fingertips (8.5 mm below it) clear the table
HOVER_HEIGHT = 0.12
# Where cube, goals and the push's start may lie: on the table and reachable top-down at push height.
WORKSPACE_LOW, WORKSPACE_HIGH = np.array([-0.22, -0.28]), np.array([0.16, 0.28])


def push_start(cube_xy: np.ndarray, goal_xy: np.ndarray) -> np.ndarray:
    """Where a push of the cube centre at `cube_xy` towards `goal_xy` starts: behind the cube, on the line."""
    direction = (goal_xy - cube_xy) / np.linalg.norm(goal_xy - cube_xy)
    return cube_xy - (CUBE_HALF + FINGER_HALF_DEPTH + BACK_OFF) * direction


def reachable(xy: np.ndarray) -> bool:
    """Whether the table point `xy` lies in the workspace box and within top-down reach of the robot."""
    return bool(np.all(xy >= WORKSPACE_LOW) and np.all(xy <= WORKSPACE_HIGH)
                and np.linalg.norm(xy - np.asarray(ROBOT_BASE[:2])) <= MAX_REACH)


@register_task("Example-PushCubeToGoal-v1")
class PushCubeToGoalEnv(RLBenchMirrorEnv):
    """
    **Task Description:**
    A grey cube lies on the table between three flat coloured goal discs. The robot must push the cube, with
    its closed gripper and without grasping it, until the cube rests on the disc of the named colour.

    **Randomizations:**
    - the variation (the named colour, one of red, green, blue, yellow, purple, orange) and the instruction
      paraphrase, from the episode seed
    - the colours of the two other discs: two distinct colours of the other five
    - the cube's position, x in [-0.08, 0.04] m and y in [-0.1, 0.1] m, and its yaw in [-pi/4, pi/4] rad
    - the discs: at 0.12-0.18 m from the cube, 120 degrees apart (each turned by up to 0.25 rad), the whole
      layout turned by a random angle, the named disc at a random one of the three places; redrawn until every
      disc and every push's start is reachable

    **Success Conditions:**
    - the cube's centre (xy) lies within the named disc (radius 0.045 m) and the cube rests on the table
    """

    num_variations = len(GOAL_COLOURS)

    @classmethod
    def instructions(cls, variation: int) -> list[str]:
        """Three paraphrases naming the goal's colour."""
        c = GOAL_COLOURS[variation]
        return [
            f"push the cube onto the {c} goal",
            f"slide the cube until it sits on the {c} disc",
            f"move the cube to the {c} circle without picking it up",
        ]

    @classmethod
    def variation_name(cls, variation: int) -> str:
        """The named colour."""
        return GOAL_COLOURS[variation]

    def _load_objects(self, options: dict) -> None:
        self.cube = build_box_actor(self.scene, "cube", [CUBE_HALF] * 3, CUBE_COLOUR,
                                    initial_pose=sapien.Pose(p=[0.0, 0.0, CUBE_HALF]))
        self.goals = []
        for k in range(NUM_GOALS):
            builder = self.scene.create_actor_builder()
            add_vertical_cylinder(builder, GOAL_RADIUS, GOAL_HALF_THICKNESS, CUBE_COLOUR, collision=False)
            builder.initial_pose = sapien.Pose(p=[0.3, 0.1 * k, GOAL_HALF_THICKNESS])
            self.goals.append(builder.build_kinematic(name=f"goal_{k}"))

    def _initialize_task(self, rng: np.random.RandomState, options: dict) -> None:
        others = [c for c in range(len(GOAL_COLOURS)) if c != self.variation]
        colours = [self.variation, *rng.choice(others, NUM_GOALS - 1, replace=False).tolist()]
        order = rng.permutation(NUM_GOALS)  # the named disc takes a random one of the three places
        self.goal_colours = [colours[i] for i in order]
        self.target = int(np.flatnonzero(order == 0)[0])  # the index of the named disc
        cube_yaw = rng.uniform(-np.pi / 4, np.pi / 4)
        for _ in range(1000):
            cube = np.array([rng.uniform(-0.08, 0.04), rng.uniform(-0.1, 0.1)])
            angles = rng.uniform(0, 2 * np.pi) + 2 * np.pi / NUM_GOALS * np.arange(NUM_GOALS) \
                + rng.uniform(-0.25, 0.25, NUM_GOALS)
            radii = rng.uniform(*GOAL_DISTANCE, NUM_GOALS)
            goals = cube + radii[:, None] * np.stack([np.cos(angles), np.sin(angles)], -1)
            if all(reachable(g) and reachable(push_start(cube, g)) for g in goals):
                break
        else:
            raise RuntimeError("could not lay out the cube and the goals within reach")
        self.goal_centres = goals
        for goal, xy, colour in zip(self.goals, goals, self.goal_colours, strict=True):
            goal.set_pose(sapien.Pose(p=[*xy, GOAL_HALF_THICKNESS]))
            set_color(goal, rgba(COLOR_NAMES.index(GOAL_COLOURS[colour])))
        place_block(self.cube, np.array([*cube, CUBE_HALF]), cube_yaw)

    def on_goal(self, goal: int) -> bool:
        """Whether the cube rests on the table with its centre inside disc `goal`."""
        pos, _ = self.pose_of(self.cube)
        inside = np.linalg.norm(pos[:2] - self.goal_centres[goal]) <= GOAL_RADIUS
        return bool(inside and abs(pos[2] - CUBE_HALF) < 0.01)

    def _success(self) -> bool:
        return self.on_goal(self.target)

    def declare_objects(self) -> dict[str, NamedObject]:
        """The three discs by their colour words (the named one the referent), and the cube, which is pushed."""
        discs = {f"{GOAL_COLOURS[c]} goal": [*xy, 0.0] for c, xy in zip(self.goal_colours, self.goal_centres,
                                                                           strict=True)}
        objects = choices(discs, f"{GOAL_COLOURS[self.variation]} goal")
        objects["cube"] = NamedObject(self.pose_of(self.cube)[0])
        return objects

    def expert_keyposes(self) -> Iterator[Keypose]:
        """Close the gripper above a point behind the cube, lower it, push along the line to the goal (and on, by
        what the cube fell short), then lift clear."""
        cube = self.pose_of(self.cube)[0][:2]
        goal = self.goal_centres[self.target]
        direction = (goal - cube) / np.linalg.norm(goal - cube)
        # Fingers closing across the push; of the two such hands (half a turn apart) the one nearer the current
        # wrist angle, so that joint 7 stays inside its limits.
        yaw = nearest_symmetric_yaw(float(np.arctan2(direction[1], direction[0])), np.pi,
                                    yaw_of(self.pose_of(self.agent.tcp)[1]))
        q = down_quat(yaw)
        start = push_start(cube, goal)
        yield Keypose([*start, HOVER_HEIGHT], q, False)
        yield Keypose([*start, PUSH_HEIGHT], q, False)
        end = goal - (CUBE_HALF + FINGER_HALF_DEPTH) * direction
        yield from straight_hops(np.array([*start, PUSH_HEIGHT]), np.array([*end, PUSH_HEIGHT]), q,
                                 gripper_open=False)
        shortfall = float(np.dot(goal - self.pose_of(self.cube)[0][:2], direction))
        tcp = self.tcp_position()
        if shortfall > 0.01:  # a shorter move cannot be planned
            yield Keypose([*(tcp[:2] + shortfall * direction), PUSH_HEIGHT], q, False)
            tcp = self.tcp_position()
        yield Keypose([tcp[0], tcp[1], HOVER_HEIGHT], q, False)


def wrong_outcome(env) -> None:
    """Put the cube, at rest, on the centre of a disc of another colour than the named one."""
    base = env.unwrapped
    wrong = (base.target + 1) % NUM_GOALS
    place_block(base.cube, np.array([*base.goal_centres[wrong], CUBE_HALF]), 0.0)
    hold = base.agent.robot.get_qpos()[0, :7].cpu().numpy()
    for _ in range(5):
        env.step(np.concatenate([hold, [1.0]]).astype(np.float32))
