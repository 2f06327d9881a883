"""User-defined suites: a TOML suite file works wherever a suite name does (--suite, the leaderboard, sweeps),
relative to the file that names it, and every error names the file and the key."""

from __future__ import annotations

import json
import re
import textwrap
from pathlib import Path

import pytest
from maniskill_dda.tasks import suites
from maniskill_dda.tasks.suites import Suite, get_suite, load_suite_file

from maniskill_dda.cli import main

TASK_A, TASK_B = "RLB-SlideBlock-v1", "RLB-OpenDrawer-v1"
SUITE_TEXT = f"""\
    name = "mine2"
    description = "two cheap tasks, front camera"
    tasks = ["{TASK_A}", "{TASK_B}"]
    cameras = ["front"]
    demos_per_task = 2
    image_size = 48
    [env_kwargs]
    probe = 3
    """


@pytest.fixture(autouse=True)
def own_registry(monkeypatch):
    """A copy of the suite registry per test: a sweep registers the suite files it names."""
    monkeypatch.setattr(suites, "SUITES", dict(suites.SUITES))


def _suite_file(folder: Path, text: str = SUITE_TEXT, name: str = "mine.toml") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(textwrap.dedent(text))
    return path


def test_a_suite_file_loads_into_a_suite_and_get_suite_takes_its_path(tmp_path):
    path = _suite_file(tmp_path)
    suite = load_suite_file(path)
    assert suite == Suite("mine2", (TASK_A, TASK_B), ("front",), 2, "two cheap tasks, front camera",
                          env_kwargs={"probe": 3}, image_size=48)
    assert get_suite(str(path)) == suite and get_suite(path) == suite
    assert get_suite("foundation5") is suites.SUITES["foundation5"]  # registered names still work
    minimal = load_suite_file(_suite_file(tmp_path, "\n".join(SUITE_TEXT.splitlines()[:5]), "minimal.toml"))
    assert minimal.image_size == 128 and minimal.env_kwargs == {}  # the optional keys' defaults


def _replace(key: str, line: str | None) -> str:
    """SUITE_TEXT with the line of `key` replaced by `line` (removed if None)."""
    out = [line if ln.startswith(f"{key} ") else ln for ln in textwrap.dedent(SUITE_TEXT).splitlines()]
    return "\n".join(ln for ln in out if ln is not None) + "\n"


@pytest.mark.parametrize(("key", "line", "message"), [
    ("name", None, "'name' is required"),
    ("tasks", None, "'tasks' is required"),
    ("name", 'name = "two words"', "'name' must be a short identifier"),
    ("name", 'name = "foundation5"', "'name' 'foundation5' is a registered suite's name"),
    ("tasks", "tasks = []", "'tasks' must be a non-empty list"),
    ("tasks", f'tasks = ["{TASK_A}", "{TASK_A}"]', "'tasks' repeats an entry"),
    ("tasks", 'tasks = ["RLB-NoSuchTask-v1"]', "'tasks' names a task that is not registered: unknown task "
                                              "'RLB-NoSuchTask-v1'"),
    ("cameras", 'cameras = ["front", "ceiling"]', r"'cameras' names camera\(s\) \['ceiling'\] that "
                                                  f"{TASK_A} does not have"),
    ("demos_per_task", "demos_per_task = -1", "'demos_per_task' must be an integer >= 0"),
    ("demos_per_task", "demos_per_task = true", "'demos_per_task' must be an integer >= 0"),
    ("image_size", "image_size = 8", "'image_size' must be an integer >= 16"),
    ("description", "description = 3", "'description' must be a string"),
    ("image_size", 'image_size = 48\nepisodes = 3', r"unknown key\(s\) \['episodes'\]"),
])
def test_every_error_of_a_suite_file_names_the_file_and_the_key(tmp_path, key, line, message):
    path = _suite_file(tmp_path, _replace(key, line))
    with pytest.raises(ValueError, match=message) as e:
        load_suite_file(path)
    assert str(e.value).startswith(f"suite file {path}: ") and "\n" not in str(e.value)


def test_a_suite_file_that_is_missing_or_not_toml_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match=f"suite file not found: {tmp_path / 'nope.toml'}"):
        get_suite(str(tmp_path / "nope.toml"))
    broken = _suite_file(tmp_path, "name = [\n", "broken.toml")
    with pytest.raises(ValueError, match=f"{broken} is not valid TOML"):
        get_suite(str(broken))
    with pytest.raises(ValueError, match="unknown suite 'nope'.*or give the path of a suite file"):
        get_suite("nope")


