"""ManiSkill's tabletop tasks with a shipped Panda solution, as tasks of this project (ids ``MS-<Task>-v1``).

Each class wraps ManiSkill's own env class (success is its ``evaluate()``), renders the RLBench
mirror's cameras, names its objects and runs ManiSkill's solution as its expert
(:mod:`maniskill_dda.tasks.maniskill.base`). DrawTriangle, DrawSVG and LiftPegUpright are left out:
see this folder's README.
"""

from __future__ import annotations

import numpy as np
import sapien
import torch
from mani_skill.envs.tasks import (
    PegInsertionSideEnv,
    PickCubeEnv,
    PlaceSphereEnv,
    PlugChargerEnv,
    PullCubeEnv,
    PullCubeToolEnv,
    PushCubeEnv,
    StackCubeEnv,
    StackPyramidEnv,
)
from maniskill_dda.tasks.common.named_objects import REFERENT, NamedObject, along, world_points
from maniskill_dda.tasks.maniskill.base import ManiSkillTabletopTask, maniskill_task
from maniskill_dda.tasks.rlbench.base import RLBenchMirrorEnv


def _place(actor, position, quat=None) -> None:
    """Put an actor at a world position (and wxyz orientation; default: its current one), at rest."""
    q = actor.pose.raw_pose[0, 3:].cpu().numpy() if quat is None else np.asarray(quat, dtype=np.float64)
    actor.set_pose(sapien.Pose(p=np.asarray(position, dtype=np.float64), q=q))
    if not getattr(actor, "px_body_type", "dynamic") == "kinematic":
        actor.set_linear_velocity(torch.zeros(1, 3))
        actor.set_angular_velocity(torch.zeros(1, 3))


def _position(entity) -> np.ndarray:
    return entity.pose.p[0].cpu().numpy().astype(np.float64)


def _peg_points(peg, half_length: float) -> np.ndarray:
    """Points along a peg's local x axis, end to end."""
    return world_points(peg, along([-half_length, 0.0, 0.0], [half_length, 0.0, 0.0], 5))


@maniskill_task("MS-PickCube-v1")
class PickCube(ManiSkillTabletopTask, PickCubeEnv, RLBenchMirrorEnv):
    """ManiSkill's PickCube-v1 with the RLBench mirror's cameras.

    **Task Description:**
    Pick up the red cube and move it to the green goal point above the table. Unlike in ManiSkill's
    task the goal sphere is shown to the cameras (ManiSkill hides it and gives its position in the
    state), since the policies here see images only.

    **Randomizations:**
    - the cube's xy position in [-0.1, 0.1]^2 on the table and its z rotation
    - the goal's xy position in [-0.1, 0.1]^2 and its height in [0, 0.3] m above the cube's rest height

    **Success Conditions:**
    - the cube's centre is within 2.5 cm of the goal and the robot is static
    """

    env_class, maniskill_id, solution = PickCubeEnv, "PickCube-v1", "pick_cube"
    _instructions = ("pick up the red cube and move it to the green goal",
                     "lift the red cube to the green point",
                     "grasp the red cube and bring it to the green sphere")

    def _load_scene(self, options: dict) -> None:
        super()._load_scene(options)
        self._hidden_objects.remove(self.goal_site)

    def declare_objects(self) -> dict[str, NamedObject]:
        """The cube (picked up) and the goal point."""
        return {"red cube": NamedObject(world_points(self.cube), REFERENT, self.cube),
                "green goal": NamedObject(world_points(self.goal_site))}

    def set_wrong_outcome(self) -> None:
        """The cube held 8 cm beside the goal."""
        _place(self.cube, _position(self.goal_site) + [0.0, 0.08, 0.0])


