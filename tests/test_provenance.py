"""Provenance: the commit a result names is '+dirty' only when code that runs was modified."""

from __future__ import annotations

import subprocess
from pathlib import Path

from maniskill_dda.provenance import git_commit


def _git(root: Path, *args: str) -> str:
    return subprocess.run(["git", *args], cwd=root, check=True, capture_output=True, text=True).stdout.strip()


def test_written_results_and_tables_leave_the_commit_clean_but_code_changes_do_not(tmp_path):
    (tmp_path / "pkg").mkdir()
    (tmp_path / "leaderboard" / "results").mkdir(parents=True)
    files = {"pkg/policy.py": "x = 1\n", "leaderboard/results/a.json": "{}\n", "leaderboard/table.md": "|a|\n",
             "README.md": "# r\n", "leaderboard/leaderboard.toml": "[entries]\n"}
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    _git(tmp_path, "init", "-q")
    _git(tmp_path, "add", ".")
    _git(tmp_path, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "init")
    sha = _git(tmp_path, "rev-parse", "HEAD")
    assert git_commit(tmp_path) == sha
    for name in ("leaderboard/results/a.json", "leaderboard/table.md", "README.md"):
        (tmp_path / name).write_text("regenerated\n")
    assert git_commit(tmp_path) == sha, "results and generated tables are outputs, not code"
    (tmp_path / "leaderboard" / "leaderboard.toml").write_text("[entries.x]\n")
    assert git_commit(tmp_path) == sha + "+dirty", "the protocol file is an input"
    _git(tmp_path, "checkout", "-q", "--", "leaderboard/leaderboard.toml")
    (tmp_path / "pkg" / "policy.py").write_text("x = 2\n")
    assert git_commit(tmp_path) == sha + "+dirty"


def test_a_process_names_the_commit_it_loaded_even_after_the_checkout_moves(tmp_path):
    """A long run writes its provenance at the end; a checkout updated meanwhile must not change it."""
    import maniskill_dda.provenance as prov

    loaded = prov.loaded_commit()
    assert (loaded or "").split("+")[0] == (prov.git_commit() or "").split("+")[0]  # this checkout's commit
    original = prov.git_commit
    try:
        prov.git_commit = lambda root=None: "f" * 40  # the checkout moved on
        assert prov.provenance()["git_commit"] == loaded
    finally:
        prov.git_commit = original


def test_the_platform_names_the_kernels_torch_runs(monkeypatch):
    import torch

    from maniskill_dda.provenance import describe_platform, platform

    monkeypatch.setenv("LP_NATIVE_VECTOR_WIDTH", "256")
    record = platform()
    assert record["torch_cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert record["torch_num_threads"] == torch.get_num_threads()
    assert record["kernel_settings"]["LP_NATIVE_VECTOR_WIDTH"] == "256"
    assert f"torch {record['torch_cpu_capability']}" in describe_platform(record)
    assert describe_platform({"cpu": "AMD EPYC", "renderer": "llvmpipe (LLVM 15.0.6, 256 bits)"}) == \
        "AMD EPYC, llvmpipe (LLVM 15.0.6, 256 bits)"  # a record from before the kernels were recorded
    assert describe_platform(None) == "not recorded"


def test_a_forced_kernel_set_is_what_the_record_says():
    """ATEN_CPU_CAPABILITY=avx2 in a fresh process: the record says AVX2 and names the setting."""
    import json
    import os
    import sys

    code = "import json; from maniskill_dda.provenance import platform; print(json.dumps(platform()))"
    env = {**os.environ, "ATEN_CPU_CAPABILITY": "avx2"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    record = json.loads(out.strip().splitlines()[-1])
    assert record["torch_cpu_capability"] == "AVX2"
    assert record["kernel_settings"]["ATEN_CPU_CAPABILITY"] == "avx2"