def test_tasks_and_collect_take_a_suite_file(tmp_path, monkeypatch, capsys):
    from maniskill_dda.data import collect

    path = _suite_file(tmp_path)
    main(["tasks", "--suite", str(path), "--json"])
    rows = json.loads(capsys.readouterr().out)
    assert [r["task"] for r in rows] == [TASK_A, TASK_B] and all(r["cameras"] == ["front"] for r in rows)
    asked = []

    def fake_collect_task(req, out, progress=True, log_every=0):
        asked.append(req)
        return {"task": req.task, "complete": True, "succeeded": req.episodes, "attempted": req.episodes,
                "requested": req.episodes, "seconds_per_demo": 0.1}

    monkeypatch.setattr(collect, "collect_task", fake_collect_task)
    summaries = collect.collect_suite(str(path), tmp_path / "demos", progress=False)
    assert [s["task"] for s in summaries] == [TASK_A, TASK_B]
    # the file's cameras, demo count and resolution reach every task's collection
    assert {(r.cameras, r.episodes, r.image_size) for r in asked} == {(("front",), 2, 48)}
    assert collect.suite_demo_folders(str(path), tmp_path / "demos") == [tmp_path / "demos" / t
                                                                        for t in (TASK_A, TASK_B)]


def _leaderboard(folder: Path, entries: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "lb.toml"
    path.write_text(textwrap.dedent(f"""\
        [protocol]
        episodes = 1
        runs = "{folder / 'runs'}"
        """) + textwrap.dedent(entries))
    return path


def test_a_leaderboard_entry_names_a_suite_file_relative_to_it_or_its_tasks(tmp_path, monkeypatch):
    from maniskill_dda.sweeps.leaderboard import leaderboard_jobs, load_leaderboard

    board_dir = tmp_path / "board"
    suite_path = _suite_file(board_dir / "suites")
    path = _leaderboard(board_dir, """\
        [entries.o]
        policy = "oracle"
        eval_suite = "suites/mine.toml"
        [entries.direct]
        policy = "oracle"
        tasks = ["RLB-TurnTap-v1"]
        [entries.t]
        policy = "3dda"
        train_suite = "suites/mine.toml"
        steps = 1
        eval_suite = "foundation5"
        """)
    monkeypatch.chdir(tmp_path)  # not the leaderboard's folder: the paths are relative to the file
    board = load_leaderboard(path)
    train, evals = leaderboard_jobs(board, board_dir)
    by_name = {j["name"]: j for j in evals}
    assert by_name["o"]["tasks"] == [TASK_A, TASK_B] and by_name["o"]["env_kwargs"] == {"probe": 3}
    assert by_name["direct"]["tasks"] == ["RLB-TurnTap-v1"] and by_name["direct"]["env_kwargs"] is None
    assert by_name["t"]["tasks"] == list(get_suite("foundation5").tasks)
    (job,) = train
    # demos and the training set are named after the suite; the job names the file, so it is collected from it
    assert job["data"] == [str(board_dir / "runs" / "data" / "mine2-2.h5")]
    assert job["train_suite"] == str(suite_path.resolve()) and get_suite(job["train_suite"]).name == "mine2"
    assert by_name["o"]["record"]["eval_suite"] == "suites/mine.toml"  # the result records the file as written


@pytest.mark.parametrize(("entry", "message"), [
    ('policy = "oracle"\neval_suite = "suites/absent.toml"',
     r"entries\.e\.eval_suite: suite file not found: .*board/suites/absent\.toml"),
    ('policy = "oracle"\neval_suite = "foundation5"\ntasks = ["RLB-TurnTap-v1"]', "give one of 'eval_suite' or "
                                                                                 "'tasks', not both"),
    ('policy = "oracle"', "'eval_suite' is required .* or give the evaluated 'tasks'"),
    ('policy = "oracle"\ntasks = ["RLB-NoSuchTask-v1"]', r"entries\.e\.tasks: unknown task 'RLB-NoSuchTask-v1'"),
    ('policy = "oracle"\ntasks = []', r"entries\.e\.tasks: must be a non-empty list"),
    ('policy = "3dda"\nsteps = 1\neval_suite = "foundation5"\ntrain_suite = "suites/mine.toml"',
     r"entries\.e\.train_suite: suite file .*mine\.toml: 'name' must be a short identifier"),
])
def test_leaderboard_suite_errors_name_the_file_and_the_key(tmp_path, entry, message):
    from maniskill_dda.sweeps.leaderboard import load_leaderboard

    board_dir = tmp_path / "board"
    _suite_file(board_dir / "suites", _replace("name", 'name = "bad name"'))
    path = _leaderboard(board_dir, "[entries.e]\n" + entry + "\n")
    with pytest.raises(ValueError, match=message) as e:
        load_leaderboard(path)
    assert str(e.value).startswith(f"{path}: ")


def _sweep(folder: Path, train_suite: str, eval_suite: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "sweep.toml"
    path.write_text(textwrap.dedent(f"""\
        name = "user_suite"
        [train]
        policy = "3dda"
        preset = "cpu"
        suite = "{train_suite}"
        steps = 1
        [eval]
        suite = "{eval_suite}"
        episodes = 1
        """))
    return path


def test_a_sweep_names_suite_files_relative_to_it(tmp_path, monkeypatch):
    from maniskill_dda.data import collect, training_set
    from maniskill_dda.sweeps import runner
    from maniskill_dda.sweeps.spec import load_sweep

    sweep_dir = tmp_path / "sweep"
    _suite_file(sweep_dir)
    evaluated = _suite_file(sweep_dir / "more", SUITE_TEXT.replace('"mine2"', '"eval3"').replace(
        f'"{TASK_A}", "{TASK_B}"', '"RLB-TurnTap-v1"'), "eval.toml")
    path = _sweep(sweep_dir, "mine.toml", "more/eval.toml")
    monkeypatch.chdir(tmp_path)
    spec = load_sweep(path)
    assert spec.eval_tasks() == ("RLB-TurnTap-v1",) and load_suite_file(evaluated).name == "eval3"
    assert spec.train["suite"] == "mine2" and spec.source["train"]["suite"] == "mine.toml"
    calls = []

    def fake_collect(suite, out, episodes=None, jobs=1, **_):
        calls.append((get_suite(suite).tasks, episodes))
        Path(out).mkdir(parents=True, exist_ok=True)

    monkeypatch.setattr(collect, "collect_suite", fake_collect)
    monkeypatch.setattr(training_set, "build_training_set", lambda folders, out, progress=True:
                        calls.append([Path(f).name for f in folders]) or Path(out).write_bytes(b"built"))
    data = runner._prepare_data(spec, tmp_path / "out")
    assert data == (str(tmp_path / "out" / "data" / "mine2-2.h5"),)  # in OUT/data, named after the suite
    assert calls == [((TASK_A, TASK_B), 2), [TASK_A, TASK_B]]


def test_the_sweep_folder_keeps_its_suite_files_so_the_report_reads_them(tmp_path):
    from maniskill_dda.sweeps import runner
    from maniskill_dda.sweeps.spec import load_sweep

    sweep_dir = tmp_path / "sweep"
    _suite_file(sweep_dir)
    _suite_file(sweep_dir / "more", SUITE_TEXT.replace('"mine2"', '"eval3"'), "eval.toml")
    path = _sweep(sweep_dir, "mine.toml", "more/eval.toml")
    out = tmp_path / "out"
    out.mkdir()
    runner._check_same_sweep(path, out)
    assert (out / "more" / "eval.toml").read_text() == (sweep_dir / "more" / "eval.toml").read_text()
    assert load_sweep(out / "sweep.toml").train["suite"] == "mine2"  # what `mdda sweep report OUT` reads
    outside = _sweep(tmp_path / "other", "../sweep/mine.toml", "foundation5")
    with pytest.raises(ValueError, match="leaves the sweep file's folder"):
        runner._check_same_sweep(outside, tmp_path / "out2")


def test_a_sweep_suite_file_that_is_missing_or_clashes_is_a_clear_error(tmp_path):
    from maniskill_dda.sweeps.spec import load_sweep

    sweep_dir = tmp_path / "sweep"
    path = _sweep(sweep_dir, "absent.toml", "foundation5")
    with pytest.raises(ValueError, match=rf"{re.escape(str(path))}\.train\.suite: suite file not found: "
                                         r".*sweep/absent\.toml"):
        load_sweep(path)
    _suite_file(sweep_dir, _replace("name", 'name = "foundation5"'))
    path = _sweep(sweep_dir, "foundation5", "mine.toml")
    with pytest.raises(ValueError, match=rf"{re.escape(str(path))}\.eval\.suite: suite file .*'name' "
                                         "'foundation5' is a registered suite's name"):
        load_sweep(path)
