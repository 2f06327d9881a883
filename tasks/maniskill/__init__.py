"""ManiSkill's own tabletop tasks as a task family (``family="maniskill"``, ids ``MS-<Task>-v1``).

Importing this package registers them. See this folder's README for what is wrapped and why.
"""

from maniskill_dda.tasks.maniskill import tabletop  # noqa: F401  (registers the tasks)
from maniskill_dda.tasks.maniskill.tabletop import TABLETOP_TASKS

#: the family's task ids, in the suite's order
MANISKILL_TABLETOP_TASKS: tuple[str, ...] = tuple(cls.task_id for cls in TABLETOP_TASKS)

__all__ = ["MANISKILL_TABLETOP_TASKS", "TABLETOP_TASKS"]
