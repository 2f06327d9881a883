"""Extending without forking: out-of-tree tasks and policies, registry and input errors.

The command line's help text is tested in test_cli_help.py.

The tests that register tasks or policies from other modules run `mdda` in a fresh process, so
that this process's registries (which the other test modules read) stay as the package made them.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
from maniskill_dda.tasks import TASKS, get_task
from maniskill_dda.tasks.common.registry import FAMILIES, register_task
from maniskill_dda.tasks.rlbench.slide_block import SlideBlockEnv

from maniskill_dda.cli import main
from maniskill_dda.evaluation import evaluate, make_policy
from maniskill_dda.policies.base import POLICIES, Policy, PolicyConfig, register_policy

CHEAP_TASK = "RLB-SlideBlock-v1"
OTHER_TASK = "RLB-OpenDrawer-v1"
COPY_TASK = "RLB-SlideBlockCopy-v1"

COPY_MODULE = f'''
from maniskill_dda.tasks.common.registry import register_task
from maniskill_dda.tasks.rlbench.slide_block import SlideBlockEnv


@register_task("{COPY_TASK}")
class SlideBlockCopyEnv(SlideBlockEnv):
    """SlideBlock under another id: a task that lives outside the repository."""
'''
BROKEN_MODULE = "import math\n\nRADIUS = math.pi * undefined_name\n"
PLUGIN_POLICY = '''
from dataclasses import dataclass

from maniskill_dda.policies.base import Policy, PolicyConfig, register_policy


@dataclass
class PluginConfig(PolicyConfig):
    name = "plugin-probe"


@register_policy(PluginConfig)
class PluginPolicy(Policy):
    """A policy that lives outside the repository."""

    trainable = False
'''


def _mdda(args: list[str], pythonpath: Path, code: str = "from maniskill_dda.cli import main; main()"
          ) -> subprocess.CompletedProcess:
    """`mdda ARGS` (or `code`) in a fresh process with `pythonpath` on PYTHONPATH."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(pythonpath), os.environ.get("PYTHONPATH", "")]),
           "OMP_NUM_THREADS": "1"}
    env.pop("MDDA_IMPORT", None)
    return subprocess.run([sys.executable, "-c", code, *args], env=env, capture_output=True, text=True, timeout=300)


def _listed(stdout: str) -> set[str]:
    """The task ids in the rows of `mdda tasks`'s table (between its first two rules of dashes)."""
    lines = stdout.splitlines()
    rules = [i for i, line in enumerate(lines) if line and set(line) == {"-"}]
    return {line.split()[0] for line in lines[rules[0] + 1:rules[1]]}


#: every task this repository registers, of every family
ALL_TASKS = {uid for members in FAMILIES.values() for uid in members}


# ---------------------------------------------------------------------------------------------- 1, 2: plugins
def test_import_option_registers_an_out_of_tree_task_and_a_broken_module_costs_one_line(tmp_path):
    (tmp_path / "mymodule.py").write_text(COPY_MODULE)
    (tmp_path / "broken_tasks.py").write_text(BROKEN_MODULE)
    proc = _mdda(["tasks", "--import", "mymodule", "--import=broken_tasks"], tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert _listed(proc.stdout) == ALL_TASKS | {COPY_TASK}  # the good tasks and the copy
    named = [line for line in proc.stderr.splitlines() if "broken_tasks" in line]
    assert len(named) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert str(tmp_path / "broken_tasks.py") in named[0] and "NameError" in named[0] and "line 3" in named[0]
    # without --import the copy is unknown (this process never imported mymodule)
    with pytest.raises(ValueError, match=f"unknown task '{COPY_TASK}'"):
        get_task(COPY_TASK)


def test_a_task_unknown_without_import_is_not_listed(capsys):
    main(["tasks"])
    listed = _listed(capsys.readouterr().out)
    assert CHEAP_TASK in listed and COPY_TASK not in listed


def test_entry_points_bring_tasks_and_policies_and_a_broken_one_costs_one_line(tmp_path):
    (tmp_path / "mymodule.py").write_text(COPY_MODULE)
    (tmp_path / "broken_tasks.py").write_text(BROKEN_MODULE)
    (tmp_path / "plugin_policy.py").write_text(PLUGIN_POLICY)
    dist = tmp_path / "mdda_plugin_probe-0.1.dist-info"  # an installed distribution, as pip leaves it
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: mdda-plugin-probe\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[maniskill_dda.tasks]\ncopy = mymodule\nbroken = broken_tasks\n\n"
                                           "[maniskill_dda.policies]\nprobe = plugin_policy\n")
    code = ("from maniskill_dda.cli import main; from maniskill_dda.policies.base import POLICIES; "
            "print('policy registered:', 'plugin-probe' in POLICIES); main(['tasks'])")
    proc = _mdda([], tmp_path, code)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "policy registered: True" in proc.stdout
    assert COPY_TASK in _listed(proc.stdout) and CHEAP_TASK in _listed(proc.stdout)
    named = [line for line in proc.stderr.splitlines() if "broken_tasks" in line]
    assert len(named) == 1 and str(tmp_path / "broken_tasks.py") in named[0], proc.stderr
    assert "entry point 'broken = broken_tasks' of group maniskill_dda.tasks" in named[0]


