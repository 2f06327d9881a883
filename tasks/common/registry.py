"""Task registration: one decorator registers with ManiSkill/gymnasium and lists the task for `mdda tasks`.

Trajectory files name their env id with the module prefix `GYM_MODULE_PREFIX` (``maniskill_dda.tasks:``):
ManiSkill's replay tool needs it, since ``import maniskill_dda`` alone registers no task.
"""

from __future__ import annotations

from mani_skill.utils.registration import REGISTERED_ENVS, register_env

#: the single-instruction (RLBench-protocol) tasks: what `mdda tasks`, collection and evaluation offer
TASKS: dict[str, type] = {}
#: every registered task by family ("rlbench", "calvin"); families other than "rlbench" follow
#: their own protocol (CALVIN: chains of instructions) and are kept out of `TASKS`
FAMILIES: dict[str, dict[str, type]] = {}

#: Module prefix of the env ids written into trajectory files (``maniskill_dda.tasks:RLB-OpenDrawer-v1``):
#: gymnasium imports the module before it looks the id up, so ManiSkill's replay tool
#: (``python -m mani_skill.trajectory.replay_trajectory``) finds the tasks. Files written with the older
#: prefix ``maniskill_dda:`` still load in this project (it reads the task from ``annotations.json``); to
#: replay one with ManiSkill's tool, import the tasks first (``python -c "import maniskill_dda.tasks, runpy;
#: runpy.run_module('mani_skill.trajectory.replay_trajectory', run_name='__main__')" --traj-path ...``) or
#: change ``env_info.env_id`` in its ``trajectory.json``.
GYM_MODULE_PREFIX = "maniskill_dda.tasks:"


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
