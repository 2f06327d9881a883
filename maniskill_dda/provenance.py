"""Where a result came from: package version, git commit, library versions, CPU and renderer.

The CPU and the renderer are part of it because closed-loop outcomes depend on them: SAPIEN
renders on the CPU through Mesa's llvmpipe, whose generated code follows the CPU's vector
width ("256 bits" with AVX2, "512 bits" with AVX-512), so two machines render slightly
different pixels and a policy can take a different action from them. The same seed,
checkpoint, code and platform give the same episodes; another platform gives a statistically
equivalent but not identical set.
"""

from __future__ import annotations

import subprocess
from importlib import metadata
from pathlib import Path

#: files that runs write into the source tree (results, generated tables and plots): changing them
#: does not change what runs, so they do not make a commit '+dirty'
GENERATED_PATHS = ("leaderboard/results", "leaderboard/table.md", "leaderboard/plots", "README.md")


def git_commit(root: Path | None = None) -> str | None:
    """The commit of the source tree this package runs from (or of `root`), with '+dirty' if a tracked
    file other than the `GENERATED_PATHS` is modified; None outside a git checkout."""
    root = root or Path(__file__).resolve().parent.parent
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                             timeout=5, check=True).stdout.strip()
        excluded = [f":(exclude){p}" for p in GENERATED_PATHS]
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".", *excluded],
                               cwd=root, capture_output=True, text=True, timeout=5).stdout.strip()
        return sha + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return None


def loaded_commit() -> str | None:
    """The commit of the code this process runs: `git_commit()` as it was when this module was first
    imported, so that a long run which writes its result at the end names the code it loaded, not
    a checkout that moved on while it ran."""
    return _LOADED_COMMIT


def provenance() -> dict:
    """Versions and commit (`loaded_commit`) to store next to every artefact."""
    def version(name: str) -> str | None:
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            return None

    return {
        "maniskill_dda": version("maniskill-dda"),
        "mani_skill": version("mani-skill"),
        "sapien": version("sapien"),
        "torch": version("torch"),
        "git_commit": loaded_commit(),
        "platform": {"cpu": cpu_model(), "renderer": renderer()},
    }


def cpu_model() -> str:
    """The CPU's model name (from /proc/cpuinfo on Linux, else ``platform.processor()``)."""
    import platform

    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def renderer() -> str | None:
    """SAPIEN's render device, e.g. ``llvmpipe (LLVM 15.0.6, 256 bits)``; None if it cannot be queried."""
    try:
        import sapien

        summary = sapien.render.get_device_summary()
    except Exception:  # noqa: BLE001  (no renderer is a fact to record, not an error)
        return None
    for line in summary.splitlines():
        if line.strip().startswith("GPU:"):
            return line.split(":", 1)[1].strip()
    return summary.strip().splitlines()[0] if summary.strip() else None


_LOADED_COMMIT = git_commit()
