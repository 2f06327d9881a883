"""Where a result came from: package version, git commit, library versions."""

from __future__ import annotations

import subprocess
from importlib import metadata
from pathlib import Path


def git_commit() -> str | None:
    """The commit of the source tree this package runs from (with '+dirty' if modified), or None."""
    root = Path(__file__).resolve().parent.parent
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                             timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return sha + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return None


def provenance() -> dict:
    """Versions and commit to store next to every artefact."""
    def version(name: str) -> str | None:
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            return None

    return {
        "maniskill_dda": version("maniskill-dda"),
        "mani_skill": version("mani-skill"),
        "sapien": version("sapien"),
        "git_commit": git_commit(),
    }
