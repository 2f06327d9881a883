"""The committed leaderboard: results validate, their checkpoints load, and the README table is generated."""

from __future__ import annotations

from pathlib import Path

import pytest

from maniskill_dda.evaluation import evaluate, make_policy, validate_result
from maniskill_dda.report import (
    README_END,
    README_START,
    comparison_table,
    find_results,
    leaderboard_text,
    readme_table,
    report,
    splice_readme,
    table_rows,
)

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "leaderboard" / "results"


def _committed() -> list[dict]:
    if not RESULTS.is_dir() or not any(RESULTS.glob("*.json")):
        return []
    return [validate_result(f) for f in find_results([RESULTS])]


def test_splice_replaces_only_the_block(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text(f"# title\n\nbefore\n{README_START}\nold table\n{README_END}\nafter\n")
    spliced = splice_readme(readme.read_text(), "| a |\n")
    assert readme_table(spliced) == "| a |\n"
    assert spliced.startswith("# title\n\nbefore\n") and spliced.endswith(f"{README_END}\nafter\n")
    assert splice_readme(spliced, "| a |\n") == spliced  # idempotent
    with pytest.raises(ValueError, match="no leaderboard block"):
        splice_readme("# no markers\n", "| a |\n")


def test_report_writes_the_readme_block(tmp_path):
    result = tmp_path / "oracle.json"
    evaluate(make_policy("oracle"), ["RLB-SlideBlock-v1"], episodes=1, seed=0, out_json=result)
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{README_START}\n{README_END}\n")
    text = report([result], readme=readme, plot=tmp_path / "plots" / "success.png")
    assert readme_table(readme.read_text()) == text and readme.read_text().startswith("intro\n")
    png = (tmp_path / "plots" / "success.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 2000
    assert not list((tmp_path / "plots").glob(".*tmp*"))


def test_readme_table_is_generated_from_the_committed_results():
    results = _committed()
    if not results:
        pytest.skip("no committed results")
    expected = leaderboard_text(table_rows([r for r in results if r["episodes"]]))
    assert readme_table((ROOT / "README.md").read_text()) == expected, \
        "README's leaderboard table is stale: run `mdda report --results leaderboard/results --readme README.md`"


def test_committed_results_point_at_committed_checkpoints():
    results = _committed()
    if not results:
        pytest.skip("no committed results")
    for res in results:
        ckpt = res["policy"]["checkpoint"]
        if not ckpt:
            continue  # a weight-free policy such as the oracle
        folder = ROOT / ckpt
        assert folder.is_dir(), f"result references {ckpt}, which is not committed"
        assert any((folder / w / "model.safetensors").is_file() for w in ("best", "last"))
        sizes = [p.stat().st_size for p in folder.rglob("*") if p.is_file()]
        assert sum(sizes) <= 50 * 2**20
        assert res["provenance"]["git_commit"], "a result must record its commit"


def test_comparison_table_shows_each_cell_the_mean_and_the_worst_task():
    rows = [
        {"policy": "a", "task": "RLB-OpenDrawer-v1", "success": 0.8, "ci95": (0.6, 0.9)},
        {"policy": "a", "task": "RLB-TurnTap-v1", "success": 0.2, "ci95": (0.1, 0.4)},
        {"policy": "a", "task": "mean", "success": 0.5, "ci95": (0.4, 0.6)},
        {"policy": "b", "task": "RLB-TurnTap-v1", "success": 1.0, "ci95": (0.9, 1.0)},
        {"policy": "b", "task": "mean", "success": 1.0, "ci95": (0.9, 1.0)},
    ]
    lines = comparison_table(rows).splitlines()
    assert lines[0] == "| policy | OpenDrawer | TurnTap | **mean** | worst task |"
    assert lines[2] == "| a | 80.0 (60.0-90.0) | 20.0 (10.0-40.0) | **50.0 (40.0-60.0)** | TurnTap 20.0 |"
    assert lines[3] == "| b | - | 100.0 (90.0-100.0) | **100.0 (90.0-100.0)** | TurnTap 100.0 |"
