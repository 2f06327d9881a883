"""ManiSkill's shipped Panda motion-planning solutions as keypose experts.

A solution (``mani_skill/examples/motionplanning/panda/solutions/<name>.py``) is a function
``solve(env, seed)`` that resets the env, builds a ``PandaArmMotionPlanningSolver`` and calls
``move_to_pose_with_screw`` / ``move_to_pose_with_RRTConnect`` / ``open_gripper`` /
``close_gripper`` on it, reading the scene between the calls (a grasp computed after the lift,
an insertion refined from where the peg really is). :class:`SolutionKeyposes` runs that function
unchanged, in a worker thread, with the solution's planner class swapped for a recording
subclass: every motion the solution asks for becomes a :class:`~maniskill_dda.actions.Keypose`
(the asked-for TCP pose with the current gripper state; a screw motion, a straight TCP line, longer
than the executor plans as one line is split into straight hops; a gripper change is a keypose at
the current TCP pose), which the caller executes with this project's keypose executor before the
solution goes on. So the solution always reads the state that the executed keyposes left, and the
collector, replay and the evaluator see the same ``env.step`` stream as for any other task.

Only one of the two threads runs at a time (a strict hand-over through two queues); the env is
never touched by both. A dry-run plan (``dry_run=True``, the solutions' search over grasp
yaws) stays the solution's own mplib plan and moves nothing. The solution's ``env.reset``
call is skipped: the env is already reset for the episode by the caller.
"""

from __future__ import annotations

import importlib
import queue
import threading
from collections.abc import Iterator
from types import ModuleType
from typing import Any
from unittest import mock

import numpy as np
from mani_skill.examples.motionplanning.panda.motionplanner import PandaArmMotionPlanningSolver
from mani_skill.utils.structs.pose import to_sapien_pose
from maniskill_dda.tasks.common.motion import straight_hops

from maniskill_dda.actions import Keypose

#: where ManiSkill keeps the Panda solutions (one module per task)
SOLUTIONS_PACKAGE = "mani_skill.examples.motionplanning.panda.solutions"
#: seconds the caller waits for the solution to ask for its next motion (planning takes well under one)
SOLUTION_TIMEOUT_S = 120.0


class _Aborted(BaseException):
    """Raised inside the solution's thread when the caller stops listening (an episode ended early)."""


def solution_module(name: str) -> ModuleType:
    """The shipped solution module `name` (e.g. ``"pick_cube"``)."""
    return importlib.import_module(f"{SOLUTIONS_PACKAGE}.{name}")


class _ResetFreeEnv:
    """What a solution is given as its env: the task env without `reset` (the episode is already set up)."""

    def __init__(self, base) -> None:
        self.unwrapped = base

    def reset(self, *args, **kwargs) -> None:
        return None

    def step(self, action):
        raise RuntimeError("a ManiSkill solution stepped the env itself; only planner calls are supported")


