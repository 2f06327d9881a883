"""Process pools for parallel jobs (suite collection, sweep points): one fresh process per job.

Workers are spawned, not forked (SAPIEN and torch threads do not survive a fork), run with one
torch thread each (the jobs share the machine's cores), and are tied to the process that
started them: on Linux the kernel sends them SIGTERM when it exits, however it exits. Without
that, a killed ``mdda collect`` or ``mdda sweep run`` leaves workers that go on writing demo or
run folders that a resumed run is writing too.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

__all__ = ["process_pool", "die_with_parent"]

_PR_SET_PDEATHSIG = 1


def die_with_parent(parent_pid: int, sig: int = signal.SIGTERM) -> bool:
    """Ask the kernel to send ``sig`` to this process when its parent exits (Linux ``prctl``).

    Returns False where that is not available. If the parent is already gone when this runs,
    the signal is sent at once.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0) != 0:
            return False
    except (OSError, AttributeError):
        return False
    if os.getppid() != parent_pid:  # the parent died before the prctl took effect
        os.kill(os.getpid(), sig)
    return True


def _init_worker(parent_pid: int) -> None:
    os.environ["OMP_NUM_THREADS"] = "1"
    import torch

    torch.set_num_threads(1)
    die_with_parent(parent_pid)


def process_pool(workers: int) -> ProcessPoolExecutor:
    """A pool of ``workers`` spawned processes, one job per process, one torch thread each, that die with this one."""
    if workers < 1:
        raise ValueError(f"--jobs must be at least 1, got {workers}")
    return ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"), max_tasks_per_child=1,
                               initializer=_init_worker, initargs=(os.getpid(),))
