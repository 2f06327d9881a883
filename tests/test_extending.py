"""Extending without forking: out-of-tree tasks and policies, registry and input errors, help text.

The tests that register tasks or policies from other modules run `mdda` in a fresh process, so
that this process's registries (which the other test modules read) stay as the package made them.
"""

from __future__ import annotations

import inspect
import json
import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
from maniskill_dda.tasks import TASKS, get_task
from maniskill_dda.tasks.common.registry import register_task
from maniskill_dda.tasks.rlbench.slide_block import SlideBlockEnv

from maniskill_dda.cli import GROUPS, main, subcommands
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
    return {line.split()[0] for line in stdout.splitlines() if line.startswith(("RLB-", "CALVIN-"))}


# ---------------------------------------------------------------------------------------------- 1, 2: plugins
def test_import_option_registers_an_out_of_tree_task_and_a_broken_module_costs_one_line(tmp_path):
    (tmp_path / "mymodule.py").write_text(COPY_MODULE)
    (tmp_path / "broken_tasks.py").write_text(BROKEN_MODULE)
    proc = _mdda(["tasks", "--import", "mymodule", "--import=broken_tasks"], tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert _listed(proc.stdout) == set(TASKS) | {COPY_TASK}  # the good tasks and the copy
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
    err = _one_line_error(capsys, ["build-dataset", "--demos", str(folder.parent), "--out", str(tmp_path / "d.h5")])
    assert str(folder / "annotations.json") in err and "remove it, or re-collect" in err and "mdda collect" in err


def test_a_garbage_demo_hdf5_file_names_the_file(tmp_path, capsys):
    ann = {"task": CHEAP_TASK, "cameras": ["front"], "image_size": 32, "episodes": [{"episode_id": 0}]}
    folder = _demo_folder(tmp_path, json.dumps(ann).encode())
    err = _one_line_error(capsys, ["build-dataset", "--demos", str(folder), "--out", str(tmp_path / "d.h5")])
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


# ---------------------------------------------------------------------------------------------- 5: help text
def _help(capsys, args: list[str]) -> str:
    with pytest.raises(SystemExit) as e:
        main([*args, "--help"])
    assert e.value.code == 0
    return capsys.readouterr().out


def _sections(text: str) -> list[list[str]]:
    """The argument sections of a tyro --help text, each a list of its non-blank lines, in either of
    tyro's formats: plain (a title, a line of dashes, indented entries, a blank line) or boxed
    (from a ╭─ title ─╮ line to a ╰──╯ line, each line between │ and │)."""
    sections: list[list[str]] = []
    current: list[str] | None = None
    for line in text.splitlines():
        if line.startswith("╭") or re.fullmatch(r"\s*-{3,}\s*", line):
            current = []
            sections.append(current)
        elif line.startswith("╰"):
            current = None
        elif current is not None:
            boxed = line.startswith("│")
            body = line.rstrip().removeprefix("│").removesuffix("│").rstrip() if boxed else line.rstrip()
            if body.strip():
                current.append(body)
            elif not boxed:  # a blank line ends a plain section
                current = None
    return sections


def _entries(section: list[str]) -> list[list[str]]:
    """A section's entries: a line at the section's smallest indent, then its more indented continuation lines."""
    indent = min(len(r) - len(r.lstrip()) for r in section)
    entries: list[list[str]] = []
    for row in section:
        if len(row) - len(row.lstrip()) == indent:
            entries.append([row.strip()])
        else:
            entries[-1].append(row.strip())
    return entries


def _description(entry: list[str]) -> str:
    """An entry's help text: what follows its flags (after two or more spaces, or on the next lines),
    without tyro's own "(default: ...)" or "(required)" at its end."""
    text = " ".join(re.split(r"\s{2,}", entry[0], maxsplit=1)[1:] + entry[1:])
    cut = max(text.rfind("(default: "), text.rfind("(required)"))
    return (text[:cut] if cut >= 0 else text).strip()


def _commands() -> list[tuple[list[str], object]]:
    out: list[tuple[list[str], object]] = []
    for name, fn in subcommands().items():
        if name in GROUPS:
            out += [([name, sub], f) for sub, f in GROUPS[name][0].items()]
        else:
            out.append(([name], fn))
    return out


@pytest.mark.parametrize("args,fn", _commands(), ids=[" ".join(a) for a, _ in _commands()])
def test_every_flag_of_every_subcommand_has_help(args, fn, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "200")
    params = list(inspect.signature(fn).parameters)
    entries = [e for s in _sections(_help(capsys, args)) if not any("•" in r for r in s) for e in _entries(s)
               if not e[0].startswith("-h, --help")]
    assert len(entries) == len(params), (entries, params)  # every parameter was found in the output
    # a positional argument without help shows its name where the help would be
    missing = [e[0] for e in entries if _description(e).rstrip(".") in ("", *params)]
    assert not missing, f"`mdda {' '.join(args)} --help`: no description for {missing}"


@pytest.mark.parametrize("group", [[], *[[g] for g in GROUPS]], ids=["mdda", *GROUPS])
def test_the_top_level_help_lists_every_subcommand_with_a_description(group, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "200")
    text = _help(capsys, group)
    names = list(GROUPS[group[0]][0] if group else subcommands())
    assert "sweep" in names or group
    for name in names:
        assert re.search(rf"• {re.escape(name)}\s{{2,}}\S", text), f"{name} is not listed with a description"
    if not group:
        assert "--import MODULE" in text


def test_help_checks_catch_a_flag_without_help(capsys, monkeypatch):
    """The checks above find what they look for: a function with an undocumented flag fails them."""
    import tyro

    def probe(out: Path, documented: int = 1, bare: int = 2) -> None:
        """Probe.

        Args:
            out: where.
            documented: a documented flag.
        """

    monkeypatch.setenv("COLUMNS", "200")
    with pytest.raises(SystemExit):
        tyro.extras.subcommand_cli_from_dict({"probe": probe}, args=["probe", "--help"])
    entries = [e for s in _sections(capsys.readouterr().out) for e in _entries(s) if not e[0].startswith("-h")]
    assert [e[0].split()[0] for e in entries if not _description(e)] == ["--bare"] and len(entries) == 3
