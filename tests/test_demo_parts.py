"""Merging demo parts: the merged trajectory's env id carries the current module prefix."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
from maniskill_dda.tasks.common.registry import GYM_MODULE_PREFIX

from maniskill_dda.data.demo_parts import current_env_id, merge_parts

TASK = "RLB-SlideBlock-v1"


def _fake_part(folder: Path, env_id: str, seeds: list[int]) -> Path:
    """A finished part folder holding one tiny episode per seed, its trajectory naming `env_id`."""
    folder.mkdir(parents=True)
    episodes = [{"episode_id": i, "episode_seed": s, "elapsed_steps": 2} for i, s in enumerate(seeds)]
    meta = {"env_info": {"env_id": env_id, "env_kwargs": {"obs_mode": "state"}, "max_episode_steps": 50},
            "source_type": "motionplanning", "episodes": episodes}
    (folder / "trajectory.json").write_text(json.dumps(meta))
    with h5py.File(folder / "trajectory.h5", "w") as traj, h5py.File(folder / "observations.h5", "w") as obs:
        for i, s in enumerate(seeds):
            traj.create_group(f"traj_{i}").create_dataset("actions", data=np.full((2, 8), s, np.float32))
            obs.create_group(f"traj_{i}").create_dataset("seed", data=np.array([s]))
    (folder / "annotations.json").write_text(json.dumps({"task": TASK, "episodes": episodes}))
    return folder


@pytest.mark.parametrize("first", [f"maniskill_dda:{TASK}", TASK, GYM_MODULE_PREFIX + TASK],
                         ids=["older-prefix", "no-prefix", "current-prefix"])
def test_a_merge_of_parts_names_the_env_with_the_current_prefix(first, tmp_path):
    parts = [_fake_part(tmp_path / "part-000", first, [10, 11]),
             _fake_part(tmp_path / "part-001", GYM_MODULE_PREFIX + TASK, [12])]
    merge_parts(parts, tmp_path / "merged")
    meta = json.loads((tmp_path / "merged" / "trajectory.json").read_text())
    assert meta["env_info"]["env_id"] == GYM_MODULE_PREFIX + TASK == "maniskill_dda.tasks:" + TASK
    assert meta["env_info"]["env_kwargs"] == {"obs_mode": "state"}  # the rest of env_info is kept
    assert [e["episode_seed"] for e in meta["episodes"]] == [10, 11, 12]
    assert [e["episode_id"] for e in meta["episodes"]] == [0, 1, 2]
    with h5py.File(tmp_path / "merged" / "trajectory.h5") as traj:
        assert [int(traj[f"traj_{i}"]["actions"][0, 0]) for i in range(3)] == [10, 11, 12]
    assert sorted(p.name for p in (tmp_path / "merged").iterdir()) == ["annotations.json", "observations.h5",
                                                                      "trajectory.h5", "trajectory.json"]
    assert json.loads((tmp_path / "part-000" / "trajectory.json").read_text())["env_info"]["env_id"] == first


@pytest.mark.parametrize("env_id", [f"maniskill_dda:{TASK}", TASK, GYM_MODULE_PREFIX + TASK, f"other.module:{TASK}"])
def test_current_env_id_keeps_the_task_and_swaps_the_prefix(env_id):
    assert current_env_id(env_id) == GYM_MODULE_PREFIX + TASK
    assert current_env_id(current_env_id(env_id)) == current_env_id(env_id)
