"""RLBench-mirror tasks, one module per task.

Every public module in this folder is imported here, so adding a task is one file whose
class carries `@register_task(...)`. Modules whose name starts with `_` are skipped
(work in progress). A module that fails to import is reported in one line naming its file
and the error (`maniskill_dda.plugins.import_reporting`); the other tasks stay available.
"""

import pkgutil

from maniskill_dda.plugins import import_reporting

for _module in pkgutil.iter_modules(__path__):
    if not _module.name.startswith("_"):
        import_reporting(f"{__name__}.{_module.name}", "task module")
