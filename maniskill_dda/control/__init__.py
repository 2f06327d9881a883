"""Executing predictions on the robot: keyposes through mplib, trajectories through IK + TOPPRA."""

from maniskill_dda.control.keypose_executor import ExecutionOutcome, KeyposeExecutor

__all__ = ["ExecutionOutcome", "KeyposeExecutor"]
