"""benchmarks/calvin_expert_success.py: a real one-seed sweep, its resume, and the generated table."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "calvin_expert_success.py"
_spec = importlib.util.spec_from_file_location("calvin_expert_success", _PATH)
ces = importlib.util.module_from_spec(_spec)
sys.modules["calvin_expert_success"] = ces
_spec.loader.exec_module(ces)


def _row(ok: int, starts: int, setup_failed: tuple[int, ...] = ()) -> dict:
    return {"succeeded": ok, "starts": starts, "failed": [], "seconds": 60.0,
            "setup_failed": [{"seed": s, "reason": "set-up chain failed"} for s in setup_failed]}


def test_a_sweep_records_each_subtask_and_a_rerun_does_no_work(tmp_path, monkeypatch):
    out = tmp_path / "A.json"
    record = ces.sweep("A", 1, out, ["open_drawer"])
    row = record["subtasks"]["open_drawer"]
    assert (row["succeeded"], row["starts"], row["setup_failed"]) == (1, 1, [])
    assert json.loads(out.read_text()) == json.loads(json.dumps(record))
    assert record["provenance"]["git_commit"] is not None and row["commit"] == record["provenance"]["git_commit"]

    import maniskill_dda.data.expert as expert

    def no_work(*_a, **_k):
        raise AssertionError("a finished subtask ran again")
    monkeypatch.setattr(expert, "run_expert", no_work)
    assert ces.sweep("A", 1, out, ["open_drawer"])["subtasks"] == record["subtasks"]
    with pytest.raises(SystemExit, match="variant A with 1 seeds, not D with 1"):
        ces.sweep("D", 1, out, ["open_drawer"])
    with pytest.raises(SystemExit, match="no expert for"):
        ces.sweep("A", 1, out, ["juggle_the_blocks"])


def test_a_reset_that_raises_is_that_seeds_set_up_failure_and_the_sweep_goes_on(tmp_path, monkeypatch):
    real = ces.set_up_subtask

    def flaky(env, executor, name, seed):
        if seed == 0:
            raise RuntimeError("could not place the blocks")
        return real(env, executor, name, seed)
    monkeypatch.setattr(ces, "set_up_subtask", flaky)
    row = ces.sweep("A", 2, tmp_path / "A.json", ["turn_on_led"])["subtasks"]["turn_on_led"]
    assert row["setup_failed"] == [{"seed": 0, "reason": "RuntimeError: could not place the blocks"}]
    assert (row["succeeded"], row["starts"]) == (1, 1)


def test_the_table_names_the_worst_subtask_and_counts_failed_set_ups_apart():
    a = {"variant": "A", "seeds": 50, "provenance": {"git_commit": "abc"},
         "subtasks": {"open_drawer": _row(50, 50), "stack_block": _row(45, 48, (3, 7)), "turn_on_led": _row(49, 50)}}
    d = {"variant": "D", "seeds": 50, "provenance": {"git_commit": "abc"},
         "subtasks": {"open_drawer": dict(_row(40, 50), commit="def")}}
    text = ces.table([d, a])
    lines = text.splitlines()
    assert lines[0].startswith("| subtask | env A (50 seeds) | env D (50 seeds) |")
    assert "| stack_block | 45/48 (2 set-ups failed) | - |" in lines
    assert "| **worst subtask** | stack_block 94% | open_drawer 80% |" in lines
    assert "| **all subtasks** | 144/148 (97.3%) | 40/50 (80.0%) |" in lines
    assert "commit abc, def." in text  # a row measured later names its own commit
