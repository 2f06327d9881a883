"""The custom ManiSkill tasks (importable as `maniskill_dda.tasks`).

Importing this package registers every task with ManiSkill and gymnasium.
"""

from maniskill_dda.tasks import calvin, rlbench  # noqa: F401  (registers the tasks)
from maniskill_dda.tasks.common.registry import GYM_MODULE_PREFIX, TASKS, get_task
from maniskill_dda.tasks.suites import SUITES, Suite, get_suite

__all__ = ["TASKS", "get_task", "GYM_MODULE_PREFIX", "SUITES", "Suite", "get_suite"]
