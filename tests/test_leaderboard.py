"""The committed leaderboard: results validate, their checkpoints load, and both READMEs' tables are generated."""

from __future__ import annotations

import functools
import json
from pathlib import Path

import pytest
from conftest import oracle_board

from maniskill_dda.evaluation import RESULT_KIND, evaluate, make_policy, resolve_checkpoint, validate_result
from maniskill_dda.report import (
    PAPER_END,
    PAPER_START,
    README_END,
    README_START,
    SUMMARY_END,
    SUMMARY_START,
    comparison_table,
    find_results,
    readme_blocks,
    readme_table,
    report,
    result_suite,
    results_text,
    splice_readme,
    spliced_readme,
    summary_rows,
    summary_table,
    table_rows,
)
from maniskill_dda.sweeps.leaderboard import MAX_CHECKPOINT_BYTES

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "leaderboard" / "results"


@functools.cache
def _committed() -> tuple[dict, ...]:
    """The committed results, validated once per test process (validation reads every episode)."""
    if not RESULTS.is_dir() or not any(RESULTS.glob("*.json")):
        return ()
    return tuple(validate_result(f) for f in find_results([RESULTS]))


def test_splice_replaces_only_the_block(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text(f"# title\n\nbefore\n{README_START}\nold table\n{README_END}\nafter\n")
    spliced = splice_readme(readme.read_text(), "| a |\n")
    assert readme_table(spliced) == "| a |\n"
    assert spliced.startswith("# title\n\nbefore\n") and spliced.endswith(f"{README_END}\nafter\n")
    assert splice_readme(spliced, "| a |\n") == spliced  # idempotent
    with pytest.raises(ValueError, match="no leaderboard block"):
        splice_readme("# no markers\n", "| a |\n")


LONG_TABLE = "| policy | task | success % | 95% interval | std over runs | episodes | runs |"


def test_report_fills_every_block_a_readme_has(tmp_path):
    result = tmp_path / "oracle.json"
    evaluate(make_policy("oracle"), ["RLB-SlideBlock-v1"], episodes=1, seed=0, out_json=result)
    landing, tables = tmp_path / "README.md", tmp_path / "leaderboard.md"
    landing.write_text(f"intro\n{SUMMARY_START}\n{SUMMARY_END}\nlinks\n")
    tables.write_text(f"# board\n{README_START}\n{README_END}\n")
    text = report([result], readme=[landing, tables], plot=tmp_path / "plots" / "success.png")
    validated = [validate_result(result)]
    assert LONG_TABLE in text and text == results_text(validated)  # what `mdda report` prints keeps the long table
    assert readme_table(tables.read_text()) == results_text(validated, per_task=False)
    assert LONG_TABLE not in tables.read_text() and "| oracle | 100.0 (20.7-100.0) |" in tables.read_text()
    assert readme_table(landing.read_text(), SUMMARY_START, SUMMARY_END) == summary_table(validated)
    assert landing.read_text().startswith("intro\n") and landing.read_text().endswith(f"{SUMMARY_END}\nlinks\n")
    assert "SlideBlock 100.0" in summary_table(validated) and README_START not in landing.read_text()
    png = (tmp_path / "plots" / "success.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 2000
    assert not list((tmp_path / "plots").glob(".*tmp*"))
    # A README without any block is refused before anything is written, naming the file and the markers.
    bare = tmp_path / "bare.md"
    bare.write_text("# nothing generated\n")
    landing.write_text(f"intro\n{SUMMARY_START}\nold\n{SUMMARY_END}\n")
    with pytest.raises(ValueError, match=r"bare\.md has no generated block: add the lines <!-- summary:start"):
        report([result], readme=[landing, bare])
    assert readme_table(landing.read_text(), SUMMARY_START, SUMMARY_END) == "old\n"  # not written either
    assert bare.read_text() == "# nothing generated\n"
    with pytest.raises(ValueError, match="README not found"):
        report([result], readme=tmp_path / "missing.md")


def test_leaderboard_run_regenerates_its_own_readme_and_the_landing_one(tmp_path, monkeypatch):
    from maniskill_dda.tasks import suites

    from maniskill_dda.sweeps import leaderboard as lb

    monkeypatch.setitem(suites.SUITES, "tiny1", suites.Suite("tiny1", ("RLB-SlideBlock-v1",), ("front",), 1, "one"))
    board = tmp_path / "board"
    (board / "lb.toml").parent.mkdir()
    (board / "lb.toml").write_text(oracle_board(tmp_path / "runs"))
    evaluate(make_policy("oracle"), ["RLB-SlideBlock-v1"], episodes=1, seed=0, out_json=board / "results" / "o.json")
    (board / "README.md").write_text(f"# board\n{README_START}\n{README_END}\n")
    landing = tmp_path / "README.md"
    landing.write_text(f"# project\n{SUMMARY_START}\n{SUMMARY_END}\n")
    status = lb.run_leaderboard(board / "lb.toml", readme=landing)
    assert (status["train"], status["eval"], status["failed"]) == (0, 0, [])  # complete: only regenerated
    results = [validate_result(board / "results" / "o.json")]
    assert readme_table((board / "README.md").read_text()) == results_text(results, per_task=False)
    assert readme_table(landing.read_text(), SUMMARY_START, SUMMARY_END) == summary_table(results)
    assert "| `tiny1` | oracle | 1 |" in landing.read_text()
    assert (board / "table.md").read_text().startswith(results_text(results))
    assert (board / "plots" / "success.png").is_file()


def test_a_task_the_protocol_no_longer_lists_is_retired_and_the_new_one_evaluated(tmp_path, monkeypatch):
    """A suite that moved to another task (another version of it): `leaderboard run` moves the old task's
    episodes, unchanged, to retired/NAME.json and evaluates the new task into the result."""
    from maniskill_dda.tasks import suites

    from maniskill_dda.sweeps import leaderboard as lb

    monkeypatch.setitem(suites.SUITES, "tiny1", suites.Suite("tiny1", ("RLB-SlideBlock-v1",), ("front",), 1, "one"))
    board = tmp_path / "board"
    (board / "lb.toml").parent.mkdir()
    (board / "lb.toml").write_text(oracle_board(tmp_path / "runs"))
    out = board / "results" / "o.json"
    before = evaluate(make_policy("oracle"), ["RLB-TurnTap-v1"], episodes=1, seed=0, out_json=out)
    status = lb.run_leaderboard(board / "lb.toml", readme=None)
    assert (status["eval"], status["failed"]) == (1, [])
    now, retired = validate_result(out), validate_result(board / "retired" / "o.json")
    assert now["settings"]["tasks"] == ["RLB-SlideBlock-v1"] == [e["task"] for e in now["episodes"]]
    assert list(now["summary"]["tasks"]) == ["RLB-SlideBlock-v1"]
    assert retired["episodes"] == before["episodes"] and retired["settings"]["tasks"] == ["RLB-TurnTap-v1"]
    assert "TurnTap" not in (board / "table.md").read_text()
    assert lb.run_leaderboard(board / "lb.toml", readme=None)["eval"] == 0  # complete now


def _result(label: str, outcomes: dict[str, list[bool]], suite: str | None = None, commit: str = "a" * 40,
            env_kwargs: dict | None = None) -> dict:
    """A result of policy `label` with these outcomes per task (named by its leaderboard entry's suite, if given)."""
    res = {"policy": {"name": label, "preset": "custom", "checkpoint": None, "config": {}},
           "settings": {"tasks": list(outcomes), "depth_noise": 0.0, "env_kwargs": env_kwargs},
           "provenance": {"git_commit": commit},
           "episodes": [{"task": t, "seed": 1_000_000 + i, "success": s} for t, o in outcomes.items()
                        for i, s in enumerate(o)]}
    if suite is not None:
        res["leaderboard"] = {"entry": label, "eval_suite": suite}
    return res


def test_a_results_suite_is_its_entrys_else_the_suite_with_its_tasks():
    from maniskill_dda.tasks import get_suite

    foundation = {t: [True] for t in get_suite("foundation5").tasks}
    assert result_suite(_result("p", foundation)) == "foundation5"
    assert result_suite(_result("p", foundation, suite="my_suite")) == "my_suite"  # the entry's word wins
    assert result_suite(_result("p", foundation, suite="suites/mine.toml")) == "mine"  # a suite file: its stem
    two = {"RLB-OpenDrawer-v1": [True], "RLB-TurnTap-v1": [False]}
    assert result_suite(_result("p", two)) == "2 tasks"
    # CALVIN's evaluation suite is the play table on environment D: the env kwargs must match too
    calvin = {"CALVIN-PlayTable-v1": [True]}
    assert result_suite(_result("p", calvin, env_kwargs={"env_variant": "D"})) == "calvin_d"
    assert result_suite(_result("p", calvin, env_kwargs={"env_variant": "A"})) == "1 task"


def test_summary_gives_mean_and_worst_task_per_policy_and_suite():
    a = _result("a", {"RLB-OpenDrawer-v1": [True, True, False, False], "RLB-TurnTap-v1": [True] * 4,
                      "RLB-CloseJar-v1": [False] * 4}, suite="s3")
    b = _result("b", {"RLB-OpenDrawer-v1": [True] * 4, "RLB-TurnTap-v1": [True] * 4,
                      "RLB-CloseJar-v1": [True] * 4}, suite="s3")
    # the same policy label on another suite is another row, not pooled with the first
    a_other = _result("a", {"RLB-SlideBlock-v1": [True, False], "RLB-PushButtons-v1": [True, False]}, suite="s2")
    rows = summary_rows([a, b, a_other])
    assert [(r["suite"], r["policy"]) for r in rows] == [("s2", "a"), ("s3", "b"), ("s3", "a")]  # size, then best
    s2, s3b, s3a = rows
    assert s3a["tasks"] == 3 and abs(s3a["mean"] - (0.5 + 1.0 + 0.0) / 3) < 1e-12
    assert (s3a["worst"], s3a["worst_success"]) == ("RLB-CloseJar-v1", 0.0)
    assert s3b["mean"] == 1.0 and s3b["worst"] == "RLB-CloseJar-v1"  # a tie: the first task alphabetically
    assert (s2["worst"], s2["worst_success"]) == ("RLB-PushButtons-v1", 0.5)
    lo, hi = s3a["ci95"]
    assert lo < 6 / 12 < hi  # the interval pools all 12 episodes (6 successes)
    lines = summary_table([a, b, a_other]).splitlines()
    assert lines[0] == "| suite | policy | tasks | mean success % (95% interval) | worst task |"
    assert lines[4].startswith("| `s3` | a | 3 | **50.0** (") and lines[4].endswith("| CloseJar 0.0 |")
    assert summary_table([]) == ""


def test_summary_reports_chains_by_average_length_and_worst_subtask():
    chains = _chain_result("3dda", "run/best", "D", [5, 3, 1, 0])
    chains["provenance"] = {"git_commit": "b" * 40}
    (row,) = summary_rows([chains])
    assert (row["suite"], row["chains"], row["length"]) == ("calvin_d", 4, 5)
    assert row["mean"] == (5 + 3 + 1 + 0) / 4
    assert row["worst_done"] <= row["worst_given"] and row["worst"] == "open_drawer"
    line = summary_table([chains]).splitlines()[2]
    assert "| 4 chains of 5 | avg. length **2.25** of 5 | open_drawer " in line


def test_both_readmes_regenerate_from_the_committed_results():
    """Regenerating the landing README and leaderboard/README.md from the committed results changes nothing."""
    from maniskill_dda.paper_figures import load_paper_figures, paper_comparison

    results = list(_committed())
    if not results:
        pytest.skip("no committed results")
    comparison = paper_comparison(results, load_paper_figures(ROOT / "leaderboard" / "paper_figures.toml"))
    blocks = readme_blocks(results, comparison or "No result matches the figures.\n")
    fix = ("run `mdda report --results leaderboard/results --paper leaderboard/paper_figures.toml "
           "--readme {}` (or `mdda leaderboard run`)")
    for name in ("README.md", "leaderboard/README.md"):
        path = ROOT / name
        assert spliced_readme(path, blocks) == path.read_text(), f"{name} is stale: " + fix.format(name)
    board = (ROOT / "leaderboard" / "README.md").read_text()
    assert readme_table(board) and readme_table(board, PAPER_START, PAPER_END) == comparison
    assert LONG_TABLE not in board, "the per-task long table repeats the wide tables: it belongs to table.md only"
    landing = (ROOT / "README.md").read_text()
    summary = readme_table(landing, SUMMARY_START, SUMMARY_END)
    for res in results:  # every committed result has its row in the summary
        if any("chain" not in ep for ep in res["episodes"]):
            assert any(f"| `{result_suite(res)}` | {label} |" in summary
                       for label in {r["policy"] for r in summary_rows([res])}), res["policy"]


def _every_committed_result() -> list[Path]:
    """Every result JSON under leaderboard/: the table's, the ablations' and the sweeps'."""
    found = []
    for path in sorted((ROOT / "leaderboard").rglob("*.json")):
        data = json.loads(path.read_text())
        if isinstance(data, dict) and data.get("kind") == RESULT_KIND and ".shards" not in path.parts:
            found.append(path)
    return found


def test_committed_results_point_at_committed_checkpoints():
    paths = _every_committed_result()
    if not paths:
        pytest.skip("no committed results")
    assert {p.parent for p in paths} >= {RESULTS}, "the leaderboard's own results must be among those checked"
    for path in paths:
        res = validate_result(path)
        ckpt = res["policy"]["checkpoint"]
        if not ckpt:
            continue  # a weight-free policy such as the oracle
        # an absolute path would name a folder on the machine that made the result, not in this clone
        assert not Path(ckpt).is_absolute(), f"{path.name} names its checkpoint by the absolute path {ckpt}"
        folder = resolve_checkpoint(ckpt, path)
        assert folder.is_relative_to(ROOT) and folder.is_dir(), \
            f"{path.name} references {ckpt}, which is not committed"
        assert any((folder / w / "model.safetensors").is_file() for w in ("best", "last", "."))
        sizes = [p.stat().st_size for p in folder.rglob("*") if p.is_file()]
        assert sum(sizes) <= MAX_CHECKPOINT_BYTES, f"{ckpt} is too large to commit"
        assert res["provenance"]["git_commit"], "a result must record its commit"


def test_comparison_table_shows_each_cell_the_mean_and_the_worst_task():
    rows = [
        {"policy": "a", "task": "RLB-OpenDrawer-v1", "success": 0.8, "ci95": (0.6, 0.9)},
        {"policy": "a", "task": "RLB-TurnTap-v1", "success": 0.2, "ci95": (0.1, 0.4)},
        {"policy": "a", "task": "mean", "success": 0.5, "ci95": (0.4, 0.6)},
        {"policy": "b", "task": "RLB-TurnTap-v1", "success": 1.0, "ci95": (0.9, 1.0)},
        {"policy": "b", "task": "mean", "success": 1.0, "ci95": (0.9, 1.0)},
    ]
    lines = comparison_table(rows[:3]).splitlines()
    assert lines[0] == "| policy | OpenDrawer | TurnTap | **mean** | worst task |"
    assert lines[2] == "| a | 80.0 (60.0-90.0) | 20.0 (10.0-40.0) | **50.0 (40.0-60.0)** | TurnTap 20.0 |"
    # b was evaluated on other tasks than a: its mean does not compare, so it gets a table of its own
    lines = comparison_table(rows).splitlines()
    assert lines[:3] == ["Evaluated on 1 task:", "", "| policy | TurnTap | **mean** | worst task |"]
    assert lines[4] == "| b | 100.0 (90.0-100.0) | **100.0 (90.0-100.0)** | TurnTap 100.0 |"
    assert lines[6:8] == ["Evaluated on 2 tasks:", ""] and lines[10].startswith("| a | 80.0 (60.0-90.0) |")
    for r in rows:
        r["commits"] = ["1bdc8ab+", "a37f37f"] if r["policy"] == "a" else ["a37f37f"]
    lines = comparison_table(rows[:3]).splitlines()
    assert lines[0].endswith("| **mean** | worst task | code |") and lines[1].endswith("| --- | --- |")
    assert lines[2].endswith("| TurnTap 20.0 | 1bdc8ab+, a37f37f |")
    assert comparison_table(rows).splitlines()[4].endswith("| a37f37f |")


def test_a_task_added_to_a_result_brings_its_commit_into_the_code_column():
    res = _result("a", {"RLB-OpenDrawer-v1": [True], "RLB-TurnTap-v1": [False]}, suite="two", commit="b" * 40)
    res["provenance"]["added_tasks"] = [{"tasks": ["RLB-TurnTap-v1"], "git_commit": "c" * 40 + "+dirty"}]
    assert {tuple(r["commits"]) for r in table_rows([res])} == {("bbbbbbb", "ccccccc+")}


def test_comparison_tables_are_one_per_suite_even_for_one_policy_label():
    oracle_a = _result("oracle", {"RLB-OpenDrawer-v1": [True], "RLB-TurnTap-v1": [True]}, suite="two")
    oracle_b = _result("oracle", {"MS-PickCube-v1": [True, False]}, suite="other_family")
    text = comparison_table(table_rows([oracle_a, oracle_b]))
    assert text.startswith("Suite `other_family`, 1 task:\n\n| policy | PickCube | **mean** |")
    assert "Suite `two`, 2 tasks:\n\n| policy | OpenDrawer | TurnTap | **mean** |" in text
    rows = [line for line in text.splitlines() if line.startswith("| oracle |")]
    assert rows[0].startswith("| oracle | 50.0 (") and rows[1].startswith("| oracle | 100.0 (")  # not pooled
    # one suite alone is still named
    assert comparison_table(table_rows([oracle_a])).startswith("Suite `two`, 2 tasks:")


def test_a_results_commit_is_shortened_and_marks_a_dirty_tree():
    from maniskill_dda.report import short_commit

    assert short_commit("1bdc8ab1dbd4622b232d458610fc9b6f678517dd+dirty") == "1bdc8ab+"
    assert short_commit("a37f37f15c27a37cc0171663562ce92847387966") == "a37f37f"
    assert short_commit(None) == "?"


def test_paper_figures_agree_with_the_papers_averages():
    """A transcription check: each method's per-task figures average to the paper's reported mean."""
    from maniskill_dda.paper_figures import load_paper_figures

    settings = load_paper_figures(ROOT / "leaderboard" / "paper_figures.toml")
    reported = {("peract", "3dda"): (81.3, 18), ("peract", "act3d"): (63.2, 18), ("gnfactor", "3dda"): (78.4, 10),
                ("gnfactor", "act3d"): (65.3, 10)}
    for (setting, method), (mean, count) in reported.items():
        figures = settings[setting]["methods"][method]
        assert len(figures) == count
        assert abs(sum(figures.values()) / count - mean) < 0.2, (setting, method)


def _fake_result(policy: str, cameras: list[str], outcomes: dict[str, list[bool]]) -> dict:
    episodes = [{"task": t, "seed": i, "success": s} for t, o in outcomes.items() for i, s in enumerate(o)]
    return {"policy": {"name": policy, "preset": "cpu", "checkpoint": "", "config": {"cameras": cameras}},
            "settings": {"depth_noise": 0.0}, "episodes": episodes}


def test_paper_comparison_matches_by_method_tasks_and_views(tmp_path):
    from maniskill_dda.paper_figures import load_paper_figures, paper_comparison

    figures = tmp_path / "figures.toml"
    figures.write_text('[settings.multi]\nsource = "a table"\nviews = "multi"\n'
                       '[settings.multi.methods.3dda]\n"RLB-OpenDrawer-v1" = 90.0\n"RLB-TurnTap-v1" = 50.0\n')
    settings = load_paper_figures(figures)
    ours = _fake_result("3dda", ["front", "wrist"], {"RLB-OpenDrawer-v1": [True, True, False, False],
                                                     "RLB-TurnTap-v1": [True, False, False, False]})
    text = paper_comparison([ours], settings)
    assert "| OpenDrawer | 50.0 (15.0-85.0) | 90.0 | -40.0 |" in text
    assert "| TurnTap | 25.0 (4.6-69.9) | 50.0 | -25.0 |" in text
    assert "| **mean of these 2** | **37.5** | **70.0** | **-32.5** |" in text
    assert paper_comparison([_fake_result("3dda", ["front"], {"RLB-OpenDrawer-v1": [True]})], settings) == ""
    assert paper_comparison([_fake_result("act3d", ["front", "wrist"], {"RLB-OpenDrawer-v1": [True]})],
                            settings) == ""
    assert paper_comparison([_fake_result("3dda", ["front", "wrist"], {"RLB-CloseJar-v1": [True]})],
                            settings) == ""  # a task without a figure
    figures.write_text('[settings.x]\nsource = "t"\nviews = "multi"\n[settings.x.methods.3dda]\n"RLB-Nope-v1" = 1\n')
    with pytest.raises(ValueError, match="unknown task id 'RLB-Nope-v1'"):
        load_paper_figures(figures)
    figures.write_text('[settings.x]\nsource = "t"\nviews = "both"\n[settings.x.methods.3dda]\n')
    with pytest.raises(ValueError, match="views"):
        load_paper_figures(figures)


_CHAIN_SETTING = ('[settings.calvin]\nsource = "a chain table"\nviews = "multi"\nkind = "chains"\n'
                  'task = "CALVIN-PlayTable-v1"\nenv_variant = "D"\n[settings.calvin.methods.3dda]\n')


def _chain_result(policy: str, checkpoint: str | None, variant: str, completed: list[int]) -> dict:
    episodes = [{"task": "CALVIN-PlayTable-v1", "seed": i, "success": c == 5,
                 "chain": {"length": 5, "completed": c,
                           "results": [{"subtask": "open_drawer", "success": j < c} for j in range(min(c + 1, 5))]}}
                for i, c in enumerate(completed)]
    return {"policy": {"name": policy, "preset": "cpu", "checkpoint": checkpoint, "config": {"cameras": ["a", "b"]}},
            "settings": {"depth_noise": 0.0, "env_kwargs": {"env_variant": variant}}, "episodes": episodes}


def test_chained_figures_compare_success_after_each_subtask_and_the_average_length(tmp_path):
    from maniskill_dda.paper_figures import load_paper_figures, paper_comparison

    figures = tmp_path / "figures.toml"
    figures.write_text(_CHAIN_SETTING + "success_at = [90.0, 70.0, 50.0, 30.0, 10.0]\navg_len = 2.5\n")
    settings = load_paper_figures(figures)
    ours = _chain_result("3dda", "run/best", "D", [5, 3, 1, 0])  # at least 1..5: 3, 2, 2, 1, 1 of 4
    text = paper_comparison([ours], settings)
    assert "| ours % (95% Wilson) | 75.0 (30.1-95.4) | 50.0 (15.0-85.0) | 50.0 (15.0-85.0) | 25.0 (4.6-69.9) " \
           "| 25.0 (4.6-69.9) | 2.25 |" in text
    assert "| paper % | 90.0 | 70.0 | 50.0 | 30.0 | 10.0 | 2.50 |" in text
    assert "| ours - paper | -15.0 | -20.0 | +0.0 | -5.0 | +15.0 | -0.25 |" in text
    # only a trained policy of a method with figures, on the environment of the figures
    for other in (_chain_result("oracle", None, "D", [5]), _chain_result("3dda", None, "D", [5]),
                  _chain_result("3dda", "run/best", "A", [5]), _chain_result("act3d", "run/best", "D", [5])):
        assert paper_comparison([other], settings) == ""
    # the average length is the sum of the success-at rates: a transcription slip is caught
    figures.write_text(_CHAIN_SETTING + "success_at = [90.0, 70.0, 50.0, 30.0, 10.0]\navg_len = 3.5\n")
    with pytest.raises(ValueError, match="must equal the sum of success_at"):
        load_paper_figures(figures)
    figures.write_text(_CHAIN_SETTING + "success_at = [50.0, 70.0]\navg_len = 1.2\n")
    with pytest.raises(ValueError, match="non-increasing"):
        load_paper_figures(figures)
    figures.write_text(_CHAIN_SETTING.replace("CALVIN-PlayTable-v1", "RLB-OpenDrawer-v1")
                       + "success_at = [50.0]\navg_len = 0.5\n")
    with pytest.raises(ValueError, match="registered chained task"):
        load_paper_figures(figures)


def test_committed_chain_figures_sum_to_their_average_length():
    """A transcription check of the paper's CALVIN table: each row's success-at rates sum to its average length."""
    from maniskill_dda.paper_figures import load_paper_figures

    setting = load_paper_figures(ROOT / "leaderboard" / "paper_figures.toml")["calvin_abc_d"]
    assert setting["methods"]["3dda"]["avg_len"] == 3.35 and setting["methods"]["dp3"]["avg_len"] == 0.31


def test_summary_names_the_worst_tasks_main_failure_class_where_it_is_recorded():
    a = _result("a", {"RLB-OpenDrawer-v1": [True, False], "RLB-CloseJar-v1": [False] * 4}, suite="s2")
    for ep, cls in zip([e for e in a["episodes"] if not e["success"]],
                       ["missed_grasp", "wrong_object", "wrong_object", "missed_grasp", "wrong_object"], strict=True):
        ep.update(failure_class=cls, steps=[])
    for ep in a["episodes"]:
        ep.setdefault("failure_class", None)
        ep.setdefault("steps", [])
    (row,) = summary_rows([a])
    assert (row["worst"], row["worst_failure"]) == ("RLB-CloseJar-v1", "wrong_object")  # 3 of CloseJar's 4
    assert summary_table([a]).splitlines()[2].endswith("| CloseJar 0.0 (wrong_object) |")
    # results from before the taxonomy: no class, no brackets
    plain = _result("p", {"RLB-CloseJar-v1": [False] * 2}, suite="s1")
    (row,) = summary_rows([plain])
    assert row["worst_failure"] is None and summary_table([plain]).splitlines()[2].endswith("| CloseJar 0.0 |")


def test_a_failed_evaluation_puts_the_retired_task_back(tmp_path, monkeypatch):
    from maniskill_dda.tasks import suites

    from maniskill_dda.sweeps import executors
    from maniskill_dda.sweeps import leaderboard as lb

    monkeypatch.setitem(suites.SUITES, "tiny1", suites.Suite("tiny1", ("RLB-SlideBlock-v1",), ("front",), 1, "one"))
    board = tmp_path / "board"
    (board / "lb.toml").parent.mkdir()
    (board / "lb.toml").write_text(oracle_board(tmp_path / "runs"))
    out = board / "results" / "o.json"
    evaluate(make_policy("oracle"), ["RLB-TurnTap-v1", "RLB-OpenDrawer-v1"], episodes=1, seed=0, out_json=out)
    before = out.read_text()
    monkeypatch.setattr(executors, "run_local", lambda jobs, workers=1: [
        {"name": j["name"], "kind": j["kind"], "ok": False, "seconds": 0.0, "error": "boom"} for j in jobs])
    status = lb.run_leaderboard(board / "lb.toml", readme=None)
    assert status["failed"] == [{"name": "o", "kind": "eval", "error": "boom"}]
    assert out.read_text() == before and not (board / "retired" / "o.json").exists()


def test_retiring_some_tasks_keeps_the_others_and_loses_no_episode(tmp_path):
    from maniskill_dda.evaluation.retire import retire_tasks
    from maniskill_dda.io import write_json_atomic

    ckpt = tmp_path / "checkpoints" / "c"
    ckpt.mkdir(parents=True)
    res = evaluate(make_policy("oracle"), ["RLB-TurnTap-v1", "RLB-SlideBlock-v1"], episodes=1, seed=0,
                   out_json=tmp_path / "results" / "r.json")
    res["policy"]["checkpoint"] = "../checkpoints/c"  # as a committed result names its checkpoint
    write_json_atomic(tmp_path / "results" / "r.json", res)
    assert retire_tasks(tmp_path / "results" / "r.json", ["RLB-SlideBlock-v1"], tmp_path / "retired" / "x" / "r.json") \
        == ["RLB-TurnTap-v1"]
    kept, retired = (validate_result(tmp_path / d / "r.json") for d in ("results", "retired/x"))
    assert kept["provenance"]["retired_tasks"] == ["RLB-TurnTap-v1"]
    assert list(kept["summary"]["tasks"]) == ["RLB-SlideBlock-v1"]
    assert list(retired["summary"]["tasks"]) == ["RLB-TurnTap-v1"]
    assert sorted(map(str, kept["episodes"] + retired["episodes"])) == sorted(map(str, res["episodes"]))
    assert resolve_checkpoint(retired["policy"]["checkpoint"], tmp_path / "retired" / "x" / "r.json") == ckpt
    assert retire_tasks(tmp_path / "results" / "r.json", ["RLB-SlideBlock-v1"], tmp_path / "retired" / "x" / "r.json") \
        == []


def test_a_short_task_name_keeps_a_version_after_the_first():
    from maniskill_dda.report import short_task

    assert [short_task(t) for t in ("RLB-OpenDrawer-v1", "RLB-PushButtons-v2", "MS-PickCube-v1", "plain")] == \
        ["OpenDrawer", "PushButtons-v2", "PickCube", "plain"]
