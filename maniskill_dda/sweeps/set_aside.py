"""Evaluating committed results again without losing them: the leaderboard's and the sweeps' ``--reevaluate``.

Each result to be evaluated again waits as ``.NAME.json.previous`` beside it (not a ``*.json``, so
reports skip it) while the new one is written. Once the new evaluation succeeds the waiting copy is
removed; if it fails or cannot run, the previous result is put back. A re-evaluation interrupted
midway resumes its new result when run again the same way, and the first previous result stays
the one kept.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

__all__ = ["previous_path", "set_aside", "settle"]


def previous_path(result: Path) -> Path:
    """Where ``result`` waits while it is evaluated again."""
    return result.with_name(f".{result.name}.previous")


def set_aside(results: Iterable[Path]) -> list[Path]:
    """Move each existing result to its waiting place; returns the results now waiting.

    A result whose waiting copy already exists (an interrupted re-evaluation) keeps that copy.
    """
    waiting = []
    for result in results:
        if previous_path(result).is_file():
            waiting.append(result)
        elif result.is_file():
            os.replace(result, previous_path(result))
            waiting.append(result)
    return waiting


def settle(waiting: Iterable[Path], succeeded: set[str], queued: set[str]) -> None:
    """Drop the waiting copy of each result evaluated again (its stem in ``succeeded``) or complete
    before this run (not in ``queued``); put the others back."""
    for result in waiting:
        if result.stem in succeeded or result.stem not in queued:
            previous_path(result).unlink()
        else:
            os.replace(previous_path(result), result)
