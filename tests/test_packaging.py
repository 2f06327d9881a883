"""Packaging: one distribution; `tasks` and `baselines` ship only inside `maniskill_dda`."""

import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_wheel_has_no_top_level_tasks_or_baselines(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                           "-w", str(tmp_path), str(ROOT)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    wheel = next(tmp_path.glob("maniskill_dda-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names}
    assert "tasks" not in tops and "baselines" not in tops, sorted(tops)
    assert "maniskill_dda/tasks/rlbench/open_drawer.py" in names
    assert "maniskill_dda/tasks/common/panda_env.py" in names and "maniskill_dda/tasks/rlbench/base.py" in names
    assert "maniskill_dda/baselines/__init__.py" in names
    entry = [n for n in names if n.endswith("entry_points.txt")]
    text = zipfile.ZipFile(wheel).read(entry[0]).decode()
    assert "mdda = maniskill_dda.cli:main" in text


def test_import_registers_tasks_with_gymnasium():
    import gymnasium as gym
    import maniskill_dda.tasks  # registers every task
    from maniskill_dda.tasks import TASKS

    import maniskill_dda

    assert maniskill_dda.tasks.__name__ == "maniskill_dda.tasks"
    assert TASKS and all(uid in gym.registry for uid in TASKS)
