"""`make demo`: the committed checkpoint is evaluated and reproduces the committed outcomes."""

from __future__ import annotations

from pathlib import Path

import pytest

from maniskill_dda.cli import DEMO_CHECKPOINT
from maniskill_dda.cli import main as cli_main

ROOT = Path(__file__).resolve().parents[1]


def test_demo_reproduces_the_committed_result(tmp_path, monkeypatch, capsys):
    if not (ROOT / DEMO_CHECKPOINT).is_dir():
        pytest.skip("no committed checkpoint")
    monkeypatch.chdir(ROOT)  # the committed result names the checkpoint by its path in the repository
    cli_main(["demo", "--episodes", "1", "--out", str(tmp_path / "demo")])
    out = capsys.readouterr().out
    assert "| oracle | **mean** | 100.0 |" in out
    line = next(x for x in out.splitlines() if x.startswith("reproduced "))
    done, total = map(int, line.split()[1].split("/"))
    assert total == 5 and done == total, line  # same seeds + same checkpoint = same outcomes
    assert (tmp_path / "demo" / "3dda.json").is_file()
