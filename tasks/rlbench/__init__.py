"""RLBench-mirror tasks, one module per task.

Every public module in this folder is imported here, so adding a task is one file whose
class carries `@register_task(...)`. Modules whose name starts with `_` are skipped
(work in progress).
"""

import importlib
import pkgutil

for _module in pkgutil.iter_modules(__path__):
    if not _module.name.startswith("_"):
        importlib.import_module(f"{__name__}.{_module.name}")
