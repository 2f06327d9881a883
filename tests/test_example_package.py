"""The example out-of-tree task package (examples/mdda_example_tasks) installs, registers through its entry point,
passes `mdda check-task`, collects demos and evaluates with the oracle, all in a process that only has the
installed copy on its path."""

from __future__ import annotations

import inspect
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from maniskill_dda.cli import collect

PACKAGE = Path(__file__).resolve().parents[1] / "examples" / "mdda_example_tasks"
TASK = "Example-PushCubeToGoal-v1"
# Runs `mdda` commands one after the other in one process (each pays the first camera render, tens of seconds
# on a CPU renderer, once), printing each one's exit status.
DRIVER = """
import json, sys
from maniskill_dda.cli import main
for args in json.loads(sys.argv[1]):
    print("== mdda " + " ".join(args), flush=True)
    try:
        main(args)
        code = 0
    except SystemExit as e:
        code = e.code
    print(f"== exit {code}", flush=True)
"""


def _sections(stdout: str) -> dict[str, tuple[int, str]]:
    """{command's first word: (exit status, its output)} from the driver's output."""
    out, name, lines = {}, None, []
    for line in stdout.splitlines():
        if line.startswith("== mdda "):
            name, lines = line.split()[2], []
        elif line.startswith("== exit "):
            out[name] = (int(line.split()[2]), "\n".join(lines))
        else:
            lines.append(line)
    return out


@pytest.mark.slow
def test_the_example_package_installs_registers_checks_collects_and_evaluates(tmp_path):
    source = tmp_path / "src"  # pip builds in the source folder: build from a copy, never in the repository
    shutil.copytree(PACKAGE, source, ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    site = tmp_path / "site"
    pip = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                          "--no-index", "--target", str(site), str(source)], capture_output=True, text=True,
                         timeout=300)
    assert pip.returncode == 0, pip.stderr[-3000:]
    assert (site / "mdda_example_tasks" / "push_cube_to_goal.py").is_file()

    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")]),
           "OMP_NUM_THREADS": "1"}
    env.pop("MDDA_IMPORT", None)  # nothing but the entry point may bring the task in
    demos_flag = "--demos" if "demos" in inspect.signature(collect).parameters else "--episodes"
    commands = [
        ["tasks", "--json"],
        ["check-task", TASK, "--seeds", "3"],
        ["collect", "--task", TASK, demos_flag, "2", "--out", str(tmp_path / "demos"), "--cameras", "front",
         "--image-size", "32"],
        ["eval", "--policy", "oracle", "--task", TASK, "--episodes", "2", "--out", str(tmp_path / "oracle.json")],
    ]
    proc = subprocess.run([sys.executable, "-c", DRIVER, json.dumps(commands)], env=env, cwd=tmp_path,
                          capture_output=True, text=True, timeout=600)
    ran = _sections(proc.stdout)
    assert proc.returncode == 0 and list(ran) == ["tasks", "check-task", "collect", "eval"], \
        (proc.stdout + proc.stderr)[-4000:]
    assert "Traceback" not in proc.stderr and "skipped task module" not in proc.stderr, proc.stderr[-3000:]

    code, listing = ran["tasks"]
    rows = {r["task"]: r for r in json.loads(listing)}
    assert code == 0 and rows[TASK]["family"] == "rlbench" and rows[TASK]["variations"] == 6
    assert "RLB-SlideBlock-v1" in rows  # the repository's own tasks are there too

    code, report = ran["check-task"]
    lines = report.strip().splitlines()
    checks = [line for line in lines if line.startswith(("PASS", "FAIL"))]
    assert code == 0 and len(checks) == 9 and all(line.startswith("PASS") for line in checks), report
    assert lines[-1].startswith(f"{TASK}: 9/9 checks passed") and lines[-1].endswith("conforms")

    code, _ = ran["collect"]
    folder = tmp_path / "demos" / TASK
    summary = json.loads((folder / "summary.json").read_text())
    assert code == 0 and summary["succeeded"] == 2 and summary["complete"]
    meta = json.loads((folder / "trajectory.json").read_text())
    assert len(meta["episodes"]) == 2 and meta["env_info"]["env_id"].endswith(f":{TASK}")

    code, _ = ran["eval"]
    result = json.loads((tmp_path / "oracle.json").read_text())
    episodes = [e for e in result["episodes"] if e["task"] == TASK]
    assert code == 0 and len(episodes) == 2 and all(e["success"] for e in episodes)
