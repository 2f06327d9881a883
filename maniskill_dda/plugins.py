"""Extending without forking: task and policy modules that live outside this repository.

A module that registers tasks (``@register_task``) or policies (``@register_policy``) when it
is imported reaches every command in one of three ways:

- an installed package declares it as an entry point of the group ``maniskill_dda.tasks`` or
  ``maniskill_dda.policies`` (``[project.entry-points."maniskill_dda.tasks"] mine = "my_pkg.tasks"``);
  the task entry points are imported when ``maniskill_dda.tasks`` is, the policy entry points
  when ``maniskill_dda.policies`` is (``import maniskill_dda`` alone imports neither);
- ``mdda --import MODULE`` (repeatable, anywhere on the command line) imports MODULE, e.g. a
  task file on ``PYTHONPATH``, before the command runs;
- the environment variable ``MDDA_IMPORT`` (module names separated by commas) is imported with
  ``maniskill_dda.tasks`` and with ``maniskill_dda.policies`` (such a module may register
  either). ``mdda --import`` sets it for the command's duration, so the worker processes of
  ``--jobs N`` import the same modules.

A module that fails to import (this repository's own task and policy modules too) costs only
its own tasks or policies: :func:`import_reporting` prints one line naming its file and the
error, keeps it in :data:`IMPORT_FAILURES`, and everything else keeps working.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys
import traceback
from importlib import metadata
from types import ModuleType

__all__ = ["TASK_GROUP", "POLICY_GROUP", "IMPORT_ENV", "IMPORT_FAILURES", "import_reporting", "is_missing",
           "load_entry_points", "load_plugins", "module_file"]

#: entry-point group of modules that register tasks
TASK_GROUP = "maniskill_dda.tasks"
#: entry-point group of modules that register policies
POLICY_GROUP = "maniskill_dda.policies"
#: environment variable: comma-separated modules imported with the package (set by ``mdda --import``)
IMPORT_ENV = "MDDA_IMPORT"
#: one line per module that failed to import in this process, as printed
IMPORT_FAILURES: list[str] = []


def module_file(name: str) -> str:
    """The file module `name` would be imported from, or `name` itself where it cannot be found."""
    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError):
        return name
    return spec.origin if spec is not None and spec.origin not in (None, "built-in", "frozen") else name


def _error_line(error: BaseException, path: str) -> str:
    """`Type: message`, with the line of `path` where it was raised, all on one line."""
    if isinstance(error, SyntaxError):  # its message already names the file and line
        text = f"{type(error).__name__}: {error.msg} (line {error.lineno})"
    else:
        text = f"{type(error).__name__}: {error}"
        lines = [f.lineno for f in traceback.extract_tb(error.__traceback__) if f.filename == path]
        if lines:
            text += f" (line {lines[-1]})"
    return " ".join(text.split())


def _report(line: str) -> None:
    if line not in IMPORT_FAILURES:
        IMPORT_FAILURES.append(line)
        print(line, file=sys.stderr, flush=True)


def import_reporting(name: str, what: str = "module", source: str = "") -> ModuleType | None:
    """Import module `name`; if that fails, report one line naming its file and the error and return None.

    `what` says what the module is for the message ("task module", "policy module"); `source`
    where it was named (an entry point, ``--import``). A module that is not there at all is
    reported the same way, naming the module.
    """
    path = module_file(name)
    try:
        return importlib.import_module(name)
    except Exception as e:  # noqa: BLE001  (any error in one plugin must leave the others working)
        where = f" ({source})" if source else ""
        if is_missing(e, name):
            _report(f"maniskill_dda: warning: skipped {what} '{name}'{where}: {e}; check the name and that its "
                    "folder is on PYTHONPATH (or its package is installed)")
        else:
            _report(f"maniskill_dda: warning: skipped {what} {path}{where}: {_error_line(e, path)}; fix or remove "
                    "the file (everything else still works)")
        return None


def is_missing(error: BaseException, name: str) -> bool:
    """Whether `error` says that module `name` itself (or a package above it) does not exist, rather
    than that something it imports failed."""
    return isinstance(error, ModuleNotFoundError) and error.name is not None and (
        error.name == name or name.startswith(error.name + "."))


def load_entry_points(group: str) -> list[str]:
    """Import the module of every installed entry point of `group`; the names of those that loaded.

    The entry point names a module (``my_pkg.tasks``) or an object in one (``my_pkg.tasks:register``):
    importing the module is what registers its tasks or policies; the object is not called.
    """
    what = "task module" if group == TASK_GROUP else "policy module" if group == POLICY_GROUP else "module"
    loaded = []
    for ep in metadata.entry_points(group=group):
        dist = getattr(ep, "dist", None)
        source = f"entry point '{ep.name} = {ep.value}' of group {group}" + (
            f" from the distribution {dist.name}" if dist is not None else "")
        if import_reporting(ep.module, what, source) is not None:
            loaded.append(ep.name)
    return loaded


def load_plugins(*groups: str) -> None:
    """Import the entry points of `groups` (default: the task and the policy group), then the modules
    named by ``MDDA_IMPORT``.

    ``maniskill_dda.tasks`` calls it with :data:`TASK_GROUP` once its own tasks are registered,
    ``maniskill_dda.policies`` with :data:`POLICY_GROUP`.
    """
    for group in groups or (TASK_GROUP, POLICY_GROUP):
        load_entry_points(group)
    for name in filter(None, (n.strip() for n in os.environ.get(IMPORT_ENV, "").split(","))):
        import_reporting(name, "module", f"named by {IMPORT_ENV}")
