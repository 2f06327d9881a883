"""Task registration: one decorator registers with ManiSkill/gymnasium and lists the task for `mdda tasks`."""

from __future__ import annotations

from mani_skill.utils.registration import REGISTERED_ENVS, register_env

#: the single-instruction (RLBench-protocol) tasks: what `mdda tasks`, collection and evaluation offer
TASKS: dict[str, type] = {}
#: every registered task by family ("rlbench", "calvin"); families other than "rlbench" follow
#: their own protocol (CALVIN: chains of instructions) and are kept out of `TASKS`
FAMILIES: dict[str, dict[str, type]] = {}

# Module prefix for env ids written into trajectory files, so that
# `python -m mani_skill.trajectory.replay_trajectory` imports this package (and so
# registers the tasks) before `gym.make`.
GYM_MODULE_PREFIX = "maniskill_dda:"


def _qualified(cls: type) -> str:
    return f"{cls.__module__}.{cls.__qualname__}"


def registered_class(uid: str) -> type | None:
    """The class registered under `uid` by this project (any family) or by anything else with ManiSkill, or None."""
    for tasks in FAMILIES.values():
        if uid in tasks:
            return tasks[uid]
    spec = REGISTERED_ENVS.get(uid)
    return spec.cls if spec is not None else None


def register_task(uid: str, max_episode_steps: int = 1500, family: str = "rlbench"):
    """Class decorator: `@register_env` plus an entry in this project's task table of `family`.

    An id that another class already holds (here or in ManiSkill) is a ValueError naming both
    classes: ManiSkill would keep the first and skip the second while `mdda tasks` listed it.
    The same class registered again (its module imported anew) replaces its old entry.
    """

    def wrap(cls):
        old = registered_class(uid)
        if old is not None and _qualified(old) != _qualified(cls):
            raise ValueError(f"task id '{uid}' is registered twice: by {_qualified(old)} and by {_qualified(cls)}; "
                             "give one of them another id")
        for tasks in FAMILIES.values():  # a re-registered class may have moved to another family
            tasks.pop(uid, None)
        TASKS.pop(uid, None)
        cls = register_env(uid, max_episode_steps=max_episode_steps, override=old is not None)(cls)
        cls.task_id = uid
        cls.task_family = family
        FAMILIES.setdefault(family, {})[uid] = cls
        if family == "rlbench":
            TASKS[uid] = cls
        return cls

    return wrap


def get_task(uid: str) -> type:
    """The task class registered under `uid` (any family), or a ValueError that lists the known ids."""
    for tasks in FAMILIES.values():
        if uid in tasks:
            return tasks[uid]
    known = sorted(u for tasks in FAMILIES.values() for u in tasks)
    raise ValueError(f"unknown task '{uid}'. Known tasks: {', '.join(known)} (see `mdda tasks`)")
