"""The command line explains itself: a light top-level help, help text and choices on every flag,
one meaning per flag name, `mdda config` and `mdda tasks` over every family."""

from __future__ import annotations

import dataclasses
import inspect
import json
import os
import re
import subprocess
import sys

import pytest
from maniskill_dda.tasks import SUITES, TASKS, get_task
from maniskill_dda.tasks.common.registry import FAMILIES

from maniskill_dda import cli
from maniskill_dda.cli import RENAMED, SUBCOMMANDS, Group, field_doc, main, parser_function
from maniskill_dda.policies.base import POLICIES, make_configs

#: modules that `mdda --help` must not import: each costs seconds
HEAVY = ("torch", "mani_skill", "sapien")


def _commands() -> list[tuple[list[str], cli.Subcommand]]:
    out: list[tuple[list[str], cli.Subcommand]] = []
    for name, entry in SUBCOMMANDS.items():
        if isinstance(entry, Group):
            out += [([name, sub], member) for sub, member in entry.members.items()]
        else:
            out.append(([name], entry))
    return out


COMMANDS = _commands()


# ---------------------------------------------------------------------------------------------- top level
LIGHT_PROBE = """
import contextlib, io, json, sys
from maniskill_dda.cli import main
out = {}
for args in ([], ["--help"], ["sweep", "--help"], ["leaderboard"]):
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        try:
            main(args)
        except SystemExit as e:
            out[" ".join(args)] = [e.code, buf.getvalue()]
out["heavy"] = sorted(m for m in %r if m in sys.modules)
import maniskill_dda
out["heavy_after_package"] = sorted(m for m in %r if m in sys.modules)
tasks = maniskill_dda.tasks  # the lazy attribute imports the registry, which registers
import gymnasium as gym
out["registered"] = sorted(u for u in tasks.TASKS if u in gym.registry)
print(json.dumps(out))
"""


def test_top_level_help_imports_neither_torch_nor_maniskill_and_lists_every_subcommand():
    env = {**os.environ, "COLUMNS": "200"}
    env.pop("MDDA_IMPORT", None)
    proc = subprocess.run([sys.executable, "-c", LIGHT_PROBE % (HEAVY, HEAVY)], capture_output=True, text=True,
                          timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.splitlines()[-1])
    assert out["heavy"] == [] and out["heavy_after_package"] == [], out  # neither help nor the package imports them
    assert out["registered"] and set(out["registered"]) == set(TASKS)
    for args in ("", "--help"):  # `mdda` alone answers like `mdda --help`
        code, text = out[args]
        assert code == 0 and "--import MODULE" in text
        for name, entry in SUBCOMMANDS.items():
            assert re.search(rf"^\s+{re.escape(name)}\s{{2,}}\S", text, re.M), f"{name} is not listed"
            first_words = " ".join(entry.describe().split()[:4])
            assert first_words in " ".join(text.split()), f"{name}: its summary is not shown"
    assert {"sweep", "leaderboard", "check-task", "config"} <= set(SUBCOMMANDS)
    for group, key in (("sweep", "sweep --help"), ("leaderboard", "leaderboard")):
        code, text = out[key]
        assert code == 0
        for member in SUBCOMMANDS[group].members:
            assert re.search(rf"^\s+{member}\s{{2,}}\S", text, re.M), f"mdda {group} {member} is not listed"


