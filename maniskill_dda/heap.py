"""Cheaper resets: keep the garbage collector off the objects that live as long as the process.

ManiSkill calls ``gc.collect()`` whenever it rebuilds a scene, which a one-env task does at every
reset. A full collection walks every tracked object: with torch, the task modules and a policy
loaded that is ~440k objects and 0.5-0.9 s, several times the cost of building the scene itself.
`freeze_heap` collects once and moves the survivors into the permanent generation
(``gc.freeze``), so later collections walk only what was made since, the scenes among them.
"""

from __future__ import annotations

import gc

__all__ = ["freeze_heap"]


def freeze_heap() -> int:
    """Collect the garbage now, then exempt every surviving object from later collections.

    Call it where the long-lived objects exist and the per-episode ones do not yet: before an env is
    built (`maniskill_dda.data.collect.make_env` does). An object frozen here that later becomes
    cyclic garbage is not reclaimed, so do not call it while an env that will be closed is alive.
    Returns how many objects are frozen in all.
    """
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()
