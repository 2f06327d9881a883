"""Sweeps: the file format and its expansion, resumable runs, the Ray backend, and the aggregate."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import test_train_loop as toy  # registers the toy policy
from conftest import oracle_board

from maniskill_dda.io import FolderInUseError
from maniskill_dda.report import readme_table
from maniskill_dda.sweeps.aggregate import (
    bootstrap_difference,
    configurations,
    readme_markers,
    readme_summary,
    sweep_report,
    write_readme_summary,
)
from maniskill_dda.sweeps.executors import run_job, shard_counts, shard_jobs
from maniskill_dda.sweeps.runner import pending_jobs, run_sweep
from maniskill_dda.sweeps.spec import load_sweep, parse_sampler, validate_spec

CHEAP_TASK = "RLB-SlideBlock-v1"

TRAINED = {
    "name": "attn",
    "train": {"policy": "3dda", "preset": "cpu", "data": ["d.h5"], "steps": 10, "seeds": [0, 1],
              "set": {"token_colour": True}, "grid": {"attention": ["relative", "absolute"]}},
    "eval": {"tasks": [CHEAP_TASK], "episodes": 2, "grid": {"sampler": ["ddim-10", "ddpm"]}},
}


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "sweep.toml"
    path.write_text(textwrap.dedent(text))
    return path


def test_grid_expands_and_an_evaluation_axis_reuses_the_checkpoint(tmp_path):
    spec = validate_spec(json.loads(json.dumps(TRAINED)))
    train_jobs, ready, blocked = pending_jobs(spec, tmp_path)
    assert len(train_jobs) == 4 and not ready and len(blocked) == 8
    assert len({j["run_dir"] for j in train_jobs}) == 4
    assert {json.dumps(j["overrides"], sort_keys=True) for j in train_jobs} == {
        json.dumps({"attention": a, "token_colour": True}, sort_keys=True) for a in ("relative", "absolute")}
    by_checkpoint: dict[str, set] = {}
    for j in blocked:
        by_checkpoint.setdefault(j["checkpoint"], set()).add((j["sampler"], j["sampler_steps"]))
    # 4 checkpoints, each evaluated under both samplers: the evaluation axis never retrains.
    assert len(by_checkpoint) == 4 and all(v == {("ddim", 10), ("ddpm", None)} for v in by_checkpoint.values())
    assert len({j["out"] for j in blocked}) == 8


def test_sweep_file_errors_name_the_problem(tmp_path):
    def bad(change: dict, match: str) -> None:
        raw = json.loads(json.dumps(TRAINED))
        for where, value in change.items():
            table, _, key = where.rpartition(".")
            node = raw
            for part in filter(None, table.split(".")):
                node = node[part]
            if value is None:
                del node[key]
            else:
                node[key] = value
        with pytest.raises(ValueError, match=match):
            validate_spec(raw)

    bad({"train.grid": {"no_such_key": [1, 2]}}, "no_such_key")
    bad({"train.steps": None}, "'steps' is required")
    bad({"eval.grid": {"sampler": ["ddim"]}}, "sampler 'ddim' is not one of")
    bad({"eval.grid": {"attention": ["relative"]}}, "unknown axis")
    bad({"train.grid": {"attention": ["relative", "relative"]}}, "repeats a value")
    bad({"train.seeds": [0, 0]}, "distinct integers")
    bad({"train.colour": 1}, r"unknown key\(s\) \['colour'\]")
    bad({"eval.checkpoint": "x"}, "conflict with \\[train\\]")
    bad({"train.policy": "nope"}, "nope")
    with pytest.raises(ValueError, match="not valid TOML"):
        load_sweep(_write(tmp_path, "name = [\n"))
    with pytest.raises(ValueError, match="sweep file not found"):
        load_sweep(tmp_path / "missing.toml")
    assert parse_sampler("ddim-5") == ("ddim", 5) and parse_sampler("default") == (None, None)


def _oracle_sweep(tmp_path: Path) -> Path:
    return _write(tmp_path, f"""
        name = "oracle-noise"
        description = "the oracle under depth noise (it ignores the cameras: both points must succeed)"
        [eval]
        policy = "oracle"
        tasks = ["{CHEAP_TASK}"]
        episodes = 1
        grid = {{ depth_noise = [0.0, 0.01] }}
        """)


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sweep")
    spec = _oracle_sweep(tmp)
    status = run_sweep(spec, tmp / "out", jobs=2)
    return spec, tmp / "out", status


def _fresh_process_capability() -> str:
    """The torch kernel set a new process with this environment runs, as the sweep's workers are."""
    code = "import torch; print(torch.backends.cpu.get_cpu_capability())"
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()


def test_local_sweep_runs_every_point_then_does_no_work(local_sweep):
    spec, out, status = local_sweep
    assert status["jobs_run"] == 2 and not status["failed"]
    results = sorted((out / "results").glob("*.json"))
    assert len(results) == 2
    for path in results:
        data = json.loads(path.read_text())
        assert data["sweep"]["sweep"] == "oracle-noise" and data["settings"]["depth_noise"] in (0.0, 0.01)
        assert data["summary"]["mean_success"] == 1.0
        assert data["provenance"]["platform"]["torch_cpu_capability"] == _fresh_process_capability()
    again = run_sweep(spec, out, jobs=2)
    assert again["jobs_run"] == 0
    assert [i["jobs_run"] for i in json.loads((out / "status.json").read_text())["invocations"]] == [2, 0]


