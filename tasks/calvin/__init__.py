"""CALVIN-mirror tasks: the play desk of CALVIN (environments A-D) and its 34 subtasks.

Importing this package registers `CALVIN-PlayTable-v1` (family "calvin"; see
`maniskill_dda.tasks.common.registry`).
"""

from maniskill_dda.tasks.calvin import play_table  # noqa: F401  (registers the task)
