"""The posed RGB-D contract: our unprojected xyz against ManiSkill's own point cloud."""

import gymnasium as gym
import numpy as np
import pytest
from maniskill_dda.tasks.rlbench.base import RLBENCH_CAMERAS

from maniskill_dda.observation import ProprioHistory

TASK = "RLB-OpenDrawer-v1"


@pytest.mark.parametrize("camera", RLBENCH_CAMERAS)
def test_xyz_matches_maniskill_pointcloud(camera):
    ours_env = gym.make(TASK, obs_mode="rgb+depth+segmentation", cameras=(camera,), render_every_step=False)
    pc_env = gym.make(TASK, obs_mode="pointcloud", cameras=(camera,))
    try:
        ours_env.reset(seed=3)
        obs_pc, _ = pc_env.reset(seed=3)
        view = ours_env.unwrapped.posed_observation().cameras[camera]
        ref = obs_pc["pointcloud"]["xyzw"][0].cpu().numpy()
        h, w = view.depth.shape
        ref = ref.reshape(h, w, 4)
        valid = (view.depth > 0) & (ref[..., 3] > 0.5)
        assert valid.mean() > 0.5, "too few valid pixels to compare"
        err = np.linalg.norm(view.xyz[valid] - ref[..., :3][valid], axis=-1)
        assert np.median(err) < 0.002, f"median error {np.median(err) * 1000:.2f} mm"
        assert np.percentile(err, 99) < 0.002, f"99th percentile {np.percentile(err, 99) * 1000:.2f} mm"
    finally:
        ours_env.close()
        pc_env.close()


def test_observation_fields_and_nan_detection():
    env = gym.make(TASK, obs_mode="rgb+depth+segmentation", cameras=("front", "wrist"), image_size=64,
                   render_every_step=False)
    try:
        env.reset(seed=0)
        base = env.unwrapped
        hist = ProprioHistory(nhist=3)
        hist.push(base.proprio_state())
        obs = base.posed_observation(hist.array())
        assert list(obs.cameras) == ["front", "wrist"]
        v = obs.cameras["front"]
        assert v.rgb.shape == (64, 64, 3) and v.rgb.dtype == np.uint8
        assert v.xyz.shape == (64, 64, 3) and v.xyz.dtype == np.float32
        assert np.allclose(v.cam2world[3], [0, 0, 0, 1]) and v.intrinsic.shape == (3, 3)
        assert obs.proprio.shape == (3, 8)
        assert np.isclose(np.linalg.norm(obs.ee_quat), 1, atol=1e-4) and obs.gripper_open > 0.9
        assert obs.instruction == base.instruction and obs.instruction
        obs.validate()
        obs.cameras["front"].xyz[3, 3, 0] = np.nan
        with pytest.raises(ValueError, match="front"):
            obs.validate()
    finally:
        env.close()


def test_proprio_history_pads_and_rolls():
    h = ProprioHistory(nhist=3)
    with pytest.raises(ValueError):
        h.array()
    for i in range(5):
        h.push(np.full(8, i, dtype=np.float32))
        arr = h.array()
        assert arr.shape == (3, 8) and arr[-1, 0] == i
    assert list(h.array()[:, 0]) == [2, 3, 4]
