"""Policy interface, registry and checkpoint I/O; importing this package registers every policy.

Each policy lives in a module or subpackage that registers itself with
:func:`~maniskill_dda.policies.base.register_policy` on import: here ``diffuser_actor/``
(``3dda``) and ``oracle``, and every subpackage of :mod:`maniskill_dda.baselines`. Both are
discovered with the same loop (public names only; a leading ``_`` marks work in progress),
so adding a policy is adding its folder: no list to edit, no per-policy branch anywhere.
Policies of other packages come in next, when this package is imported: the entry points of the
group ``maniskill_dda.policies`` and the modules named by ``MDDA_IMPORT`` (``mdda --import``; see
:mod:`maniskill_dda.plugins`). ``import maniskill_dda`` alone registers no policy.
"""

import importlib
import pkgutil
from types import ModuleType

_INFRASTRUCTURE = {"base", "checkpoint"}


def discover(package: ModuleType, skip: frozenset[str] = frozenset()) -> list[str]:
    """Import every public module or subpackage of ``package`` (except ``skip``); the names of those imported.

    One that fails to import is reported in one line naming its file and the error
    (:func:`maniskill_dda.plugins.import_reporting`); the other policies stay available.
    """
    from maniskill_dda.plugins import import_reporting

    names = []
    for module in pkgutil.iter_modules(package.__path__):
        if not module.name.startswith("_") and module.name not in skip:
            if import_reporting(f"{package.__name__}.{module.name}", "policy module") is not None:
                names.append(module.name)
    return names


def _register_all() -> None:
    import sys

    from maniskill_dda.plugins import POLICY_GROUP, load_plugins

    discover(sys.modules[__name__], frozenset(_INFRASTRUCTURE))
    discover(importlib.import_module("maniskill_dda.baselines"))
    load_plugins(POLICY_GROUP)


_register_all()