@maniskill_task("MS-PushCube-v1")
class PushCube(ManiSkillTabletopTask, PushCubeEnv, RLBenchMirrorEnv):
    """ManiSkill's PushCube-v1 with the RLBench mirror's cameras.

    **Task Description:**
    Push the blue cube forward (away from the robot) onto the red and white target.

    **Randomizations:**
    - the cube's xy position in [-0.1, 0.1]^2 on the table
    - the target is 0.2 m in front of the cube (+x)

    **Success Conditions:**
    - the cube's xy position is within 0.1 m of the target's centre and the cube is on the table
    """

    env_class, maniskill_id, solution = PushCubeEnv, "PushCube-v1", "push_cube"
    _instructions = ("push the blue cube onto the red and white target",
                     "slide the blue cube forward into the target",
                     "push the cube to the red and white circle")

    def declare_objects(self) -> dict[str, NamedObject]:
        """The cube (pushed) and the target."""
        return {"blue cube": NamedObject(world_points(self.obj), REFERENT),
                "target": NamedObject(world_points(self.goal_region))}

    def set_wrong_outcome(self) -> None:
        """The cube pushed sideways, 0.25 m off the target."""
        _place(self.obj, _position(self.goal_region) * [1, 1, 0] + [0.0, 0.25, self.cube_half_size])


@maniskill_task("MS-PullCube-v1")
class PullCube(ManiSkillTabletopTask, PullCubeEnv, RLBenchMirrorEnv):
    """ManiSkill's PullCube-v1 with the RLBench mirror's cameras.

    **Task Description:**
    Pull the blue cube back (towards the robot) onto the red and white target.

    **Randomizations:**
    - the cube's xy position in [-0.1, 0.1]^2 on the table
    - the target is 0.2 m behind the cube (-x)

    **Success Conditions:**
    - the cube's xy position is within 0.1 m of the target's centre
    """

    env_class, maniskill_id, solution = PullCubeEnv, "PullCube-v1", "pull_cube"
    _instructions = ("pull the blue cube onto the red and white target",
                     "drag the blue cube back to the target",
                     "pull the cube towards you onto the red and white circle")

    def declare_objects(self) -> dict[str, NamedObject]:
        """The cube (pulled) and the target."""
        return {"blue cube": NamedObject(world_points(self.obj), REFERENT),
                "target": NamedObject(world_points(self.goal_region))}

    def set_wrong_outcome(self) -> None:
        """The cube pushed away from the target instead (0.4 m in front of it)."""
        _place(self.obj, _position(self.goal_region) * [1, 1, 0] + [0.4, 0.0, self.cube_half_size])


@maniskill_task("MS-StackCube-v1")
class StackCube(ManiSkillTabletopTask, StackCubeEnv, RLBenchMirrorEnv):
    """ManiSkill's StackCube-v1 with the RLBench mirror's cameras.

    **Task Description:**
    Pick up the red cube, stack it on the green cube and let go of it.

    **Randomizations:**
    - both cubes' xy positions on the table (apart from each other) and z rotations

    **Success Conditions:**
    - the red cube is on the green cube (within half a cube), static and not grasped
    """

    env_class, maniskill_id, solution = StackCubeEnv, "StackCube-v1", "stack_cube"
    _instructions = ("stack the red cube on top of the green cube",
                     "put the red cube onto the green cube",
                     "place the red block on the green block")

    def declare_objects(self) -> dict[str, NamedObject]:
        """The red cube (picked up) and the green cube it goes on."""
        return {"red cube": NamedObject(world_points(self.cubeA), REFERENT, self.cubeA),
                "green cube": NamedObject(world_points(self.cubeB))}

    def set_wrong_outcome(self) -> None:
        """The red cube put down beside the green cube."""
        _place(self.cubeA, _position(self.cubeB) + [0.0, 0.06, 0.0])


