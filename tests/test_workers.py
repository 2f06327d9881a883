"""Worker pools: one torch thread per worker, and no worker outlives the process that started it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from maniskill_dda.workers import process_pool

_PARENT = """
import os, sys, time
from maniskill_dda.workers import process_pool
pool = process_pool(1)
print(pool.submit(os.getpid).result(), flush=True)   # the worker that ran it (one job per worker)
# the next job runs in a fresh worker once its initializer has run; it writes its pid, then sleeps
pool.submit(exec, "import os, time; open(%r, 'w').write(str(os.getpid())); time.sleep(120)" % sys.argv[1])
time.sleep(120)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie has exited; only its process-table entry is left
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="parent-death signals are a Linux feature")
def test_workers_die_when_their_parent_is_killed(tmp_path):
    pid_file = tmp_path / "worker.pid"
    parent = subprocess.Popen([sys.executable, "-c", _PARENT, str(pid_file)], stdout=subprocess.PIPE, text=True,
                              env={**os.environ, "OMP_NUM_THREADS": "1"})
    try:
        first = int(parent.stdout.readline())
        deadline = time.monotonic() + 120
        while not (pid_file.is_file() and pid_file.read_text()) and time.monotonic() < deadline:
            time.sleep(0.2)
        worker = int(pid_file.read_text())
        assert worker != first and _alive(worker)  # a fresh process for the second job, now sleeping
        parent.send_signal(signal.SIGKILL)  # no cleanup runs in the parent
        parent.wait(timeout=10)
        deadline = time.monotonic() + 15
        while _alive(worker) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not _alive(worker), "a worker outlived its killed parent"
    finally:
        parent.kill()


def test_workers_run_one_torch_thread():
    import torch

    with process_pool(1) as pool:
        assert pool.submit(torch.get_num_threads).result() == 1
    with pytest.raises(ValueError, match="--jobs must be at least 1"):
        process_pool(0)
