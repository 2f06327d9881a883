"""Task registration: one decorator registers with ManiSkill/gymnasium and lists the task for `mdda tasks`."""

from __future__ import annotations

from mani_skill.utils.registration import register_env

TASKS: dict[str, type] = {}

# Module prefix for env ids written into trajectory files, so that
# `python -m mani_skill.trajectory.replay_trajectory` imports this package (and so
# registers the tasks) before `gym.make`.
GYM_MODULE_PREFIX = "maniskill_dda:"


def register_task(uid: str, max_episode_steps: int = 1500):
    """Class decorator: `@register_env` plus an entry in this project's task table."""

    def wrap(cls):
        cls = register_env(uid, max_episode_steps=max_episode_steps)(cls)
        cls.task_id = uid
        TASKS[uid] = cls
        return cls

    return wrap


def get_task(uid: str) -> type:
    """The task class registered under `uid`, or a ValueError that lists the known ids."""
    if uid not in TASKS:
        raise ValueError(f"unknown task '{uid}'. Known tasks: {', '.join(sorted(TASKS))} (see `mdda tasks`)")
    return TASKS[uid]