def test_mdda_import_modules_come_with_either_registry_and_not_with_the_package(tmp_path):
    """Worker processes of `--jobs N` find `--import` modules through MDDA_IMPORT: importing the policy
    registry (a training worker) imports them as importing the task registry does; the package alone does not."""
    (tmp_path / "mymodule.py").write_text(COPY_MODULE)
    (tmp_path / "plugin_policy.py").write_text(PLUGIN_POLICY)
    code = ("import sys, maniskill_dda"
            "\nprint('package alone:', sorted({'mymodule', 'plugin_policy'} & set(sys.modules)))"
            "\nfrom maniskill_dda.policies.base import POLICIES; print('policy:', 'plugin-probe' in POLICIES)"
            f"\nfrom maniskill_dda.tasks import TASKS; print('task:', '{COPY_TASK}' in TASKS)")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")]),
           "OMP_NUM_THREADS": "1", "MDDA_IMPORT": "plugin_policy,mymodule"}
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.splitlines() == ["package alone: []", "policy: True", "task: True"], proc.stdout


def test_a_module_that_fails_to_import_is_one_line_naming_its_file(tmp_path, monkeypatch, capsys):
    from maniskill_dda.plugins import IMPORT_FAILURES, import_reporting

    (tmp_path / "syntax_error_task.py").write_text("def broken(:\n    pass\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert import_reporting("syntax_error_task", "task module") is None
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(tmp_path / "syntax_error_task.py") in err[0] and "SyntaxError" in err[0]
    assert "line 1" in err[0] and err[0] in IMPORT_FAILURES and "fix or remove the file" in err[0]


def test_a_missing_import_module_is_a_clear_error(capsys):
    with pytest.raises(SystemExit) as e:
        main(["tasks", "--import", "no_such_module_for_mdda"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mdda: error: --import no_such_module_for_mdda: no module") and "PYTHONPATH" in err
    assert "MDDA_IMPORT" not in os.environ  # the command's setting does not outlive it


def test_a_duplicate_task_id_names_both_definitions():
    before = dict(TASKS)

    class SlideBlockTwin(SlideBlockEnv):
        """A second class under an id that is taken."""

    with pytest.raises(ValueError, match="registered twice") as e:
        register_task(CHEAP_TASK)(SlideBlockTwin)
    message = str(e.value)
    assert "maniskill_dda.tasks.rlbench.slide_block.SlideBlockEnv" in message
    assert f"{__name__}.test_a_duplicate_task_id_names_both_definitions.<locals>.SlideBlockTwin" in message
    with pytest.raises(ValueError, match="mani_skill.envs"):  # ManiSkill's own ids are taken too
        register_task("PushCube-v1")(SlideBlockTwin)
    assert TASKS == before and get_task(CHEAP_TASK) is SlideBlockEnv


def test_a_duplicate_policy_name_names_both_definitions():
    before = POLICIES["oracle"]

    @dataclass
    class OtherOracleConfig(PolicyConfig):
        name = "oracle"

    class OtherOracle(Policy):
        """A second policy under a name that is taken."""

    with pytest.raises(ValueError, match="policy name 'oracle' is registered twice") as e:
        register_policy(OtherOracleConfig)(OtherOracle)
    message = str(e.value)
    assert "maniskill_dda.policies.oracle.OraclePolicy" in message and "OtherOracle" in message
    assert "OtherOracleConfig" in message and POLICIES["oracle"] is before


# ---------------------------------------------------------------------------------------------- 3: provenance
def _git(root: Path, *args: str) -> str:
    return subprocess.run(["git", *args], cwd=root, check=True, capture_output=True, text=True).stdout.strip()


def test_untracked_code_in_the_source_folders_makes_the_commit_dirty(tmp_path):
    from maniskill_dda.provenance import git_commit

    for name in ("maniskill_dda/__init__.py", "tasks/rlbench/__init__.py", "baselines/__init__.py", "README.md"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text("\n")
    (tmp_path / ".gitignore").write_text("scratch_*.py\n")
    _git(tmp_path, "init", "-q")
    _git(tmp_path, "add", ".")
    _git(tmp_path, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "init")
    sha = _git(tmp_path, "rev-parse", "HEAD")
    assert git_commit(tmp_path) == sha
    harmless = ["tasks/rlbench/scratch_try.py", "tasks/notes.txt", "scripts/tool.py", "leaderboard/results/a.py"]
    for name in harmless:  # ignored, not Python, or outside the package and task folders
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text("x = 1\n")
    assert git_commit(tmp_path) == sha
    for name in ("tasks/rlbench/my_task.py", "maniskill_dda/new_module.py", "baselines/mine/model.py"):
        path = tmp_path / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("x = 1\n")
        assert git_commit(tmp_path) == sha + "+dirty", name
        path.unlink()
    assert git_commit(tmp_path) == sha


# ---------------------------------------------------------------------------------------------- 4: frictions
def _one_line_error(capsys, args: list[str]) -> str:
    with pytest.raises(SystemExit) as e:
        main(args)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mdda: error: ") and "\n" not in err, err
    return err


def test_eval_into_a_result_of_other_tasks_is_refused_unless_added(tmp_path):
    out = tmp_path / "r.json"
    evaluate(make_policy("oracle"), [CHEAP_TASK], episodes=1, seed=0, out_json=out)
    with pytest.raises(ValueError) as e:
        evaluate(make_policy("oracle"), [CHEAP_TASK, OTHER_TASK], episodes=1, seed=0, out_json=out)
    message = str(e.value)
    assert str(out) in message and "--add-tasks" in message
    assert f"['{CHEAP_TASK}']" in message and f"['{CHEAP_TASK}', '{OTHER_TASK}']" in message
    assert json.loads(out.read_text())["settings"]["tasks"] == [CHEAP_TASK]  # untouched
    with pytest.raises(ValueError, match="--add-tasks"):
        evaluate(make_policy("oracle"), [OTHER_TASK], episodes=1, seed=0, out_json=out)
    same = evaluate(make_policy("oracle"), [CHEAP_TASK], episodes=1, seed=0, out_json=out)  # a plain resume
    assert len(same["episodes"]) == 1
    added = evaluate(make_policy("oracle"), [OTHER_TASK], episodes=1, seed=0, out_json=out, add_tasks=True)
    assert added["settings"]["tasks"] == [CHEAP_TASK, OTHER_TASK] and len(added["episodes"]) == 2
    (record,) = added["provenance"]["added_tasks"]  # the added task's episodes name the code that ran them
    assert record["tasks"] == [OTHER_TASK] and record["git_commit"] == added["provenance"]["git_commit"]
    assert "added_tasks" not in same["provenance"]


def test_cli_eval_passes_add_tasks(tmp_path, monkeypatch, capsys):
    import maniskill_dda.evaluation as evaluation

    seen = {}

    def fake_evaluate(*args, **kwargs):
        seen.update(kwargs)
        raise ValueError("stop here")

    monkeypatch.setattr(evaluation, "evaluate", fake_evaluate)
    _one_line_error(capsys, ["eval", "--policy", "oracle", "--task", CHEAP_TASK, "--out", str(tmp_path / "r.json"),
                             "--add-tasks"])
    assert seen["add_tasks"] is True


def test_eval_out_that_is_a_folder_says_it_must_be_a_json_file(tmp_path, capsys):
    err = _one_line_error(capsys, ["eval", "--policy", "oracle", "--task", CHEAP_TASK, "--out", str(tmp_path)])
    assert f"--out {tmp_path} is a folder" in err and "--out must be a .json file path" in err
    assert "not found" not in err


def _demo_folder(root: Path, annotations: bytes, h5: bytes = b"not hdf5") -> Path:
    folder = root / "demos" / CHEAP_TASK
    folder.mkdir(parents=True)
    (folder / "annotations.json").write_bytes(annotations)
    for name in ("observations.h5", "trajectory.h5"):
        (folder / name).write_bytes(h5)
    return folder


@pytest.mark.parametrize("garbage", [b"\xf0\x28\x8c\x28 not utf-8", b"{ not json"], ids=["not-utf8", "not-json"])
def test_a_garbage_demo_file_names_the_file_and_the_fix(tmp_path, capsys, garbage):
    folder = _demo_folder(tmp_path, garbage)
    err = _one_line_error(capsys, ["build-dataset", "--demo-folders", str(folder.parent),
                                   "--out", str(tmp_path / "d.h5")])
    assert str(folder / "annotations.json") in err and "remove it, or re-collect" in err and "mdda collect" in err


def test_a_garbage_demo_hdf5_file_names_the_file(tmp_path, capsys):
    ann = {"task": CHEAP_TASK, "cameras": ["front"], "image_size": 32, "episodes": [{"episode_id": 0}]}
    folder = _demo_folder(tmp_path, json.dumps(ann).encode())
    err = _one_line_error(capsys, ["build-dataset", "--demo-folders", str(folder), "--out", str(tmp_path / "d.h5")])
    assert str(folder / "observations.h5") in err and "not a valid HDF5 file" in err and "re-collect" in err


@pytest.mark.parametrize("bad", [["--steps", "-1"], ["--steps", "0"], ["--set", "batch_size=0"],
                                 ["--seed", "-3"]], ids=["steps-1", "steps0", "batch0", "seed-3"])
def test_bad_training_values_fail_before_any_work_and_leave_no_run_folder(tmp_path, capsys, bad):
    folder = _demo_folder(tmp_path, b"\xf0 garbage: building it would fail on this file")
    run = tmp_path / "run"
    err = _one_line_error(capsys, ["train", "--policy", "3dda", "--data", str(folder), "--out", str(run), *bad])
    assert "train config:" in err and "annotations.json" not in err  # refused before the demos were read
    assert not run.exists()


def test_a_failed_dataset_build_leaves_no_run_folder(tmp_path, capsys):
    import h5py
    import numpy as np

    ann = {"task": CHEAP_TASK, "cameras": ["front"], "image_size": 32, "episodes": [{"episode_id": 0}]}
    folder = _demo_folder(tmp_path, json.dumps(ann).encode())
    with h5py.File(folder / "observations.h5", "w") as f:  # passes the checks; the garbage trajectory.h5 does not
        f.create_dataset("traj_0/front/rgb", data=np.zeros((1, 32, 32, 3), np.uint8))
    run = tmp_path / "run"
    err = _one_line_error(capsys, ["train", "--policy", "3dda", "--data", str(folder), "--out", str(run)])
    assert str(folder / "trajectory.h5") in err and not run.exists()


def test_a_verdict_on_fewer_than_20_episodes_per_arm_is_too_small_to_decide(tmp_path, monkeypatch):
    import maniskill_dda.sweeps.aggregate as agg

    def result(noise: float, outcomes: list[bool]) -> dict:
        return {"sweep": {"sweep": "s", "point": {"depth_noise": noise}, "checkpoint": "ck",
                          "eval": {"episodes": len(outcomes), "seed": 1_000_000}},
                "provenance": {}, "settings": {"tasks": [CHEAP_TASK], "episodes": len(outcomes)},
                "episodes": [{"task": CHEAP_TASK, "success": o, "seed": i} for i, o in enumerate(outcomes)]}

    def verdicts(n: int) -> list[str]:
        results = [result(0.0, [True] * n), result(0.01, [False] * n)]  # as different as arms can be
        monkeypatch.setattr(agg, "load_sweep_results", lambda *a, **k: results)
        text = agg.sweep_report(tmp_path, tmp_path / "t.md", tmp_path / "p.png")
        return [line for line in text.splitlines() if line.startswith("- depth_noise:")]

    (small,) = verdicts(19)
    assert "too small to decide (0.0 has 19 episodes, 0.01 has 19 episodes; a verdict needs at least 20" in small
    assert "is better" not in small
    (enough,) = verdicts(20)
    assert "**0.0** is better" in enough and "too small" not in enough