class SolutionKeyposes:
    """One episode of a shipped solution, as a generator of keyposes (see the module docstring).

    ``keyposes()`` may be iterated once. Stopping early (closing the generator, or
    :meth:`abort`) ends the solution's thread at its pending planner call.
    """

    def __init__(self, env, solution: str) -> None:
        self.base = env.unwrapped
        self.module = solution_module(solution)
        self._to_caller: queue.Queue = queue.Queue()
        self._to_solution: queue.Queue = queue.Queue()
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------ the solution's side
    def _planner_class(self) -> type:
        run = self

        class RecordingPlanner(PandaArmMotionPlanningSolver):
            """The solution's planner: plans dry runs itself; hands every real motion to the caller."""

            def __init__(self, env, *args, **kwargs) -> None:
                kwargs.update(debug=False, vis=False, visualize_target_grasp_pose=False, print_env_info=False)
                super().__init__(env, *args, **kwargs)

            def _motion(self, pose, dry_run: bool, plan, straight: bool) -> Any:
                if dry_run:
                    return plan(pose, dry_run=True)
                pose = to_sapien_pose(pose)
                goal = Keypose(pose.p, pose.q, self.gripper_state > 0)
                if not straight:
                    return run._hand_over(goal)
                # A screw motion is a straight TCP line; the executor plans only short moves as one, so a long
                # one is handed over in hops (a tool swung along a joint-space line knocks the cube away).
                tcp = run.tcp_pose()
                result = None
                for hop in straight_hops(tcp[:3], goal.position, tcp[3:], goal.quat, goal.gripper_open):
                    result = run._hand_over(hop)
                return result

            def move_to_pose_with_screw(self, pose, dry_run: bool = False, refine_steps: int = 0):
                return self._motion(pose, dry_run, super().move_to_pose_with_screw, straight=True)

            def move_to_pose_with_RRTConnect(self, pose, dry_run: bool = False, refine_steps: int = 0):
                return self._motion(pose, dry_run, super().move_to_pose_with_RRTConnect, straight=False)

            def move_to_pose_with_RRTStar(self, pose, dry_run: bool = False, refine_steps: int = 0):
                return self._motion(pose, dry_run, super().move_to_pose_with_RRTStar, straight=False)

            def _gripper(self, state: float) -> Any:
                self.gripper_state = state
                tcp = run.tcp_pose()
                return run._hand_over(Keypose(tcp[:3], tcp[3:], state > 0))

            def open_gripper(self, t: int = 6, gripper_state: float | None = None):
                return self._gripper(self.OPEN if gripper_state is None else gripper_state)

            def close_gripper(self, t: int = 6, gripper_state: float | None = None):
                return self._gripper(self.CLOSED if gripper_state is None else gripper_state)

        return RecordingPlanner

    def tcp_pose(self) -> np.ndarray:
        """The TCP's world pose now, [x, y, z, qw, qx, qy, qz]."""
        return self.base.agent.tcp.pose.raw_pose[0].cpu().numpy().astype(np.float64)

    def _hand_over(self, keypose: Keypose) -> tuple:
        """Give `keypose` to the caller and wait until it has been executed; returns what `env.step` would."""
        self._to_caller.put(("keypose", keypose))
        if self._to_solution.get() == "abort":
            raise _Aborted
        return None, 0.0, False, False, self.base.evaluate()

    def _run(self) -> None:
        try:
            with mock.patch.object(self.module, "PandaArmMotionPlanningSolver", self._planner_class()):
                self.module.solve(_ResetFreeEnv(self.base), seed=None, debug=False, vis=False)
        except _Aborted:
            return
        except BaseException as e:  # handed to the caller, which raises it
            self._to_caller.put(("error", e))
            return
        self._to_caller.put(("done", None))

    # ------------------------------------------------------------------ the caller's side
    def keyposes(self) -> Iterator[Keypose]:
        """The solution's keyposes, each computed from the state the previous ones left."""
        if self._thread is not None:
            raise RuntimeError("a SolutionKeyposes runs once; make a new one for the next episode")
        self._thread = threading.Thread(target=self._run, name=f"mdda-{self.module.__name__}", daemon=True)
        self._thread.start()
        try:
            while True:
                try:
                    kind, value = self._to_caller.get(timeout=SOLUTION_TIMEOUT_S)
                except queue.Empty:
                    raise RuntimeError(f"{self.module.__name__} asked for no motion in {SOLUTION_TIMEOUT_S:.0f} s"
                                       ) from None
                if kind == "done":
                    return
                if kind == "error":
                    raise RuntimeError(f"{self.module.__name__}.solve raised {type(value).__name__}: {value}"
                                       ) from value
                yield value
                self._to_solution.put("go")
        finally:
            self.abort()

    def abort(self) -> None:
        """Stop the solution's thread at its pending planner call (nothing if it has ended)."""
        thread = self._thread
        if thread is not None and thread.is_alive():
            self._to_solution.put("abort")
            thread.join(timeout=SOLUTION_TIMEOUT_S)