@maniskill_task("MS-StackPyramid-v1")
class StackPyramid(ManiSkillTabletopTask, StackPyramidEnv, RLBenchMirrorEnv):
    """ManiSkill's StackPyramid-v1 with the RLBench mirror's cameras.

    **Task Description:**
    Put the red cube next to the green cube, then stack the blue cube on top of both.

    **Randomizations:**
    - the three cubes' xy positions on the table (apart from each other) and z rotations

    **Success Conditions:**
    - the blue cube rests on both the red and the green cube (within half a cube), is static, and no cube
      is grasped
    """

    env_class, maniskill_id, solution = StackPyramidEnv, "StackPyramid-v1", "stack_pyramid"
    # the shipped solution solved 47 of 50 held-out seeds; its misses are grasps that close on nothing
    expert_success_floor = 0.8
    _instructions = ("put the red cube next to the green cube and stack the blue cube on top of both",
                     "build a pyramid: the red cube beside the green one, the blue cube on top",
                     "place the red block by the green block, then the blue block on both")

    def declare_objects(self) -> dict[str, NamedObject]:
        """The red cube (moved first), the green cube, the blue cube (stacked on top)."""
        return {"red cube": NamedObject(world_points(self.cubeA), REFERENT, self.cubeA),
                "green cube": NamedObject(world_points(self.cubeB)),
                "blue cube": NamedObject(world_points(self.cubeC), grasp=self.cubeC)}

    def set_wrong_outcome(self) -> None:
        """The blue cube stacked on the red cube alone, the green one left where it was."""
        half = float(self.cube_half_size[2]) if hasattr(self.cube_half_size, "__len__") else float(self.cube_half_size)
        red = _position(self.cubeB) + [0.0, 0.15, 0.0]
        _place(self.cubeA, red)
        _place(self.cubeC, red + [0.0, 0.0, 2 * half])


@maniskill_task("MS-PegInsertionSide-v1")
class PegInsertionSide(ManiSkillTabletopTask, PegInsertionSideEnv, RLBenchMirrorEnv):
    """ManiSkill's PegInsertionSide-v1 with the RLBench mirror's cameras.

    **Task Description:**
    Pick up the peg lying on the table and insert its head sideways into the hole of the box.

    **Randomizations:**
    - the peg's half length in [0.085, 0.125] m and radius in [0.015, 0.025] m (the hole is 3 mm wider)
    - the peg's and the box's xy positions and z rotations on the table

    **Success Conditions:**
    - the peg's head is inside the hole, at least half way in (within 1.5 cm of the box's centre)
    """

    env_class, maniskill_id, solution = PegInsertionSideEnv, "PegInsertionSide-v1", "peg_insertion_side"
    _instructions = ("insert the peg into the hole in the box from the side",
                     "pick up the peg and push it sideways into the box's hole",
                     "put the peg into the side hole of the box")

    def declare_objects(self) -> dict[str, NamedObject]:
        """The peg (picked up; points along its length) and the box's hole."""
        half = float(self.peg_half_sizes[0, 0])
        hole = self.box_hole_pose.p[0].cpu().numpy()
        return {"peg": NamedObject(_peg_points(self.peg, half), REFERENT, self.peg),
                "hole": NamedObject(hole)}

    def set_wrong_outcome(self) -> None:
        """The peg held level in front of the hole, backed out 10 cm along its axis."""
        pose = self.goal_pose * sapien.Pose([-0.1, 0.0, 0.0])
        _place(self.peg, pose.p[0].cpu().numpy(), pose.q[0].cpu().numpy())


@maniskill_task("MS-PlugCharger-v1")
class PlugCharger(ManiSkillTabletopTask, PlugChargerEnv, RLBenchMirrorEnv):
    """ManiSkill's PlugCharger-v1 with the RLBench mirror's cameras.

    **Task Description:**
    Pick up the charger and plug its two prongs into the receptacle on the table.

    **Randomizations:**
    - the charger's xy position and z rotation on the table
    - the receptacle's xy position and z rotation

    **Success Conditions:**
    - the charger is inserted: within 5 mm and 0.2 rad of the receptacle's plugged pose
    """

    env_class, maniskill_id, solution = PlugChargerEnv, "PlugCharger-v1", "plug_charger"
    # the shipped solution solved 39 of 50 held-out seeds (leaderboard/results/oracle_maniskill.json): the push
    # stops 1.3-1.6 cm short where the prongs jam at the receptacle's mouth (tasks/maniskill/README.md)
    expert_success_floor = 0.7
    _instructions = ("plug the charger into the receptacle",
                     "pick up the charger and insert it into the socket",
                     "put the charger's prongs into the receptacle")

    def declare_objects(self) -> dict[str, NamedObject]:
        """The charger (picked up) and the receptacle's plugged pose."""
        return {"charger": NamedObject(world_points(self.charger), REFERENT, self.charger),
                "receptacle": NamedObject(self.goal_pose.p[0].cpu().numpy())}

    def set_wrong_outcome(self) -> None:
        """The charger lined up with the receptacle 5 cm short of it (not pushed in)."""
        pose = self.goal_pose * sapien.Pose([-0.05, 0.0, 0.0])
        _place(self.charger, pose.p[0].cpu().numpy(), pose.q[0].cpu().numpy())


