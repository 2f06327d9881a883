"""What this family was checked against: sha256 pins of ManiSkill's solutions, planners and task classes.

The family runs ManiSkill's code unchanged (its task classes, its Panda solutions as experts, the
solutions' planner class under a recording subclass), so a ManiSkill release that moves any of it
can change a task's success test, its scene or its expert. ``pyproject.toml`` pins
``mani-skill==3.0.1``; :func:`changed_pins` says, file by file, what differs from the sources the
family was checked against (the test ``tests/test_maniskill_family.py`` fails on any).
"""

from __future__ import annotations

import hashlib
import inspect
from pathlib import Path

import mani_skill

MANISKILL_VERSION = "3.0.1"

#: task id -> (solution file under the mani_skill package, its sha256, sha256 of the env class's source)
TASK_PINS: dict[str, tuple[str, str, str]] = {
    "MS-PickCube-v1": ("examples/motionplanning/panda/solutions/pick_cube.py",
                       "75f6e26118a66b055927e368a7cd73b28d9974c6cf0181069ca55f8fcb1505ed",
                       "655346dda7b08c85c9846b8d4ef8ee2b8e073a976c24ef746dded7b48b38b4fc"),
    "MS-PushCube-v1": ("examples/motionplanning/panda/solutions/push_cube.py",
                       "1329f2b1e049fe78cc3fbe28f60571a9638eaa80b98f5ac17385d0cc5ba0f444",
                       "bebf0693aa3f26623065904331149089a7425cb860831985b6d8ebaa43e5c1de"),
    "MS-PullCube-v1": ("examples/motionplanning/panda/solutions/pull_cube.py",
                       "ad092f09162355e8c4582dbc9a8ea56c646a8e9f4c7191a3404bf85a9d5f3161",
                       "e411690445806ef2f62f0032f5becc6fe271c4c0fa39c0e5a08e2403ec1fce09"),
    "MS-StackCube-v1": ("examples/motionplanning/panda/solutions/stack_cube.py",
                        "07a818658955f0bf30efc5754ed6cf90eda059ebe7b15ef514717941d0323643",
                        "bf5f2aa393d27c4fb3b8a83049ff46c6cc76070928ef5c1bb9663d541cc8c358"),
    "MS-StackPyramid-v1": ("examples/motionplanning/panda/solutions/stack_pyramid.py",
                           "25c1bc1f2f8c3dd037ea297ad1e6b007bd7ef98c383e6a4f70c0530f625f8cbc",
                           "d521f57169ad1edac8b34e3dbcfef2b4f71c02037e94fe7ae7128cae771f03dc"),
    "MS-PegInsertionSide-v1": ("examples/motionplanning/panda/solutions/peg_insertion_side.py",
                               "930eca2ec45364bb01f6ef8c53f0c03bea6c9a40c96e51b80f2f473509168f56",
                               "9616dca2975c8f8e7dc3d74b5f65268eb06c50fd875f971dd6a5027ea2b7ed2c"),
    "MS-PlugCharger-v1": ("examples/motionplanning/panda/solutions/plug_charger.py",
                          "ad827458539821e2674cde1a2570101bcd6afc1608f1ac66a7c4ec6cdc77eeca",
                          "83a1a4112d16ea573b8eaa93e08ff68fe9bbe36b92e2634f20ea2b3e19cf61ff"),
    "MS-PlaceSphere-v1": ("examples/motionplanning/panda/solutions/place_sphere.py",
                          "a73248cf0a5843767acf71e9c6ccc8553ee608594aca8b79f451c8329d6ec49b",
                          "1d7a6d6825daf884440abfcd77f7ebe05fab861e7e39a5544c7f8d6a2d3611d3"),
    "MS-PullCubeTool-v1": ("examples/motionplanning/panda/solutions/pull_cube_tool.py",
                           "b69af5c4e03c77c1daed7b07843f3bd0f15f7a8884bd9f001d9cbc9f2646664d",
                           "55bb610e0b3718f11f82fd2ceecc1e9f13047fa324cc9a48c18a6a240b5b84dc"),
}

#: the planner classes the solutions build (the recording subclass overrides their motion methods)
PLANNER_PINS: dict[str, str] = {
    "examples/motionplanning/panda/motionplanner.py":
        "9e9fa6b968e3cf555a9c87c4b6d518a000ff3bd8f2203ccae2d86a0d1873d531",
    "examples/motionplanning/two_finger_gripper/motionplanner.py":
        "a4797dfe3f52103c5700b3a006672aa789cb96dfb6f414fd8b7b799c84f47667",
    "examples/motionplanning/base_motionplanner/motionplanner.py":
        "e0ca3ebdde9901e9a7699873941f4c72e9293fcb54f106fdde147201a6d03bfb",
}


def sha256_text(data: bytes | str) -> str:
    """sha256 hex digest of bytes (or UTF-8 text)."""
    return hashlib.sha256(data.encode() if isinstance(data, str) else data).hexdigest()


def _file_sha(relative: str) -> str | None:
    path = Path(mani_skill.__file__).parent / relative
    return sha256_text(path.read_bytes()) if path.is_file() else None


def changed_pins(tasks: dict[str, type]) -> list[str]:
    """One line per pinned source that differs from what the family was checked against (empty: all match).

    `tasks` maps task ids to their classes (each has ``env_class``). Each line names the file or class
    that changed and what to re-check before updating its pin here.
    """
    problems = []
    if mani_skill.__version__ != MANISKILL_VERSION:
        problems.append(f"mani-skill is {mani_skill.__version__}, the family was checked against "
                        f"{MANISKILL_VERSION}: re-check every pin below, then update MANISKILL_VERSION")
    for uid, (solution, solution_sha, class_sha) in TASK_PINS.items():
        if uid not in tasks:
            problems.append(f"{uid} is pinned but not registered: remove its pin or register it")
            continue
        now = _file_sha(solution)
        if now != solution_sha:
            problems.append(f"{uid}: mani_skill/{solution} {'is gone' if now is None else 'changed'}: re-check that "
                            "it still only calls the planner's move_to_pose_* / open_gripper / close_gripper, that "
                            f"the expert still solves the task (benchmarks/expert_success.py --tasks {uid}), then "
                            "update its sha256 in tasks/maniskill/pins.py")
        env_class = tasks[uid].env_class
        source = inspect.getsourcefile(env_class)
        if sha256_text(inspect.getsource(env_class)) != class_sha:
            problems.append(f"{uid}: class {env_class.__qualname__} in {source} changed: re-check its scene, "
                            "randomisation and evaluate() against the wrapper's docstring, instructions and named "
                            "objects (tasks/maniskill/tabletop.py), then update its sha256 in tasks/maniskill/pins.py")
    for uid in sorted(set(tasks) - set(TASK_PINS)):
        problems.append(f"{uid} is registered without a pin: add it to TASK_PINS in tasks/maniskill/pins.py")
    for relative, sha in PLANNER_PINS.items():
        now = _file_sha(relative)
        if now != sha:
            problems.append(f"mani_skill/{relative} {'is gone' if now is None else 'changed'}: re-check the motion "
                            "and gripper methods that RecordingPlanner (tasks/maniskill/solution_expert.py) "
                            "overrides, then update its sha256 in tasks/maniskill/pins.py")
    return problems
