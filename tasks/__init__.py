"""The custom ManiSkill tasks (importable as `maniskill_dda.tasks`).

Importing this package registers every task with ManiSkill and gymnasium (``import maniskill_dda``
alone does not), then the tasks of other packages: the entry points of the group
``maniskill_dda.tasks`` and the modules named by ``MDDA_IMPORT`` (:mod:`maniskill_dda.plugins`).
"""

from maniskill_dda.tasks import calvin, maniskill, rlbench  # noqa: F401  (registers the tasks)
from maniskill_dda.tasks.common.registry import GYM_MODULE_PREFIX, TASKS, get_task
from maniskill_dda.tasks.suites import SUITES, Suite, get_suite

__all__ = ["TASKS", "get_task", "GYM_MODULE_PREFIX", "SUITES", "Suite", "get_suite"]

# Last, so that a task module of another package finds this package's names bound.
import maniskill_dda.plugins as _plugins  # noqa: E402

_plugins.load_plugins(_plugins.TASK_GROUP)