@maniskill_task("MS-PlaceSphere-v1")
class PlaceSphere(ManiSkillTabletopTask, PlaceSphereEnv, RLBenchMirrorEnv):
    """ManiSkill's PlaceSphere-v1 with the RLBench mirror's cameras.

    **Task Description:**
    Pick up the small blue sphere and place it into the shallow bin, then let go.

    **Randomizations:**
    - the bin's position in [0, 0.1] x [-0.1, 0.1]; the sphere's in [-0.1, -0.05] x [-0.1, 0.1]

    **Success Conditions:**
    - the sphere lies in the bin, the robot is static and the gripper is open
    """

    env_class, maniskill_id, solution = PlaceSphereEnv, "PlaceSphere-v1", "place_sphere"
    _instructions = ("place the sphere into the shallow bin",
                     "put the blue ball in the bin",
                     "pick up the sphere and drop it into the bin")

    def declare_objects(self) -> dict[str, NamedObject]:
        """The sphere (picked up) and the bin."""
        return {"sphere": NamedObject(world_points(self.obj), REFERENT, self.obj),
                "bin": NamedObject(world_points(self.bin))}

    def set_wrong_outcome(self) -> None:
        """The sphere put down on the table 8 cm beside the bin."""
        _place(self.obj, _position(self.bin) * [1, 1, 0] + [0.0, 0.08, self.radius])


@maniskill_task("MS-PullCubeTool-v1")
class PullCubeTool(ManiSkillTabletopTask, PullCubeToolEnv, RLBenchMirrorEnv):
    """ManiSkill's PullCubeTool-v1 with the RLBench mirror's cameras.

    **Task Description:**
    The cube is out of the arm's reach: grasp the L-shaped tool, hook it behind the cube and pull the cube
    towards the robot.

    **Randomizations:**
    - the tool's position within the arm's reach, the cube's beyond it (within the tool's), on the table

    **Success Conditions:**
    - the cube's xy position is within 0.6 m of the robot's base
    """

    env_class, maniskill_id, solution = PullCubeToolEnv, "PullCubeTool-v1", "pull_cube_tool"
    _instructions = ("use the L-shaped tool to pull the cube towards you",
                     "grab the hook and drag the cube closer with it",
                     "pull the blue cube in with the L-shaped tool")

    def declare_objects(self) -> dict[str, NamedObject]:
        """The cube (pulled) and the tool (picked up)."""
        return {"cube": NamedObject(world_points(self.cube), REFERENT),
                "tool": NamedObject(world_points(self.l_shape_tool), grasp=self.l_shape_tool)}

    def set_wrong_outcome(self) -> None:
        """The tool pulled back to the robot without the cube, which stays out of reach."""
        _place(self.l_shape_tool, _position(self.l_shape_tool) + [-0.15, 0.0, 0.0])


#: the wrapped tasks, in the order of the suite
TABLETOP_TASKS: tuple[type, ...] = (PickCube, PushCube, PullCube, StackCube, StackPyramid, PegInsertionSide,
                                    PlugCharger, PlaceSphere, PullCubeTool)


def wrong_outcome(env) -> None:
    """Set up a plausible but wrong final state of any task of this module (the generic tests check that it
    is not a success)."""
    env.unwrapped.set_wrong_outcome()
