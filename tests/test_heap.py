"""freeze_heap: garbage is reclaimed first, the survivors leave the collector's generations."""

from __future__ import annotations

import gc
import weakref

from maniskill_dda.heap import freeze_heap


class _Node:
    def __init__(self) -> None:
        self.me = self  # a reference cycle: only the cyclic collector frees it


def test_freeze_heap_reclaims_cycles_first_and_freezes_the_survivors():
    dead, alive = _Node(), _Node()
    dead_ref = weakref.ref(dead)
    del dead
    try:
        frozen = freeze_heap()
        assert dead_ref() is None  # collected, not frozen
        assert frozen >= 1 and not any(o is alive for o in gc.get_objects())  # exempt from collections
        assert len(gc.get_objects()) < frozen
    finally:
        gc.unfreeze()
