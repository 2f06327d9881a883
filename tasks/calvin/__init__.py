"""CALVIN-mirror tasks: the play desk of CALVIN (environments A-D) and its 34 subtasks.

Importing this package registers `CALVIN-PlayTable-v1` (family "calvin"; see
`maniskill_dda.tasks.common.registry`). If its module fails to import, one line names the file
and the error (`maniskill_dda.plugins.import_reporting`) and the RLBench-mirror tasks still work.
"""

from maniskill_dda.plugins import import_reporting

import_reporting("maniskill_dda.tasks.calvin.play_table", "task module")
