"""Policy interface, registry and checkpoint I/O; importing this package registers every policy.

Each policy lives in a module or subpackage that registers itself with
:func:`~maniskill_dda.policies.base.register_policy` on import: here ``diffuser_actor/``
(``3dda``) and ``oracle``, and every subpackage of :mod:`maniskill_dda.baselines`. Both are
discovered with the same loop (public names only; a leading ``_`` marks work in progress),
so adding a policy is adding its folder: no list to edit, no per-policy branch anywhere.
"""

import importlib
import pkgutil
from types import ModuleType

_INFRASTRUCTURE = {"base", "checkpoint"}


def discover(package: ModuleType, skip: frozenset[str] = frozenset()) -> list[str]:
    """Import every public module or subpackage of ``package`` (except ``skip``); their names."""
    names = []
    for module in pkgutil.iter_modules(package.__path__):
        if not module.name.startswith("_") and module.name not in skip:
            importlib.import_module(f"{package.__name__}.{module.name}")
            names.append(module.name)
    return names


def _register_all() -> None:
    import sys

    discover(sys.modules[__name__], frozenset(_INFRASTRUCTURE))
    discover(importlib.import_module("maniskill_dda.baselines"))


_register_all()
