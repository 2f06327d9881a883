"""Shared fixtures: one env per task and module, reused across tests (creating one costs ~1 s)."""

from __future__ import annotations

import functools
import os
import subprocess
import sys
from collections import Counter
from pathlib import Path

import gymnasium as gym
import maniskill_dda.tasks  # noqa: F401  (registers the tasks)
import pytest
from maniskill_dda.tasks import TASKS, get_task
from maniskill_dda.tasks.common.registry import FAMILIES

from maniskill_dda.control import KeyposeExecutor
from maniskill_dda.heap import freeze_heap

#: families whose own test module runs the generic checks on one env per task (tests/test_maniskill_family.py
#: for ManiSkill's tasks): the suite-wide parametrisations below leave them out, so each env is built once
OWN_TEST_FAMILIES = frozenset({"maniskill"})
#: the single-instruction tasks of this repository's own families (the RLBench mirror)
TASK_IDS = sorted(t for t, cls in TASKS.items() if cls.task_family not in OWN_TEST_FAMILIES)
#: every task of this repository's own families (CALVIN's play table too): what the generic task tests cover
ALL_TASK_IDS = sorted(t for family, tasks in FAMILIES.items() if family not in OWN_TEST_FAMILIES for t in tasks)
#: every registered task of every family
EVERY_TASK_ID = sorted(t for tasks in FAMILIES.values() for t in tasks)


@pytest.fixture(scope="module")
def env_cache():
    freeze_heap()  # before this module's envs exist: their resets then skip the imports in ManiSkill's gc.collect
    envs: dict = {}

    def get(task: str, **kwargs):
        key = (task, tuple(sorted(kwargs.items())))
        if key not in envs:
            kwargs.setdefault("obs_mode", "rgb+depth+segmentation")
            kwargs.setdefault("render_every_step", False)
            # as the evaluator makes them: success is tested when asked (the expert asks once, at its end)
            kwargs.setdefault("success_every_step", False)
            kwargs.setdefault("reward_mode", "none")
            kwargs.setdefault("cameras", tuple(get_task(task).available_cameras[:1]))
            env = gym.make(task, **kwargs)
            envs[key] = (env, KeyposeExecutor(env))
        return envs[key]

    yield get
    for env, _ in envs.values():
        env.close()


def pytest_collection_modifyitems(config, items):
    """Group the tests for ``pytest -n N --dist loadgroup``: one worker runs a whole module, so its
    module-scoped fixtures are built once. A module whose tests are parametrised by task and whose
    fixtures are per task sets ``XDIST_GROUP_BY = "task"``: each task is then a unit of its own,
    so the long per-task tests spread over the workers instead of ending the run on one."""
    groups: dict[str, str] = {}
    fine: set[str] = set()
    for item in items:
        group = item.module.__name__
        by = getattr(item.module, "XDIST_GROUP_BY", None)
        params = getattr(getattr(item, "callspec", None), "params", {})
        if by in params:
            group += f":{params[by]}"
            fine.add(group)
        groups[item.nodeid] = group
        item.add_marker(pytest.mark.xdist_group(group))
    # With --no-loadscope-reorder the workers take groups in this order: whole modules first (a module
    # of one long test too; xdist's own order, by test count, would leave those for last), then the
    # per-task groups, larger ones first, so the run ends on short units on both workers.
    size = Counter(groups.values())

    def order(item) -> tuple[bool, int]:
        group = groups[item.nodeid]
        return (True, -size[group]) if group in fine else (False, 0)
    items.sort(key=order)


# ---------------------------------------------------------------- numerically sensitive tests, on both kernel sets
#
# torch picks its CPU kernels at start-up (AVX2 or AVX-512 where the CPU has it; ATEN_CPU_CAPABILITY
# forces a lower set), and a trained value can land on either side of a threshold depending on
# rounding. A test that takes the `cpu_kernel` fixture runs twice: under the machine's default
# kernels and under AVX2. The variant whose kernels are not this process's runs in a subprocess
# with the environment set for it, so `make test` on any machine covers both.

KERNEL_CHILD = "MDDA_KERNEL_CHILD"


@functools.cache
def default_cpu_capability() -> str:
    """torch's CPU capability on this machine with nothing forced (e.g. 'AVX2', 'AVX512')."""
    import torch

    if "ATEN_CPU_CAPABILITY" not in os.environ:
        return torch.backends.cpu.get_cpu_capability()
    env = {k: v for k, v in os.environ.items() if k != "ATEN_CPU_CAPABILITY"}
    return subprocess.run([sys.executable, "-c", "import torch; print(torch.backends.cpu.get_cpu_capability())"],
                          env=env, capture_output=True, text=True, check=True).stdout.strip()


def _kernel_env(kernel: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "ATEN_CPU_CAPABILITY"}
    if kernel == "avx2":
        env["ATEN_CPU_CAPABILITY"] = "avx2"
    return env | {KERNEL_CHILD: "1"}


@pytest.fixture(params=["default", "avx2"])
def cpu_kernel(request) -> str:
    """The kernel set this test runs under: 'default' (the machine's own) or 'avx2' (forced).

    On a machine whose default already is AVX2 the 'avx2' case is the same run and is skipped.
    """
    import torch

    if request.param == "avx2" and default_cpu_capability() == "AVX2":
        pytest.skip("this CPU's default torch kernels are AVX2: the [default] case ran them")
    if os.environ.get(KERNEL_CHILD):
        want = "AVX2" if request.param == "avx2" else default_cpu_capability()
        if torch.backends.cpu.get_cpu_capability() != want:
            pytest.skip(f"torch could not be made to run {want} kernels on this CPU")
    return request.param


@pytest.hookimpl(tryfirst=True)
def pytest_pyfunc_call(pyfuncitem):
    """Run a `cpu_kernel` test whose kernel set is not this process's in a subprocess that has it."""
    kernel = getattr(getattr(pyfuncitem, "callspec", None), "params", {}).get("cpu_kernel")
    if kernel is None or os.environ.get(KERNEL_CHILD):
        return None
    import torch

    want = "AVX2" if kernel == "avx2" else default_cpu_capability()
    if torch.backends.cpu.get_cpu_capability() == want:
        return None
    cmd = [sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", pyfuncitem.nodeid]
    proc = subprocess.run(cmd, cwd=pyfuncitem.config.rootpath, env=_kernel_env(kernel), capture_output=True,
                          text=True)
    summary = proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else ""
    if proc.returncode == 0 and "1 skipped" in summary:
        reason = next((x for x in proc.stdout.splitlines() if x.startswith("SKIPPED")), summary)
        pytest.skip(f"under {want} kernels: {reason}")
    if proc.returncode != 0 or "1 passed" not in summary:
        forced = "ATEN_CPU_CAPABILITY=avx2" if kernel == "avx2" else "the machine's default kernels"
        pytest.fail(f"failed under {forced} ({want}), run in a subprocess:\n{proc.stdout[-6000:]}{proc.stderr[-2000:]}",
                    pytrace=False)
    return True


def oracle_board(runs: Path, extra_entries: str = "", suite: str = "tiny1") -> str:
    """A one-episode leaderboard TOML whose runs go to ``runs``: an oracle entry ``o`` on ``suite``,
    then ``extra_entries`` (TOML text)."""
    return (f'[protocol]\nepisodes = 1\nruns = "{runs}"\n'
            f'[entries.o]\npolicy = "oracle"\neval_suite = "{suite}"\n{extra_entries}')
