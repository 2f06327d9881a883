"""`make demo`: the committed checkpoint is evaluated and reproduces the committed outcomes of its platform."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from maniskill_dda.cli import DEMO_CHECKPOINT, DEMO_RESULT, PLATFORM_RESULTS, print_reproduction
from maniskill_dda.io import read_json
from maniskill_dda.kernels import NATIVE_KERNELS_ENV
from maniskill_dda.policies.base import make_config

ROOT = Path(__file__).resolve().parents[1]


def test_demo_reproduces_the_committed_result(tmp_path):
    """As `make demo` runs it (a fresh `mdda` process, torch pinned to AVX2): on a platform with a committed
    record every outcome matches it; elsewhere the demo names the other platform and the measured spread."""
    if not (ROOT / DEMO_CHECKPOINT).is_dir():
        pytest.skip("no committed checkpoint")
    env = {k: v for k, v in os.environ.items() if k not in ("ATEN_CPU_CAPABILITY", NATIVE_KERNELS_ENV)}
    proc = subprocess.run([sys.executable, "-m", "maniskill_dda.cli", "demo", "--episodes", "1", "--out",
                           str(tmp_path / "demo")], cwd=ROOT, env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = proc.stdout
    assert "| oracle | **mean** | 100.0 |" in out
    line = next(x for x in out.splitlines() if x.startswith("reproduced "))
    done, total = map(int, line.split()[1].split("/"))
    assert total == 5
    if "it was made on this platform" in out:
        assert done == total, out  # same seeds + same checkpoint + same platform = same outcomes
    else:
        assert "it was made on another platform" in out and "expected difference" in out, out
    assert (tmp_path / "demo" / "3dda.json").is_file()


def _result(platform: dict, outcomes: dict[tuple[str, int], bool]) -> dict:
    return {"provenance": {"platform": platform},
            "episodes": [{"task": t, "seed": s, "success": ok} for (t, s), ok in outcomes.items()]}


def test_the_demo_compares_with_the_record_of_its_own_platform(capsys):
    here = {"cpu": "X", "cpu_isa": "avx512", "torch_cpu_capability": "AVX2", "renderer": "r"}
    old = {"cpu": "X", "renderer": "r"}  # a record from before the kernels were recorded
    mine = _result(here, {("A", 1): True, ("A", 2): False})
    refs = [(Path("main.json"), _result(old, {("A", 1): True, ("A", 2): True})),
            (Path("main.avx512-AVX2.json"), _result(here, {("A", 1): True, ("A", 2): False}))]
    print_reproduction(mine, refs)
    out = capsys.readouterr().out
    assert "reproduced 2/2 episode outcomes of the committed result main.avx512-AVX2.json" in out
    assert "made on this platform" in out
    print_reproduction(mine, refs[:1] + [(Path("main.avx2-AVX2.json"), _result({**here, "cpu_isa": "avx2"},
                                                                                  {("A", 1): True, ("A", 2): True}))])
    out = capsys.readouterr().out
    assert "reproduced 1/2 episode outcomes of the committed result main.json" in out
    assert "differs: A seed 2: committed success, now failure" in out
    assert "made on another platform" in out and "agree on 2/2 outcomes" in out


def test_committed_platform_records_repeat_their_result_on_another_platform():
    """Each record in leaderboard/platforms/ evaluates the same checkpoint, tasks, seeds and settings as the
    committed result it is named after, on a platform that differs from that result's."""
    from maniskill_dda.evaluation.policies import resolve_checkpoint
    from maniskill_dda.provenance import platform_differences

    records = sorted((ROOT / PLATFORM_RESULTS).glob("*.json"))
    assert any(p.name.startswith(DEMO_RESULT.stem + ".") for p in records), "the demo's result has no such record"
    for path in records:
        main = ROOT / "leaderboard" / "results" / (path.name.split(".")[0] + ".json")
        record, result = read_json(path, "result"), read_json(main, "result")
        assert resolve_checkpoint(record["policy"]["checkpoint"], path) == \
            resolve_checkpoint(result["policy"]["checkpoint"], main)
        mine, theirs = record["policy"]["config"], result["policy"]["config"]
        assert {k: mine[k] for k in theirs} == theirs
        defaults = make_config(theirs["policy"], None).to_dict()  # fields added since: at their defaults
        assert {k: mine[k] for k in set(mine) - set(theirs)} == {k: defaults[k] for k in set(mine) - set(theirs)}
        keys = ("tasks", "episodes", "seed", "depth_noise", "sampler", "steps")
        assert {k: record["settings"][k] for k in keys} == {k: result["settings"][k] for k in keys}
        assert platform_differences(record["provenance"]["platform"], result["provenance"]["platform"], True)
        isa, kernels = path.name.split(".")[1].split("-")
        assert (record["provenance"]["platform"]["cpu_isa"], record["provenance"]["platform"]["torch_cpu_capability"]) \
            == (isa, kernels)
