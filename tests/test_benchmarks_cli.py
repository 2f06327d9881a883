"""The benchmark scripts' command lines (tyro, like `mdda`): `--help` exits 0 and every flag has help text.

Each script runs in this process as `python benchmarks/X.py --help` would run it (`runpy` with
`run_name="__main__"`), so the imports are paid once; `tyro.cli` is wrapped to record what the
script hands it, and the recorded call's parser is checked flag by flag.
"""

from __future__ import annotations

import importlib.util
import re
import runpy
import sys
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
import tyro

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
#: scripts not on tyro yet: the lead converts grounding_probe.py (drop it from here then)
NOT_CONVERTED: set[str] = set()
SCRIPTS = sorted(p for p in BENCHMARKS.glob("*.py") if p.name not in NOT_CONVERTED)
#: what tyro appends to a flag's help by itself; help text made of these alone documents nothing
_TYRO_SUFFIX = re.compile(r"\s*\((default: .*|required|repeatable|fixed to: .*)\)\s*$")


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"bench_{name}", BENCHMARKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _run_help(path: Path, monkeypatch, capsys) -> tuple[Any, dict, int | None, str]:
    """Run `path` as the main module with `--help`: (the function and keywords given to tyro.cli, exit code, stdout)."""
    calls: list[tuple[Any, dict]] = []
    real_cli = tyro.cli

    def recording_cli(f, **kwargs):
        calls.append((f, kwargs))
        return real_cli(f, **kwargs)

    monkeypatch.setattr(tyro, "cli", recording_cli)
    monkeypatch.setattr(sys, "argv", [str(path), "--help"])
    with pytest.raises(SystemExit) as exit_info:
        runpy.run_path(str(path), run_name="__main__")
    assert len(calls) == 1, f"{path.name} must parse its command line with one tyro.cli call, made {len(calls)}"
    return calls[0][0], calls[0][1], exit_info.value.code, capsys.readouterr().out


def _parser(f, kwargs: dict):
    keep = {k: v for k, v in kwargs.items() if k in ("prog", "description", "config", "default")}
    return tyro.extras.get_parser(f, **keep)


def test_every_script_but_the_unconverted_is_checked():
    names = {p.name for p in SCRIPTS}
    assert len(names) >= 17 and "precision_budget.py" in names and not names & NOT_CONVERTED


@pytest.mark.parametrize("path", SCRIPTS, ids=lambda p: p.name)
def test_help_exits_0_and_every_flag_has_help_text(path, monkeypatch, capsys):
    f, kwargs, code, out = _run_help(path, monkeypatch, capsys)
    assert code in (0, None), f"{path.name} --help exited {code}"
    assert f.__name__ == "main" and out.startswith("usage:")
    actions = [a for a in _parser(f, kwargs)._actions if a.dest != "help"]
    assert actions, f"{path.name} has no flags"
    for action in actions:
        text = action.help or ""
        while _TYRO_SUFFIX.search(text):
            text = _TYRO_SUFFIX.sub("", text)
        name = action.option_strings[0] if action.option_strings else action.dest
        assert text.strip(), f"{path.name}: {name} has no help text (add it to main's Args: section)"
        for flag in action.option_strings:
            assert flag in out, f"{path.name}: {flag} missing from --help"


def test_the_calvin_scripts_list_exactly_the_calvin_environments(monkeypatch, capsys):
    from maniskill_dda.tasks.calvin.constants import VARIANTS

    for name in ("calvin_expert_success.py", "calvin_keyposes.py", "calvin_play_speed.py"):
        f, kwargs, _, _ = _run_help(BENCHMARKS / name, monkeypatch, capsys)
        (variant,) = [a for a in _parser(f, kwargs)._actions if "--variant" in a.option_strings]
        assert sorted(variant.choices) == sorted(VARIANTS), name


def test_model_speed_workers_get_the_parents_settings_back(monkeypatch):
    ms = _load("model_speed")
    got = []
    monkeypatch.setattr(ms, "run_one", lambda settings, n: got.append((settings, n)) or {"cameras": n})
    sent = SimpleNamespace(policy="dp3", preset="cpu", image_size=96, iters=2, act_iters=1, batch_size=None,
                           device="cpu", threads=0, set=('backbone="resnet"', "noise_samples=2"), compile=True)
    tyro.cli(ms.main, args=[*ms.worker_flags(sent), "--worker", "3"])
    assert got == [(sent, 3)]  # every setting, both --set overrides (the flag repeats) and the unset default


def test_a_bad_value_is_one_error_line_and_exit_2(capsys):
    for name, argv, needle in (("model_speed", ["--cameras", "4,9"], "--cameras must be counts in 1..6"),
                               ("paired_difference", ["a.json"], "at least one result B"),
                               ("scene_sensitivity", ["--checkpoint", "c", "--data", "d", "--max-pairs", "0"],
                                "--max-pairs must be >= 1"),
                               ("calvin_expert_success", [], "give --out FILE")):
        with pytest.raises(SystemExit) as exit_info:
            tyro.cli(_load(name).main, args=argv)
        assert exit_info.value.code == 2, name
        assert needle in capsys.readouterr().err.strip().splitlines()[-1], name


def test_eval_speed_per_prediction_figures_leave_the_renderer_warm_up_out():
    es = _load("eval_speed")

    def ep(preds, inference, render):
        return {"num_predictions": preds, "timings": {"inference_s": inference, "render_s": render}}

    got = es.per_prediction_ms([ep(2, 0.2, 13.0), ep(3, 0.3, 0.3), ep(5, 0.5, 0.5)])
    assert got["predictions"] == 10 and abs(got["inference_ms"] - 100.0) < 1e-9
    assert abs(got["render_ms"] - 100.0) < 1e-9 and got["first_render_s"] == 13.0
