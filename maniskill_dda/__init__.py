"""maniskill-dda: 3D Diffuser Actor and baselines on RLBench/CALVIN-mirror ManiSkill tasks.

Importing the package itself is light (no torch, no ManiSkill), so that ``mdda --help`` answers
at once. What registers is importing the two registries:

- ``import maniskill_dda.tasks`` registers every task with ManiSkill and gymnasium, then the
  tasks of other packages (entry points of the group ``maniskill_dda.tasks``) and the modules
  named by ``MDDA_IMPORT``;
- ``import maniskill_dda.policies`` registers every policy, then the policy entry points
  (group ``maniskill_dda.policies``) and the ``MDDA_IMPORT`` modules.

``maniskill_dda.tasks`` and ``maniskill_dda.policies`` are also reachable as attributes of the
package, imported on first use (see :mod:`maniskill_dda.plugins` for out-of-tree modules).
"""

from __future__ import annotations

import importlib
from types import ModuleType

__version__ = "0.1.0"

#: the subpackages imported on first attribute access: importing either registers its kind
_LAZY_SUBPACKAGES = ("tasks", "policies")


def __getattr__(name: str) -> ModuleType:
    """``maniskill_dda.tasks`` / ``maniskill_dda.policies`` without an import statement: imports (and so
    registers) them on first access."""
    if name in _LAZY_SUBPACKAGES:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    """The package's names, the lazily imported subpackages included."""
    return sorted({*globals(), *_LAZY_SUBPACKAGES})