def test_a_changed_sweep_file_is_refused_in_the_same_folder(local_sweep, tmp_path):
    _, out, _ = local_sweep
    other = _write(tmp_path, (out / "sweep.toml").read_text().replace("episodes = 1", "episodes = 3"))
    with pytest.raises(ValueError, match="holds another sweep file"):
        run_sweep(other, out)


def test_a_sweep_folder_in_use_by_another_run_is_refused_and_free_once_that_run_dies(tmp_path):

    spec, out = _oracle_sweep(tmp_path), tmp_path / "out"
    holder = subprocess.Popen([sys.executable, "-c", (
        "import sys, time\nfrom maniskill_dda.io import exclusive_folder_lock\n"
        f"with exclusive_folder_lock({str(out)!r}, 'sweep folder'):\n"
        "    print('held', flush=True)\n    time.sleep(600)\n")], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(FolderInUseError, match=rf"sweep folder {out} is in use by pid {holder.pid} on "):
            run_sweep(spec, out)
        assert not (out / "results").exists() and not (out / "status.json").exists()
    finally:
        holder.kill()
        holder.wait()
    assert run_sweep(spec, out)["jobs_run"] == 2  # the kernel released the dead run's lock


def test_sweep_report_tables_and_verdicts(local_sweep):
    _, out, _ = local_sweep
    text = sweep_report(out)
    assert (out / "table.md").read_text() == text and (out / "plot.png").stat().st_size > 0
    assert "## depth_noise" in text and "| 0.0 |" in text and "| 0.01 |" in text
    assert "depth_noise: 0.0 - 0.01: +0.0 points" in text
    assert "too small to decide (0.0 has 1 episode, 0.01 has 1 episode;" in text  # 1 episode per arm


def test_a_running_sweep_reports_what_is_missing_and_what_is_provisional(local_sweep, tmp_path):
    _, out, _ = local_sweep
    copy = tmp_path / "running"
    (copy / "results").mkdir(parents=True)
    (copy / "sweep.toml").write_text((out / "sweep.toml").read_text())
    clean, noisy = sorted((out / "results").glob("*.json"), key=lambda p: "0.01" in p.name)
    # a point still being evaluated: named after its point, no sweep record yet, episodes still to come
    partial = json.loads(clean.read_text())
    del partial["sweep"]
    partial["settings"]["episodes"] = 2
    (copy / "results" / clean.name).write_text(json.dumps(partial))
    text = sweep_report(copy, tmp_path / "t.md", tmp_path / "p.png")
    assert "| 0.0 |" in text and "| 1 of 2 |" in text
    assert "## Not run yet" in text and "1 of the 2 points of `sweep.toml` has no result yet" in text
    assert "- depth_noise=0.01" in text and "| 0.01 |" not in text
    (copy / "results" / noisy.name).write_text(noisy.read_text())
    text = sweep_report(copy, tmp_path / "t.md", tmp_path / "p.png")
    assert "Not run yet" not in text and "Provisional: 0.0 has 1 of 2 episodes." in text


def test_ray_backend_gives_the_local_result(local_sweep, tmp_path):
    ray = pytest.importorskip("ray", reason="the Ray backend needs the extra: pip install 'maniskill-dda[distributed]'")
    spec, local_out, _ = local_sweep
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        status = run_sweep(spec, tmp_path / "ray_out", backend="ray")
    finally:
        ray.shutdown()
    assert status["jobs_run"] == 2 and not status["failed"], status["failed"]

    def episodes(folder: Path) -> dict:
        keep = ("task", "seed", "variation", "instruction", "success", "num_predictions", "ended_by")
        return {p.name: [{k: e[k] for k in keep} for e in json.loads(p.read_text())["episodes"]]
                for p in sorted((folder / "results").glob("*.json"))}

    assert episodes(tmp_path / "ray_out") == episodes(local_out)


def test_spare_workers_split_an_evaluation_by_task(tmp_path):
    def job(name, tasks, kind="eval"):
        return {"kind": kind, "name": name, "tasks": tasks, "out": str(tmp_path / f"{name}.json")}

    five = ["a", "b", "c", "d", "e"]
    assert shard_counts([job("x", five)], 2) == [2]
    assert shard_counts([job("x", five), job("y", ["a", "b"])], 4) == [3, 1]
    assert shard_counts([job("x", ["a", "b"])], 8) == [2]  # at most one shard per task
    assert shard_counts([job("x", five), job("y", five)], 2) == [1, 1]
    assert shard_counts([job("t", five, kind="train")], 2) == [1]
    (tmp_path / "p.json").write_text("{}")
    assert shard_counts([job("p", five)], 2) == [1]  # a partial result resumes unsplit
    parts = shard_jobs(job("x", five), 2)
    assert [p["tasks"] for p in parts] == [["a", "b", "c"], ["d", "e"]]
    assert len({p["out"] for p in parts}) == 2 and all("/.shards/x/" in p["out"] for p in parts)


def test_a_sharded_evaluation_equals_the_single_process_one_and_resumes(tmp_path):
    def spec_in(name: str) -> Path:
        (tmp_path / name).mkdir()
        return _write(tmp_path / name, f"""
            name = "two-tasks"
            description = "the oracle on two tasks"
            [eval]
            policy = "oracle"
            tasks = ["{CHEAP_TASK}", "RLB-OpenDrawer-v1"]
            episodes = 1
            """)

    one, two = tmp_path / "single" / "out", tmp_path / "sharded" / "out"
    single = run_sweep(spec_in("single"), one, jobs=1)
    sharded_spec = spec_in("sharded")
    # As if an earlier sharded run was cut off after its first shard: that shard is kept, not rerun.
    _, [job], _ = pending_jobs(load_sweep(sharded_spec), two)
    first = shard_jobs(job, 2)[0]
    assert run_job(first)["ok"]
    kept = json.loads(Path(first["out"]).read_text())["episodes"]
    sharded = run_sweep(sharded_spec, two, jobs=2)
    assert not single["failed"] and not sharded["failed"], sharded["failed"]
    [a], [b] = sorted((one / "results").glob("*.json")), sorted((two / "results").glob("*.json"))
    a, b = json.loads(a.read_text()), json.loads(b.read_text())
    keep = ("task", "seed", "episode", "variation", "instruction", "success", "num_predictions", "ended_by", "steps")
    assert [{k: e[k] for k in keep} for e in a["episodes"]] == [{k: e[k] for k in keep} for e in b["episodes"]]
    assert [e for e in b["episodes"] if e["task"] in first["tasks"]] == kept  # timings too: not played again
    assert a["summary"]["mean_success"] == b["summary"]["mean_success"] == 1.0
    assert b["sweep"] == a["sweep"] and len(b["provenance"]["merged_from"]) == 2
    assert not (two / "results" / ".shards").exists()  # merged, then removed
    assert run_sweep(sharded_spec, two, jobs=2)["jobs_run"] == 0


def _config(seeds: list[list[bool]], **axes) -> dict:
    return {"axes": axes, "seeds": {i: {"T": s} for i, s in enumerate(seeds)}}


def test_bootstrap_difference_is_deterministic_and_separates_clear_gaps():
    good = _config([[True] * 9 + [False]] * 3, a="good")
    bad = _config([[False] * 9 + [True]] * 3, a="bad")
    d, lo, hi = bootstrap_difference(good, bad)
    assert d == pytest.approx(0.8) and 0 < lo < d < hi <= 1
    assert bootstrap_difference(good, bad) == (d, lo, hi)
    same = bootstrap_difference(good, _config([[True] * 9 + [False]] * 3, a="twin"))
    assert same[0] == 0 and same[1] < 0 < same[2]


def test_axis_values_sort_by_number_within_their_text():
    from maniskill_dda.sweeps.aggregate import _order

    assert sorted(["ddpm-100", "ddim-10", "ddim-2", "ddim-25", "ddim-1", "ddim-5"], key=_order) == \
        ["ddim-1", "ddim-2", "ddim-5", "ddim-10", "ddim-25", "ddpm-100"]
    assert sorted([0.03, 0.0, 0.01], key=_order) == [0.0, 0.01, 0.03]
    assert sorted(["relative", 2, "absolute"], key=_order) == [2, "absolute", "relative"]


def test_configurations_pool_seeds():
    results = [{"sweep": {"point": {"attention": "relative", "seed": s}}, "settings": {"tasks": ["T"], "episodes": 2},
                "episodes": [{"task": "T", "success": ok} for ok in outcome]}
               for s, outcome in ((0, [True, True]), (1, [True, False]))]
    (cfg,) = configurations(results)
    assert cfg["axes"] == {"attention": "relative"} and cfg["episodes"] == cfg["planned_episodes"] == 4
    assert cfg["success"] == 0.75 and cfg["seed_mean"] == 0.75 and cfg["seed_std"] == pytest.approx(0.3535, abs=1e-3)


@pytest.fixture
def toy_data(monkeypatch):
    from maniskill_dda import train as train_mod

    def load(paths, split, config, augment, **augment_settings):
        return toy.SyntheticDataset(32 if split == "train" else 8, 0 if split == "train" else 1), toy.STATS, \
            toy.SyntheticDataset.collate

    monkeypatch.setattr(train_mod, "load_datasets", load)


def test_training_points_resume_exactly_and_are_not_trained_twice(tmp_path, toy_data):
    from safetensors.torch import load_file

    from maniskill_dda import train as train_mod
    from maniskill_dda.sweeps.executors import run_job

    (tmp_path / "d.h5").write_bytes(b"")  # the synthetic loader ignores its contents
    raw = {"name": "toy", "train": {"policy": "_toy", "preset": "cpu", "data": [str(tmp_path / "d.h5")], "steps": 6,
                                    "set": {"cameras": ["front"], "image_size": 16}, "grid": {"hidden": [8]}},
           "eval": {"tasks": [CHEAP_TASK], "episodes": 1}}
    spec = validate_spec(raw)
    (job,), _, _ = pending_jobs(spec, tmp_path / "a")
    assert run_job(job)["ok"]
    (job_b,), _, _ = pending_jobs(spec, tmp_path / "b")
    # Interrupted after 3 of its 6 steps: the sweep resumes the run instead of starting over.
    train_mod.train("_toy", [tmp_path / "d.h5"], Path(job_b["run_dir"]), preset="cpu", steps=3, seed=0,
                    overrides={**job_b["overrides"], "train_steps": 3}, progress=False)
    assert run_job(job_b)["ok"]
    marker = json.loads((Path(job_b["run_dir"]) / "sweep_point.json").read_text())
    assert marker["step"] == 6 and marker["config"] == job_b["config"]
    weights = [load_file(Path(j["run_dir"]) / "last" / "model.safetensors") for j in (job, job_b)]
    assert all((weights[0][k] == weights[1][k]).all() for k in weights[0])
    train_left, _, _ = pending_jobs(spec, tmp_path / "b")
    assert train_left == []


SWEEPS = sorted((Path(__file__).resolve().parents[1] / "leaderboard" / "sweeps").glob("*/sweep.toml"))


@pytest.mark.parametrize("path", SWEEPS, ids=[p.parent.name for p in SWEEPS])
def test_committed_sweep_files_validate_and_their_tables_regenerate(path, tmp_path):
    spec = load_sweep(path)
    assert spec.name == path.parent.name
    if (path.parent / "results").is_dir():
        assert sweep_report(path.parent, tmp_path / "table.md", tmp_path / "plot.png") == \
            (path.parent / "table.md").read_text(), f"stale: run `mdda sweep report {path.parent}`"
        readme = path.parents[2] / "README.md"  # leaderboard/README.md holds the sweep blocks
        name, summary = readme_summary(path.parent, readme)
        assert readme_table(readme.read_text(), *readme_markers(name)) == summary, \
            f"stale README block: run `mdda sweep report leaderboard/sweeps/{name} --readme leaderboard/README.md`"


def test_committed_leaderboard_lists_every_result_and_runs_only_what_is_missing():
    from maniskill_dda.sweeps.leaderboard import _complete, leaderboard_jobs, load_leaderboard

    root = Path(__file__).resolve().parents[1] / "leaderboard"
    board = load_leaderboard(root / "leaderboard.toml")
    committed = {p.stem for p in (root / "results").glob("*.json")}
    assert committed <= set(board["entries"]), f"results without an entry: {committed - set(board['entries'])}"
    train_jobs, eval_jobs = leaderboard_jobs(board, root)
    for job in eval_jobs:  # only a missing or unfinished result is evaluated again
        assert not _complete(Path(job["out"]), tuple(job["tasks"]), job["episodes"])
    for job in train_jobs:  # a missing checkpoint is trained once, then evaluated from the leaderboard folder
        assert not (root / "checkpoints" / job["name"] / "best").exists()
        assert any(e["checkpoint"] == job["install_to"] for e in eval_jobs)


def test_leaderboard_runs_only_the_named_entries(tmp_path):
    from maniskill_dda.sweeps.leaderboard import leaderboard_jobs, load_leaderboard

    (tmp_path / "results").mkdir()
    (tmp_path / "lb.toml").write_text(textwrap.dedent("""\
        [protocol]
        runs = "%s"
        [entries.o]
        policy = "oracle"
        eval_suite = "foundation5"
        [entries.t]
        policy = "3dda"
        train_suite = "foundation5"
        steps = 10
        eval_suite = "foundation5"
        [entries.t_ddpm]
        checkpoint_of = "t"
        eval_suite = "foundation5"
        sampler = "ddpm-100"
        """ % (tmp_path / "runs")))
    board = load_leaderboard(tmp_path / "lb.toml")
    train, evals = leaderboard_jobs(board, tmp_path, entries_only=("o",))
    assert train == [] and [j["name"] for j in evals] == ["o"]
    # an entry evaluated from another's checkpoint brings that checkpoint's training along
    train, evals = leaderboard_jobs(board, tmp_path, entries_only=("t_ddpm",))
    assert [j["name"] for j in train] == ["t"] and [j["name"] for j in evals] == ["t_ddpm"]
    assert evals[0]["checkpoint"] == train[0]["install_to"]
    with pytest.raises(ValueError, match=r"unknown leaderboard entry \['nope'\].*'t_ddpm'"):
        leaderboard_jobs(board, tmp_path, entries_only=("nope",))


def test_leaderboard_file_errors_name_the_problem(tmp_path):
    from maniskill_dda.sweeps.leaderboard import load_leaderboard

    def bad(text: str, match: str) -> None:
        (tmp_path / "lb.toml").write_text(textwrap.dedent(text))
        with pytest.raises(ValueError, match=match):
            load_leaderboard(tmp_path / "lb.toml")

    bad("[entries.a]\npolicy = 'oracle'\n", "'eval_suite' is required")
    bad("[entries.a]\npolicy = '3dda'\neval_suite = 'foundation5'\n", "needs 'train_suite'")
    bad("[entries.a]\ncheckpoint_of = 'b'\neval_suite = 'foundation5'\n", "checkpoint_of must name")
    bad("[entries.a]\npolicy = 'oracle'\neval_suite = 'nope'\n", "unknown suite 'nope'")
    bad("[protocol]\nepisodez = 3\n[entries.a]\npolicy = 'oracle'\neval_suite = 'foundation5'\n", "episodez")


def test_leaderboard_installs_a_finished_run_as_its_checkpoint(tmp_path):
    from maniskill_dda.sweeps.leaderboard import _install

    run = tmp_path / "runs" / "x"
    (run / "best").mkdir(parents=True)
    (run / "best" / "model.safetensors").write_bytes(b"weights")
    (run / "run.json").write_text('{"steps": 5}')
    (run / "validation.json").write_text("[]")
    (run / "last").mkdir()  # the resume state stays in the run folder
    dest = tmp_path / "checkpoints" / "x"
    dest.parent.mkdir()
    _install({"run_dir": str(run), "install_to": str(dest)})
    assert (dest / "best" / "model.safetensors").read_bytes() == b"weights"
    assert (dest / "run.json").read_text() == '{"steps": 5}' and (dest / "validation.json").is_file()
    assert not (dest / "last").exists() and [p.name for p in dest.parent.iterdir()] == ["x"]


def test_a_checkpoint_too_large_for_git_is_refused_and_stays_in_its_run(tmp_path):
    from maniskill_dda.sweeps.leaderboard import MAX_CHECKPOINT_BYTES, _install

    run = tmp_path / "runs" / "x"
    (run / "best").mkdir(parents=True)
    with open(run / "best" / "model.safetensors", "wb") as f:
        f.truncate(MAX_CHECKPOINT_BYTES + 1)  # sparse: costs no disk
    dest = tmp_path / "checkpoints" / "x"
    dest.parent.mkdir()
    with pytest.raises(ValueError, match=r"50\.0 MiB, more than the 50 MiB.*smaller preset"):
        _install({"run_dir": str(run), "install_to": str(dest)})
    assert list(dest.parent.iterdir()) == [] and (run / "best" / "model.safetensors").is_file()
    with open(run / "best" / "model.safetensors", "r+b") as f:
        f.truncate(MAX_CHECKPOINT_BYTES)  # at the limit: installed
    _install({"run_dir": str(run), "install_to": str(dest)})
    assert (dest / "best" / "model.safetensors").stat().st_size == MAX_CHECKPOINT_BYTES


def test_an_oversized_checkpoint_fails_its_entry_and_the_others_still_run(tmp_path, monkeypatch):
    from maniskill_dda.tasks import suites

    from maniskill_dda.sweeps import executors
    from maniskill_dda.sweeps import leaderboard as lb

    monkeypatch.setitem(suites.SUITES, "tiny1", suites.Suite("tiny1", (CHEAP_TASK,), ("front",), 1, "one cheap task"))
    (tmp_path / "results").mkdir()
    (tmp_path / "lb.toml").write_text(oracle_board(tmp_path / "runs", textwrap.dedent("""\
        [entries.big]
        policy = "3dda"
        preset = "cpu"
        train_suite = "tiny1"
        demos_per_task = 1
        steps = 1
        eval_suite = "tiny1"
        """)))
    real_run_local = executors.run_local

    def train_huge(batch, workers=1):  # a "training" that leaves weights too large for git
        if batch and batch[0]["kind"] == "train":
            for j in batch:
                (Path(j["run_dir"]) / "best").mkdir(parents=True)
                with open(Path(j["run_dir"]) / "best" / "model.safetensors", "wb") as f:
                    f.truncate(lb.MAX_CHECKPOINT_BYTES + 1)
            return [{"name": j["name"], "kind": "train", "ok": True, "error": None, "seconds": 0.0} for j in batch]
        return real_run_local(batch, workers=workers)

    monkeypatch.setattr(lb, "_prepare_suite_data", lambda job, jobs=1: None)
    monkeypatch.setattr("maniskill_dda.sweeps.executors.run_local", train_huge)
    status = lb.run_leaderboard(tmp_path / "lb.toml", readme=None)
    assert [(f["name"], f["kind"]) for f in status["failed"]] == [("big", "train")]
    assert "MiB" in status["failed"][0]["error"] and status["eval"] == 1
    assert not (tmp_path / "checkpoints" / "big").exists()
    assert {p.name for p in (tmp_path / "results").iterdir()} == {"o.json"}  # the oracle was still evaluated


def test_reevaluating_an_entry_replaces_its_result_or_gives_the_old_one_back(tmp_path, monkeypatch):
    from maniskill_dda.tasks import suites

    from maniskill_dda.sweeps import leaderboard as lb

    monkeypatch.setitem(suites.SUITES, "tiny1", suites.Suite("tiny1", (CHEAP_TASK,), ("front",), 1, "one cheap task"))
    (tmp_path / "results").mkdir()
    (tmp_path / "lb.toml").write_text(oracle_board(tmp_path / "runs"))
    result = tmp_path / "results" / "o.json"
    assert lb.run_leaderboard(tmp_path / "lb.toml", readme=None)["eval"] == 1
    old = json.loads(result.read_text())
    old["created"] = old["updated"] = "2000-01-01T00:00:00+00:00"  # marks the result this test wrote
    result.write_text(json.dumps(old))
    assert lb.run_leaderboard(tmp_path / "lb.toml", readme=None)["eval"] == 0  # complete: nothing to do
    assert lb.run_leaderboard(tmp_path / "lb.toml", readme=None, reevaluate=True, dry_run=True)["eval"] == 1

    def broken(batch, workers=1):
        return [{"name": j["name"], "kind": j["kind"], "ok": False, "error": "RuntimeError: boom", "seconds": 0.0}
                for j in batch]

    with monkeypatch.context() as m:
        m.setattr("maniskill_dda.sweeps.executors.run_local", broken)
        status = lb.run_leaderboard(tmp_path / "lb.toml", readme=None, reevaluate=True)
    assert [f["name"] for f in status["failed"]] == ["o"]
    assert json.loads(result.read_text()) == old  # the failed re-evaluation gave the old result back

    assert lb.run_leaderboard(tmp_path / "lb.toml", readme=None, reevaluate=True)["eval"] == 1
    new = json.loads(result.read_text())
    assert new["created"] != old["created"]  # evaluated again, at today's code
    assert [(e["task"], e["seed"], e["success"]) for e in new["episodes"]] == \
        [(e["task"], e["seed"], e["success"]) for e in old["episodes"]]
    assert {p.name for p in (tmp_path / "results").iterdir()} == {"o.json"}  # the set-aside result is gone


def test_reevaluating_a_sweep_replaces_its_results_or_gives_the_old_ones_back(tmp_path, monkeypatch):
    from maniskill_dda.sweeps import runner

    spec = _oracle_sweep(tmp_path)
    out = tmp_path / "out"
    assert run_sweep(spec, out)["jobs_run"] == 2
    results = sorted((out / "results").glob("*.json"))
    old = {}
    for path in results:
        data = json.loads(path.read_text())
        data["created"] = data["updated"] = "2000-01-01T00:00:00+00:00"  # marks the results this test wrote
        path.write_text(json.dumps(data))
        old[path.name] = data
    assert run_sweep(spec, out)["jobs_run"] == 0  # complete: nothing to do
    assert run_sweep(spec, out, reevaluate=True, dry_run=True)["eval"] == 2

    def broken(batch, workers=1, done=None):
        return [{"name": j["name"], "kind": j["kind"], "ok": False, "error": "RuntimeError: boom", "seconds": 0.0}
                for j in batch]

    with monkeypatch.context() as m:
        m.setattr(runner, "run_local", broken)
        status = run_sweep(spec, out, reevaluate=True)
    assert len(status["failed"]) == 2
    assert {p.name: json.loads(p.read_text()) for p in results} == old  # nothing lost

    assert run_sweep(spec, out, reevaluate=True)["jobs_run"] == 2
    for path in results:
        new = json.loads(path.read_text())
        assert new["created"] != old[path.name]["created"] and new["sweep"] == old[path.name]["sweep"]
        assert [(e["task"], e["seed"], e["success"]) for e in new["episodes"]] == \
            [(e["task"], e["seed"], e["success"]) for e in old[path.name]["episodes"]]
    assert sorted(p.name for p in (out / "results").iterdir()) == [p.name for p in results]  # no set-aside left


def test_a_suite_sweep_collects_its_demos_with_the_sweeps_jobs_once(tmp_path, monkeypatch):
    from maniskill_dda.data import collect, training_set
    from maniskill_dda.sweeps import runner

    calls = []

    def fake_collect(suite, out, episodes=None, jobs=1, **_):
        calls.append((suite, episodes, jobs))
        Path(out).mkdir(parents=True, exist_ok=True)

    def fake_build(folders, out, progress=True):
        Path(out).write_bytes(b"built")

    monkeypatch.setattr(collect, "collect_suite", fake_collect)
    monkeypatch.setattr(training_set, "build_training_set", fake_build)
    raw = json.loads(json.dumps(TRAINED))
    del raw["train"]["data"]
    raw["train"].update(suite="foundation5", demos_per_task=3)
    spec = validate_spec(raw)
    data = runner._prepare_data(spec, tmp_path, jobs=2)
    assert data == (str(tmp_path / "data" / "foundation5-3.h5"),)
    assert calls == [("foundation5", 3, 2)]
    runner._prepare_data(spec, tmp_path, jobs=2)  # built already: nothing is collected again
    assert len(calls) == 1


def test_a_trained_suite_sweep_evaluates_without_collecting_its_demos_again(tmp_path, monkeypatch):
    from maniskill_dda.data import collect
    from maniskill_dda.sweeps import runner

    def no_collect(*_, **__):
        raise AssertionError("every point is trained: no demos should be collected")

    spec_path, out = _two_arm_suite_sweep(tmp_path), tmp_path / "out"
    _mark_trained(spec_path, out, 2)  # the trainings finished earlier; the demos were cleaned up since
    ran = []
    monkeypatch.setattr(collect, "collect_suite", no_collect)
    monkeypatch.setattr(runner, "run_local", lambda batch, workers, done: ran.extend(batch) or [])
    run_sweep(spec_path, out)
    assert sorted(j["kind"] for j in ran) == ["eval", "eval"]


def _two_arm_suite_sweep(tmp_path: Path) -> Path:
    return _write(tmp_path, """\
        name = "attn"
        [train]
        policy = "3dda"
        preset = "cpu"
        suite = "foundation5"
        demos_per_task = 3
        steps = 10
        seeds = [0]
        grid = { attention = ["relative", "absolute"] }
        [eval]
        tasks = ["RLB-SlideBlock-v1"]
        episodes = 2
        grid = { sampler = ["ddim-10"] }
        """)


def _mark_trained(spec_path: Path, out: Path, n: int) -> list[str]:
    """Mark the first ``n`` training points of the sweep as finished; returns their names."""
    from maniskill_dda.sweeps import runner

    spec = load_sweep(spec_path)
    train_jobs, _, _ = pending_jobs(spec, out, runner._planned_data(spec, out))
    for job in train_jobs[:n]:
        Path(job["run_dir"]).mkdir(parents=True)
        (Path(job["run_dir"]) / "sweep_point.json").write_text(json.dumps({"config": job["config"]}))
    return [j["name"] for j in train_jobs[:n]]


def test_evaluate_only_evaluates_the_trained_points_and_trains_nothing(tmp_path, monkeypatch):
    from maniskill_dda.data import collect
    from maniskill_dda.sweeps import runner

    spec_path, out = _two_arm_suite_sweep(tmp_path), tmp_path / "out"
    (trained,) = _mark_trained(spec_path, out, 1)
    monkeypatch.setattr(collect, "collect_suite", lambda *a, **k: pytest.fail("nothing may be collected"))
    batches = []
    monkeypatch.setattr(runner, "run_local", lambda batch, workers, done: batches.append(batch) or [])
    status = run_sweep(spec_path, out, evaluate_only=True)
    ran = [j for b in batches for j in b]
    assert [j["kind"] for j in ran] == ["eval"] and Path(ran[0]["checkpoint"]).parent.name == trained
    assert len(status["waiting_for_training"]) == 1 and trained not in status["waiting_for_training"][0]
    assert run_sweep(spec_path, out, evaluate_only=True, dry_run=True) == {"train": 0, "eval": 1, "failed": []}


def test_an_evaluated_training_point_records_the_validation_of_the_weights_it_evaluated(tmp_path):
    from maniskill_dda.sweeps.executors import _training_record
    from maniskill_dda.train import best_validation, selection_error

    rows = [{"step": 1000, "val/first_position_error_cm": 9.0, "val/later_position_error_cm": 4.0},
            {"step": 2000, "val/first_position_error_cm": 5.0, "val/later_position_error_cm": 6.0},
            {"step": 3000, "val/first_position_error_cm": 7.0, "val/later_position_error_cm": 2.0},
            {"step": 4000, "val/first_position_error_cm": 6.0, "val/later_position_error_cm": 1.0}]
    # best = the lowest max(first, later): step 2000 (6.0) ties step 4000 (6.0); training kept the first.
    assert [selection_error(r) for r in rows] == [9.0, 6.0, 7.0, 6.0]
    assert best_validation(rows)["step"] == 2000 and best_validation([]) is None
    run = tmp_path / "run"
    (run / "best").mkdir(parents=True)
    (run / "validation.json").write_text(json.dumps(rows))
    trained = {"checkpoint": str(run / "best"), "record": {"train": {"steps": 4000}}}
    assert _training_record(trained) == {"validation": rows[1]}
    assert _training_record({**trained, "record": {"train": None}}) == {}  # a committed checkpoint: not ours
    assert _training_record({**trained, "checkpoint": str(tmp_path / "elsewhere" / "best")}) == {}
    assert _training_record({**trained, "record_key": "leaderboard"}) == {}  # leaderboard records stay as they are


def test_the_report_shows_first_and_later_keypose_validation_beside_success(tmp_path):
    def result(attention: str, seed: int, first: float) -> dict:
        return {"sweep": {"point": {"attention": attention, "seed": seed},
                          "validation": {"val/first_position_error_cm": first, "val/later_position_error_cm": 2.0}},
                "settings": {"tasks": ["T"], "episodes": 1}, "episodes": [{"task": "T", "success": True}]}

    from maniskill_dda.sweeps.aggregate import _axis_table

    configs = configurations([result("relative", 0, 4.0), result("relative", 1, 6.0), result("absolute", 0, 9.0)])
    table = _axis_table(configs, "attention", ["T"])
    assert "val. first keypose (cm) | val. later keyposes (cm) |" in table
    assert "| 5.0 ± 1.4 | 2.0 ± 0.0 | 2 | 2 |" in table  # relative: two seeds
    assert "| 9.0 | 2.0 | 1 | 1 |" in table
    plain = _axis_table(configurations([{**result("relative", 0, 4.0), "sweep": {"point": {"attention": "relative"}}}]),
                        "attention", ["T"])
    assert "val." not in plain  # evaluation-only sweeps keep their columns


COMMITTED_RUNS = sorted(p.parent for p in (Path(__file__).resolve().parents[1] / "leaderboard" / "sweeps")
                        .glob("*/runs/*/sweep_point.json"))


@pytest.mark.parametrize("run", COMMITTED_RUNS, ids=[f"{p.parents[1].name}/{p.name}" for p in COMMITTED_RUNS])
def test_committed_sweep_weights_restore_as_trained_points_of_their_sweep(run, tmp_path):
    import shutil

    from safetensors import safe_open

    from maniskill_dda.sweeps.leaderboard import MAX_CHECKPOINT_BYTES
    from maniskill_dda.sweeps.runner import _trained

    marker = json.loads((run / "sweep_point.json").read_text())
    spec = load_sweep(run.parents[1] / "sweep.toml")
    (point,) = [p for p in spec.train_points(tuple(marker["config"]["data"])) if p.name == run.name]
    assert marker["config"] == point.config() and marker["step"] == point.steps
    config = json.loads((run / "best" / "config.json").read_text())
    assert point.axes and all(config[k] == v for k, v in point.axes.items())  # the weights are of their point
    with safe_open(run / "best" / "model.safetensors", "pt") as f:
        assert len(list(f.keys())) > 0
    assert sum(p.stat().st_size for p in run.rglob("*") if p.is_file()) <= MAX_CHECKPOINT_BYTES
    out = tmp_path / "out"
    assert not _trained(point, out)
    shutil.copytree(run, out / "runs" / run.name)
    assert _trained(point, out)  # what the PROTOCOL promises: copied into OUT/runs, the point needs no training


def test_reevaluating_a_committed_sweep_plans_every_point_from_its_committed_runs(capsys):
    # the runs were trained on a data file that is not on this machine; their evaluation needs none
    sweep = Path(__file__).resolve().parents[1] / "leaderboard" / "sweeps" / "attention"
    assert run_sweep(sweep / "sweep.toml", sweep, dry_run=True, evaluate_only=True)["eval"] == 0  # all complete
    planned = run_sweep(sweep / "sweep.toml", sweep, dry_run=True, reevaluate=True)
    assert planned["train"] == 0
    assert planned["eval"] == len(list((sweep / "results").glob("*.json"))) == len(list((sweep / "runs").iterdir()))
    listed = capsys.readouterr().out
    assert all(f"eval  {p.stem}" in listed for p in (sweep / "results").glob("*.json"))


def test_a_verdict_is_provisional_while_training_seeds_are_missing(tmp_path):
    sweep = Path(__file__).resolve().parents[1] / "leaderboard" / "sweeps" / "attention"
    (tmp_path / "results").mkdir()
    (tmp_path / "sweep.toml").write_text((sweep / "sweep.toml").read_text())
    for arm in ("relative", "absolute"):  # one evaluated training seed per arm, of the three the file plans
        first = sorted((sweep / "results").glob(f"attention={arm},seed=0-*.json"))[0]
        (tmp_path / "results" / first.name).write_text(first.read_text())
    text = sweep_report(tmp_path, tmp_path / "t.md", tmp_path / "p.png")
    assert text.count("| 1 of 3 | 125 |") == 2
    assert "Provisional: absolute has 1 of 3 training seeds; relative has 1 of 3 training seeds." in text


def test_the_report_tabulates_failure_classes_per_point_with_seeds_pooled(tmp_path, monkeypatch):
    import maniskill_dda.sweeps.aggregate as agg

    def episode(task: str, success: bool, failure: str | None) -> dict:
        return {"task": task, "success": success, "seed": 0, "failure_class": None if success else failure,
                "steps": []}

    def result(attention: str, seed: int, episodes: list[dict]) -> dict:
        return {"sweep": {"sweep": "s", "point": {"attention": attention, "seed": seed},
                          "eval": {"episodes": 2, "seed": 1_000_000}, "checkpoint": "ck"}, "provenance": {},
                "settings": {"tasks": ["RLB-A-v1"], "episodes": 2}, "episodes": episodes}

    results = [result("relative", 0, [episode("RLB-A-v1", False, "wrong_object"), episode("RLB-A-v1", True, None)]),
               result("relative", 1, [episode("RLB-A-v1", False, "wrong_object"),
                                      episode("RLB-A-v1", False, "missed_grasp")]),
               result("absolute", 0, [episode("RLB-A-v1", False, "out_of_predictions"),
                                      episode("RLB-A-v1", False, "out_of_predictions")])]
    monkeypatch.setattr(agg, "load_sweep_results", lambda *a, **k: results)
    text = sweep_report(tmp_path, tmp_path / "t.md", tmp_path / "p.png")
    table = text[text.index("## Why episodes failed"):]
    assert "| point | task | failed | main failure | wrong_object | missed_grasp | out_of_predictions |" in table
    assert "| attention=relative | RLB-A-v1 | 3/4 | wrong_object | 2 | 1 |  |" in table  # both seeds in one row
    assert "| attention=absolute | RLB-A-v1 | 2/2 | out_of_predictions |  |  | 2 |" in table
    for r in results:  # results from before the taxonomy: no section
        for e in r["episodes"]:
            del e["failure_class"]
    assert "## Why episodes failed" not in sweep_report(tmp_path, tmp_path / "t.md", tmp_path / "p.png")


def test_the_readme_summary_repeats_the_reports_verdicts_against_the_best_value_and_splices_in_place(
        tmp_path, monkeypatch):
    import maniskill_dda.sweeps.aggregate as agg

    def result(sampler: str, successes: dict[str, list[bool]]) -> dict:
        episodes = [{"task": t, "success": o, "seed": i} for t, outs in successes.items() for i, o in enumerate(outs)]
        return {"sweep": {"sweep": "s", "point": {"sampler": sampler}, "eval": {"episodes": 4, "seed": 1_000_000},
                          "checkpoint": "ck"}, "provenance": {},
                "settings": {"tasks": list(successes), "episodes": 4}, "episodes": episodes}

    arms = {"ddim-1": {"RLB-A-v1": [False] * 4, "RLB-B-v1": [True, False, False, False]},
            "ddim-10": {"RLB-A-v1": [True] * 4, "RLB-B-v1": [True, True, True, False]},
            "ddim-5": {"RLB-A-v1": [True, True, False, False], "RLB-B-v1": [False] * 4}}
    results = [result(k, v) for k, v in arms.items()]
    monkeypatch.setattr(agg, "load_sweep_results", lambda *a, **k: results)  # these results, not files
    folder = tmp_path / "s"
    folder.mkdir()
    report = sweep_report(folder)
    readme = tmp_path / "README.md"
    name, summary = readme_summary(folder, readme)
    start, end = readme_markers(name)
    readme.write_text(f"# top\n\n{start}\nold\n{end}\n\ntail\n")
    assert write_readme_summary(folder, readme) == summary
    spliced = readme.read_text()
    assert write_readme_summary(folder, readme) == summary and readme.read_text() == spliced  # idempotent
    assert name == "s" and spliced.startswith("# top\n") and spliced.endswith(f"{end}\n\ntail\n")
    assert readme_table(spliced, start, end) == summary and "old" not in summary
    (tmp_path / "bare.md").write_text("# no block\n")
    with pytest.raises(ValueError, match="sweep:s:start"):
        write_readme_summary(folder, tmp_path / "bare.md")
    verdicts = [line for line in summary.splitlines() if line.startswith("- sampler:")]
    # two lines, each against the best arm (ddim-10, 7 of 8), each the very line of table.md
    assert len(verdicts) == 2 and all("ddim-10" in v and v in report for v in verdicts)
    assert "ddim-1 - ddim-5" not in summary and "ddim-1 - ddim-5" in report
    rows = {line.split(" | ")[0].strip("| "): line for line in summary.splitlines() if line.startswith("| ddim")}
    assert [*rows] == ["ddim-1", "ddim-5", "ddim-10"]  # in the axis' own order
    assert "| A 0.0 |" in rows["ddim-1"] and "| B 0.0 |" in rows["ddim-5"] and "| B 75.0 |" in rows["ddim-10"]
    assert "**87.5**" in rows["ddim-10"] and "[s/table.md](s/table.md)" in summary