def test_an_unknown_subcommand_is_a_one_line_error(capsys):
    with pytest.raises(SystemExit) as e:
        main(["no-such-command"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("mdda: error:") and "no-such-command" in err[-1] and "collect" in err[-1]


# ---------------------------------------------------------------------------------------------- flag help
def _help(capsys, args: list[str]) -> str:
    with pytest.raises(SystemExit) as e:
        main([*args, "--help"])
    assert e.value.code == 0, capsys.readouterr().err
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


def _flag_entries(text: str) -> list[list[str]]:
    return [e for s in _sections(text) for e in _entries(s) if not e[0].startswith("-h, --help")]


def _registered(name: str) -> set[str]:
    """What the choices of parameter `name` must name, from the registries themselves."""
    if name == "task":
        return {u for members in FAMILIES.values() for u in members}
    if name == "suite":
        return set(SUITES)
    if name == "family":
        return set(FAMILIES)
    if name == "policy":
        return set(POLICIES)
    return {p for entry in POLICIES.values() for p in entry.presets} | set(POLICIES)  # preset: by policy


@pytest.mark.parametrize("args,entry", COMMANDS, ids=[" ".join(a) for a, _ in COMMANDS])
def test_every_flag_of_every_subcommand_has_help_and_lists_its_choices(args, entry, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "200")
    text = _help(capsys, args)
    params = list(inspect.signature(entry.load(" ".join(args))).parameters)
    entries = _flag_entries(text)
    assert len(entries) == len(params), (entries, params)  # every parameter was found in the output
    # a positional argument without help shows its name where the help would be
    missing = [e[0] for e in entries if _description(e).rstrip(".") in ("", *params)]
    assert not missing, f"`mdda {' '.join(args)} --help`: no description for {missing}"
    assert "{None}|" not in text, "an optional value shows tyro's {None}|TYPE instead of its type"
    for name in set(params) & set(cli.CHOICES):
        (e,) = [e for e in entries if re.match(rf"(--{name}\b|{name.upper()}\b)", e[0])]
        described = " ".join(" ".join(e).split())
        assert "Choices:" in described, f"--{name} of `mdda {' '.join(args)}` does not list its choices"
        unlisted = [c for c in _registered(name) if not re.search(rf"(?<![\w-]){re.escape(c)}(?![\w-])", described)]
        assert not unlisted, f"--{name} of `mdda {' '.join(args)}` leaves out {unlisted}"


def test_the_help_checks_catch_a_flag_without_help_or_choices(capsys, monkeypatch):
    """The checks above find what they look for: an undocumented flag, and the choices of a documented one."""
    import tyro

    def probe(out: str, documented: int = 1, bare: int = 2, policy: str | None = None) -> None:
        """Probe.

        Args:
            out: where.
            documented: a documented flag.
            policy: a policy.
        """

    monkeypatch.setenv("COLUMNS", "200")
    with pytest.raises(SystemExit):
        tyro.cli(parser_function(probe), args=["--help"])
    entries = _flag_entries(capsys.readouterr().out)
    assert [e[0].split()[0] for e in entries if not _description(e)] == ["--bare"] and len(entries) == 4
    (policy,) = [" ".join(e) for e in entries if e[0].startswith("--policy")]
    assert policy.startswith("--policy POLICY") and "Choices:" in policy and "3dda" in policy
    assert probe.__doc__.count("Choices") == 0  # the copy has them, the function itself is unchanged


# ---------------------------------------------------------------------------------------------- flag names
@pytest.mark.parametrize("command,old", [(c, o) for c, flags in RENAMED.items() for o in flags])
def test_a_renamed_flag_is_a_one_line_error_naming_the_new_one(command, old, capsys, tmp_path):
    new = RENAMED[command][old][0]
    for spelling in ([old, "3"], [f"{old}=3"]):
        with pytest.raises(SystemExit) as e:
            main([command, *spelling, "--out", str(tmp_path / "o")])
        assert e.value.code == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("mdda: error: ") and "\n" not in err and old in err and new in err, err
    assert not (tmp_path / "o").exists()


def _stop(seen: dict):
    def fake(*args, **kwargs):
        seen.update(args=args, kwargs=kwargs)
        raise ValueError("stop here")

    return fake


def test_collect_demos_and_play_subtasks_reach_the_collectors(monkeypatch, capsys, tmp_path):
    import maniskill_dda.data.collect as collect_mod
    import maniskill_dda.data.collect_play as play_mod

    seen: dict = {}
    monkeypatch.setattr(collect_mod, "collect_task", _stop(seen))
    with pytest.raises(SystemExit):
        main(["collect", "--task", "RLB-SlideBlock-v1", "--demos", "7", "--out", str(tmp_path)])
    req = seen["args"][0]
    assert req.episodes == 7 and req.cameras == tuple(get_task("RLB-SlideBlock-v1").available_cameras)
    monkeypatch.setattr(play_mod, "collect_play", _stop(seen))
    with pytest.raises(SystemExit):
        main(["collect-play", "--env-variant", "B", "--sequences", "4", "--subtasks-per-sequence", "3",
              "--out", str(tmp_path)])
    assert seen["args"][2] == 4 and seen["kwargs"]["length"] == 3
    for bad in (["collect", "--task", "RLB-SlideBlock-v1", "--demos", "0"],
                ["collect-play", "--env-variant", "B", "--subtasks-per-sequence", "0"]):
        with pytest.raises(SystemExit):
            main([*bad, "--out", str(tmp_path)])
        err = capsys.readouterr().err
        assert ("--demos" if bad[0] == "collect" else "--subtasks-per-sequence") in err and "at least 1" in err


def test_eval_still_counts_episodes(monkeypatch, tmp_path):
    import maniskill_dda.evaluation as evaluation

    seen: dict = {}
    monkeypatch.setattr(evaluation, "evaluate", _stop(seen))
    with pytest.raises(SystemExit):
        main(["eval", "--policy", "oracle", "--task", "RLB-SlideBlock-v1", "--episodes", "6",
              "--out", str(tmp_path / "r.json")])
    assert seen["args"][2] == 6


def test_eval_takes_a_suite_with_its_settings(monkeypatch, tmp_path, capsys):
    from maniskill_dda.tasks import get_suite

    import maniskill_dda.evaluation as evaluation

    seen: dict = {}
    monkeypatch.setattr(evaluation, "evaluate", _stop(seen))
    with pytest.raises(SystemExit):
        main(["eval", "--policy", "oracle", "--suite", "calvin_d", "--out", str(tmp_path / "r.json")])
    assert list(seen["args"][1]) == list(get_suite("calvin_d").tasks)
    assert seen["kwargs"]["env_kwargs"] == {"env_variant": "D"}
    with pytest.raises(SystemExit):
        main(["eval", "--policy", "oracle", "--suite", "foundation5", "--task", "RLB-SlideBlock-v1",
              "--out", str(tmp_path / "r.json")])
    assert "--task T... or --suite NAME (not both)" in capsys.readouterr().err


def test_eval_runs_the_policy_on_one_torch_thread_unless_asked(monkeypatch, tmp_path, capsys):
    import torch

    import maniskill_dda.evaluation as evaluation

    threads: list[int] = []

    def record(*args, **kwargs):
        threads.append(torch.get_num_threads())
        raise SystemExit(0)

    monkeypatch.setattr(evaluation, "evaluate", record)
    before = torch.get_num_threads()
    try:
        for flags in ([], ["--threads", "2"]):
            with pytest.raises(SystemExit):
                main(["eval", "--policy", "oracle", "--task", "RLB-SlideBlock-v1", *flags,
                      "--out", str(tmp_path / "r.json")])
        assert threads == [1, 2]
        with pytest.raises(SystemExit):
            main(["eval", "--policy", "oracle", "--task", "RLB-SlideBlock-v1", "--threads", "-1",
                  "--out", str(tmp_path / "r.json")])
        assert "--threads must be >= 0" in capsys.readouterr().err
    finally:
        torch.set_num_threads(before)


# ---------------------------------------------------------------------------------------------- mdda config
def _config_rows(text: str) -> dict[str, dict[str, list[str]]]:
    """`mdda config`'s table as {config kind: {field: [type, value, doc]}}."""
    rows: dict[str, dict[str, list[str]]] = {}
    kind = None
    for line in text.splitlines():
        if line and not line.startswith(" "):
            kind = "train" if line.startswith("training config") else "policy" if " config (" in line else None
        elif kind is not None and line.startswith("  ") and not line.split()[0] == "field":
            field, *rest = re.split(r"\s{2,}", line.strip(), maxsplit=3)
            rows.setdefault(kind, {})[field] = rest
    return rows


def _config(capsys, *args: str) -> dict[str, dict[str, list[str]]]:
    main(["config", *args])
    return _config_rows(capsys.readouterr().out)


@pytest.mark.parametrize("policy", sorted(POLICIES))
def test_config_prints_every_field_with_its_type_value_and_doc(policy, capsys):
    preset = sorted(POLICIES[policy].presets)[0]
    rows = _config(capsys, "--policy", policy, "--preset", preset)
    policy_config, train_config = make_configs(policy, preset)
    for kind, cfg in (("policy", policy_config), ("train", train_config)):
        fields = dataclasses.fields(cfg)
        assert list(rows[kind]) == [f.name for f in fields]
        for f in fields:
            typ, value, *doc = rows[kind][f.name]
            expected = f.type if isinstance(f.type, str) else f.type.__name__
            assert typ == expected and json.loads(value) == cfg.to_dict()[f.name], (f.name, rows[kind][f.name])
            assert doc == [field_doc(type(cfg), f.name) or "(not documented)"]
    assert all(doc != ["(not documented)"] for _, _, *doc in rows["train"].values())  # TrainConfig documents all


def test_config_shows_the_presets_values_and_the_overrides(capsys):
    cpu, paper = make_configs("3dda", "cpu"), make_configs("3dda", "paper")
    differ = [(kind, f.name) for kind, a, b in (("policy", cpu[0], paper[0]), ("train", cpu[1], paper[1]))
              for f in dataclasses.fields(a) if a.to_dict()[f.name] != b.to_dict()[f.name]]
    assert len(differ) > 3  # the cpu preset is a smaller model than the paper's
    for preset, (policy_config, train_config) in (("cpu", cpu), ("paper", paper)):
        rows = _config(capsys, "--policy", "3dda", "--preset", preset)
        for kind, name in differ:
            cfg = policy_config if kind == "policy" else train_config
            assert json.loads(rows[kind][name][1]) == cfg.to_dict()[name], (preset, name)
    rows = _config(capsys, "--policy", "3dda", "--preset", "cpu", "--set", "lr=0.125", "batch_size=3")
    assert json.loads(rows["policy"]["lr"][1]) == 0.125 and json.loads(rows["train"]["batch_size"][1]) == 3
    main(["config", "--policy", "3dda", "--json"])
    as_json = json.loads(capsys.readouterr().out)
    assert {(r["config"], r["field"]) for r in as_json} >= set(differ)


@pytest.mark.parametrize("args,fix", [(["--preset", "no-such-preset"], "presets"),
                                      (["--set", "no_such_key=1"], "known"),
                                      (["--set", "batch_size=0"], "batch_size")], ids=["preset", "key", "value"])
def test_a_bad_config_request_is_a_one_line_error(args, fix, capsys):
    with pytest.raises(SystemExit) as e:
        main(["config", "--policy", "3dda", *args])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mdda: error: ") and "\n" not in err and fix in err


def test_field_doc_reads_entries_comments_and_mentions():
    @dataclasses.dataclass
    class Base:
        """Base.

        Options: ``mentioned`` (said in a parenthesis), ``first`` / ``second`` (both of them). The
        ``in_code`` field is named in a sentence only.

        Attributes:
            entry: the entry's first sentence. Not this one.
            left, right: a pair under one entry.
        """

        entry: int = 0
        left: int = 0
        right: int = 0
        mentioned: int = 0
        first: int = 0
        second: int = 0
        in_code: int = 0
        commented: str = "#"  # what the comment says
        bare: int = 0

    @dataclasses.dataclass
    class Child(Base):
        """Child, documenting ``own``: with a colon. Then more."""

        own: int = 0

    docs = {f.name: field_doc(Child, f.name) for f in dataclasses.fields(Child)}
    assert docs == {
        "entry": "the entry's first sentence.", "left": "a pair under one entry.", "right": "a pair under one entry.",
        "mentioned": "said in a parenthesis", "first": "both of them", "second": "both of them",
        "in_code": "The in_code field is named in a sentence only.", "commented": "what the comment says",
        "bare": "", "own": "with a colon."}


# ---------------------------------------------------------------------------------------------- mdda tasks
def _task_rows(text: str) -> list[list[str]]:
    lines = text.splitlines()
    rules = [i for i, line in enumerate(lines) if line and set(line) == {"-"}]
    return [line.split() for line in lines[rules[0] + 1:rules[1]]]


def test_tasks_lists_every_family_with_a_family_column(capsys):
    assert {"rlbench", "calvin"} <= set(FAMILIES)
    main(["tasks"])
    rows = _task_rows(capsys.readouterr().out)
    assert {r[0] for r in rows} == {u for members in FAMILIES.values() for u in members}
    assert all(r[1] == get_task(r[0]).task_family for r in rows)
    main(["tasks", "--json"])
    as_json = json.loads(capsys.readouterr().out)
    assert {(r["task"], r["family"]) for r in as_json} == {(r[0], r[1]) for r in rows}


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_tasks_family_lists_that_family_alone(family, capsys):
    main(["tasks", "--family", family])
    assert {r[0] for r in _task_rows(capsys.readouterr().out)} == set(FAMILIES[family])


def test_an_unknown_family_is_a_one_line_error_listing_the_families(capsys):
    with pytest.raises(SystemExit) as e:
        main(["tasks", "--family", "no-such-family"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mdda: error: ") and "\n" not in err and all(f in err for f in FAMILIES)
