"""Training set: keypose discovery, build (splits, stats, atomic write, bad input) and the torch Dataset."""

from __future__ import annotations

import json
import os
import shutil

import h5py
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from maniskill_dda.control.kinematics import tcp_poses
from maniskill_dda.data import training_set as training_set_mod
from maniskill_dda.data.augmentation import rescale_crop
from maniskill_dda.data.collect import CollectRequest, collect_task
from maniskill_dda.data.keypose_dataset import KeyposeDataset, collate
from maniskill_dda.data.keyposes import (
    KeyposeMatch,
    KeyposeParams,
    discover_keyposes,
    discover_keyposes_h5,
    gripper_only_keyposes,
    match_keyposes,
    merge_actuation,
)
from maniskill_dda.data.observation_store import read_observation
from maniskill_dda.data.stats import DatasetStats
from maniskill_dda.data.training_set import build_dataset_cli, build_training_set, resample_path
from maniskill_dda.geometry import quat_angle

TASKS = ("RLB-CloseJar-v1", "RLB-OpenDrawer-v1")
NHIST, TRAJ_LEN = 3, 10


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    out = tmp_path_factory.mktemp("demos")
    for task in TASKS:
        collect_task(CollectRequest(task=task, episodes=2, seed=300, cameras=("front",), image_size=32), out,
                     progress=False)
    return out


@pytest.fixture(scope="module")
def built(demos, tmp_path_factory):
    path = tmp_path_factory.mktemp("train") / "train.h5"
    summary = build_training_set([demos], path, cameras=["front"], image_size=32, nhist=NHIST, traj_len=TRAJ_LEN,
                                 val_fraction=0.5, seed=0)
    return path, summary


def _annotations(demos):
    return {t: json.loads((demos / t / "annotations.json").read_text()) for t in TASKS}


# ------------------------------------------------------------------------------------------ keyposes
def test_keypose_discovery_matches_the_experts(demos):
    total = KeyposeMatch(0, 0, 0)
    for task, ann in _annotations(demos).items():
        with h5py.File(demos / task / "trajectory.h5") as f:
            for ep in ann["episodes"]:
                found = discover_keyposes_h5(f[f"traj_{ep['episode_id']}"])
                assert found[-1] == ep["num_steps"] and found == sorted(set(found)) and found[0] >= 1
                total = total + match_keyposes(found, ep["keypose_steps"], tolerance=3)
    assert total.expected >= 20
    # Every expert keypose is found; the extra ones are the arm's stops right before an actuation that an
    # expert scripted as one "move, then actuate" keypose (see maniskill_dda.data.keyposes).
    assert total.recall >= 0.95 and total.precision >= 0.85, total


def _synthetic(gripper_cmd):
    """A rest, a ramped move with settle steps, then an actuation at rest, then a second move."""
    arm, grip = [], []
    q = np.zeros(7)
    for _ in range(3):  # initial rest
        arm.append(q.copy())
    for v in list(np.linspace(0.005, 0.02, 5)) + list(np.linspace(0.02, 0.005, 5)):  # move to frame 13
        q = q + v
        arm.append(q.copy())
    arm += [q.copy(), q.copy()]  # settle -> keypose at frame 15
    hold = q + 1e-4
    arm += [hold.copy()] * 8  # actuation with the arm held: keypose at frame 23
    for v in np.linspace(0.01, 0.001, 6):
        q = hold + v
        arm.append(q.copy())
    arm += [q.copy(), q.copy()]  # last frame 31
    n = len(arm)
    grip = np.ones(n)
    grip[15:] = gripper_cmd
    actions = np.concatenate([np.asarray(arm), grip[:, None]], axis=1)
    qpos = np.zeros((n + 1, 9))
    qpos[0, 7:] = 0.04
    qpos[1:, :7] = actions[:, :7]
    return actions, qpos, np.zeros((n + 1, 9))


def test_keypose_rules_on_a_synthetic_trajectory():
    actions, qpos, qvel = _synthetic(gripper_cmd=-1.0)
    # no keypose in the initial rest; the move's rest, the end of the actuation, the last frame
    assert discover_keyposes(actions, qpos, qvel) == [15, 23, len(actions)]
    # the move's rest merged into the actuation that follows it
    assert discover_keyposes(actions, qpos, qvel, KeyposeParams(merge_into_gripper=True)) == [23, len(actions)]
    actions, qpos, qvel = _synthetic(gripper_cmd=1.0)  # no gripper change: the move's rest is the keypose
    assert discover_keyposes(actions, qpos, qvel) == [15, len(actions)]
    with pytest.raises(ValueError, match="N \\+ 1"):
        discover_keyposes(actions, qpos[:-1], qvel)
    with pytest.raises(ValueError, match="actions"):
        discover_keyposes(actions[:, :7], qpos, qvel)
    assert match_keyposes([10, 20], [11, 30], tolerance=3).recall == 0.5


# ------------------------------------------------------------------------------------------ build
def test_split_is_by_episode_and_deterministic(built, demos, tmp_path):
    path, summary = built
    with h5py.File(path) as f:
        ep_split = f["episodes/split"].asstr()[:]
        sample_ep = f["samples/episode"][:]
        train, val = f["splits/train"][:], f["splits/val"][:]
        tasks = f["episodes/task"].asstr()[:]
    assert set(sample_ep[train]).isdisjoint(sample_ep[val])
    assert len(train) + len(val) == len(sample_ep) and len(np.intersect1d(train, val)) == 0
    assert all(ep_split[e] == "train" for e in sample_ep[train]) and all(ep_split[e] == "val" for e in sample_ep[val])
    for task in TASKS:  # stratified: 2 episodes per task at val_fraction 0.5 -> one of each
        assert sorted(ep_split[tasks == task]) == ["train", "val"]
    again = build_training_set([demos], tmp_path / "again.h5", cameras=["front"], image_size=32, nhist=NHIST,
                               traj_len=TRAJ_LEN, val_fraction=0.5, seed=0)
    assert again["splits"] == summary["splits"]
    with h5py.File(tmp_path / "again.h5") as f:
        assert list(f["episodes/split"].asstr()[:]) == list(ep_split)


def test_one_sample_per_keypose(built, demos):
    path, summary = built
    anns = _annotations(demos)
    expected = sum(len(ep["keyposes"]) for a in anns.values() for ep in a["episodes"])
    assert summary["num_samples"] == expected
    assert summary["splits"]["train"] + summary["splits"]["val"] == expected
    assert len(KeyposeDataset(path, "train")) + len(KeyposeDataset(path, "val")) == expected
    with h5py.File(path) as f:
        # the target of sample k is the expert's keypose k, observed at the frame where keypose k - 1 ended
        task = f["episodes/task"].asstr()[0]
        ep = anns[task]["episodes"][int(f["episodes/episode_id"][0])]
        n = len(ep["keyposes"])
        np.testing.assert_allclose(f["samples/keypose"][:n, :3], np.asarray(ep["keyposes"])[:, :3], atol=1e-6)
        assert list(f["samples/frame"][:n]) == [0, *ep["keypose_steps"][:-1]]


def test_stats(built):
    path, summary = built
    ds = KeyposeDataset(path, "train")
    st = ds.stats
    assert isinstance(st, DatasetStats) and st.cameras == ["front"] and st.image_size == 32
    assert st.tasks == sorted(TASKS) and st.num_samples == summary["num_samples"]
    with h5py.File(path) as f:
        assert DatasetStats.from_dict(json.loads(f.attrs["stats"])) == st
        assert set(st.instructions) == set(f["samples/instruction"].asstr()[:])
        train = f["splits/train"][:]
        pts = np.concatenate([f["samples/keypose"][:][train, :3],
                              f["samples/proprio"][:][train][..., :3].reshape(-1, 3),
                              f["samples/trajectory"][:][train][..., :3].reshape(-1, 3)])
    lo, hi = np.asarray(st.workspace_min), np.asarray(st.workspace_max)
    assert np.all(pts >= lo + 0.05 - 1e-6) and np.all(pts <= hi - 0.05 + 1e-6)  # inside, with the margin
    assert np.all(hi - lo < 2.0) and lo[2] < 0.0 < hi[2]  # a tabletop crop, not the whole room; table at z = 0


# ------------------------------------------------------------------------------------------ reading
def test_batch_layout(built):
    path, _ = built
    for traj_mode, t in ((False, 1), (True, TRAJ_LEN)):
        ds = KeyposeDataset(path, "train", traj_mode=traj_mode)
        workers = 0 if traj_mode else 1  # one worker: the file is opened lazily in the worker process
        batch = next(iter(DataLoader(ds, batch_size=3, shuffle=True, collate_fn=collate, num_workers=workers)))
        b = 3
        assert batch["rgb"].shape == (b, 1, 3, 32, 32) and batch["rgb"].dtype == torch.float32
        assert 0.0 <= batch["rgb"].min() and batch["rgb"].max() <= 1.0
        assert batch["xyz"].shape == (b, 1, 3, 32, 32) and batch["xyz"].dtype == torch.float32
        assert batch["proprio"].shape == (b, NHIST, 8) and batch["proprio"].dtype == torch.float32
        assert batch["action"].shape == (b, t, 8) and batch["action"].dtype == torch.float32
        assert isinstance(batch["instruction"], list) and len(batch["instruction"]) == b
        assert all(isinstance(s, str) and s for s in batch["instruction"])
        for key in ("task_id", "variation"):
            assert batch[key].shape == (b,) and batch[key].dtype == torch.int64
        q = batch["action"][..., 3:7]
        torch.testing.assert_close(q.norm(dim=-1), torch.ones(b, t), atol=1e-5, rtol=0)
        assert set(batch["action"][..., 7].unique().tolist()) <= {0.0, 1.0}


def test_xyz_rgb_and_proprio_round_trip_vs_the_observation_store(built):
    path, _ = built
    ds = KeyposeDataset(path, "val")
    with h5py.File(path) as f:
        rows = f["splits/val"][:]
        folders = f["episodes/folder"].asstr()[:]
        ep_ids, ep_of, kidx = f["episodes/episode_id"][:], f["samples/episode"][:], f["samples/keypose_index"][:]
    for i in (0, len(ds) - 1):
        s, e, k = ds[i], ep_of[rows[i]], int(kidx[rows[i]])
        with h5py.File(os.path.join(folders[e], "observations.h5")) as f:
            g = f[f"traj_{ep_ids[e]}"]
            ref = read_observation(g, k, cameras=("front",)).cameras["front"]
            proprio = g["proprio"][:]
        xyz = s["xyz"][0].permute(1, 2, 0).numpy()
        assert np.abs(xyz - ref.xyz).max() < 2e-3
        np.testing.assert_array_equal(np.round(s["rgb"][0].permute(1, 2, 0).numpy() * 255).astype(np.uint8), ref.rgb)
        history = proprio[[max(0, k - NHIST + 1 + j) for j in range(NHIST)]]
        np.testing.assert_allclose(s["proprio"].numpy(), history, atol=1e-6)


def test_trajectory_endpoints_and_path(built):
    path, _ = built
    keys = KeyposeDataset(path, "train")
    trajs = KeyposeDataset(path, "train", traj_mode=True)
    for i in range(len(keys)):
        a, target, proprio = trajs[i]["action"].numpy(), keys[i]["action"][0].numpy(), keys[i]["proprio"].numpy()
        assert a.shape == (TRAJ_LEN, 8)
        assert np.linalg.norm(a[0, :3] - proprio[-1, :3]) < 1e-4 and quat_angle(a[0, 3:7], proprio[-1, 3:7]) < 1e-3
        np.testing.assert_allclose(a[-1], target, atol=1e-6)
        assert np.all(a[:-1, 7] == float(proprio[-1, 7] > 0.5))  # the gripper actuates at the end of the move
    # interior points follow the recorded TCP path (up to the spread-out ~1 cm end residual)
    with h5py.File(path) as f:
        folder, ep_id = f["episodes/folder"].asstr()[0], int(f["episodes/episode_id"][0])
        traj = f["samples/trajectory"][1]
        frame_a, frame_b = f["samples/frame"][1], f["samples/frame"][2]
    with h5py.File(os.path.join(folder, "trajectory.h5")) as f:
        g = f[f"traj_{ep_id}"]
        dense = tcp_poses(g["obs/agent/qpos"][frame_a:frame_b + 1],
                          g["env_states/articulations/panda"][frame_a:frame_b + 1, :7])
    dist = np.linalg.norm(traj[:, None, :3] - dense[None, :, :3], axis=-1).min(axis=1)
    assert dist.max() < 0.015


def test_a_policy_reading_fewer_steps_or_shorter_trajectories_uses_the_same_set(built):
    path, _ = built
    full = KeyposeDataset(path, "train", traj_mode=True)
    short = KeyposeDataset(path, "train", traj_mode=True, nhist=1, traj_len=3)
    assert TRAJ_LEN != 3 and NHIST > 1
    for i in range(len(full)):
        a, b = full[i], short[i]
        np.testing.assert_array_equal(b["proprio"].numpy(), a["proprio"].numpy()[-1:])  # the most recent step
        long_path, short_path = a["action"].numpy(), b["action"].numpy()
        assert short_path.shape == (3, 8)
        np.testing.assert_allclose(short_path[[0, -1]], long_path[[0, -1]], atol=1e-5)  # same start and target
        # the middle point lies on the stored path
        gap = np.linalg.norm(long_path[1:, :3] - long_path[:-1, :3], axis=1).max()
        assert np.linalg.norm(long_path[:, :3] - short_path[1, :3], axis=1).min() <= gap + 1e-6
    with pytest.raises(ValueError, match="rebuild it with --nhist"):
        KeyposeDataset(path, "train", nhist=NHIST + 1)


def test_resample_path_spacing_and_degenerate_paths():
    p = np.stack([np.linspace(0, 0.3, 50) ** 2 / 0.3, np.zeros(50), np.zeros(50)], 1)  # uneven recording
    q = np.tile([1.0, 0, 0, 0], (50, 1))
    target = np.array([0.3, 0, 0, 1, 0, 0, 0, 0.0])
    out = resample_path(p, q, np.ones(50), target, 7)
    np.testing.assert_allclose(np.diff(out[:, 0]), 0.05, atol=1e-9)  # even in arc length
    assert list(out[:, 7]) == [1, 1, 1, 1, 1, 1, 0]
    still = resample_path(p[:1], q[:1], np.ones(1), np.array([0, 0, 0, 1, 0, 0, 0, 0.0]), 5)
    assert np.allclose(still[:, :7], [0, 0, 0, 1, 0, 0, 0]) and list(still[:, 7]) == [1, 1, 1, 1, 0]


def test_augmentation_keeps_each_pixels_point():
    gen = torch.Generator().manual_seed(0)
    xyz = torch.rand(2, 3, 40, 40, generator=gen)
    rgb = xyz.clone()  # rgb encodes the point
    for lo, hi in ((0.75, 0.75), (1.25, 1.25), (0.75, 1.25)):
        for _ in range(5):
            a_rgb, a_xyz = rescale_crop(rgb, xyz, (lo, hi), generator=gen)
            assert a_rgb.shape == rgb.shape and torch.equal(a_rgb, a_xyz)
    same_rgb, _ = rescale_crop(rgb, xyz, (1.0, 1.0), generator=gen)
    assert torch.equal(same_rgb, rgb)
    zoom, _ = rescale_crop(rgb, xyz, (1.25, 1.25), generator=gen)
    assert not torch.equal(zoom, rgb)
    # zooming in by 1.25 shows 32 of the 40 source columns
    assert len(torch.unique(zoom[0, 0], dim=1).T) <= 33


def test_augmented_samples_pair_rgb_and_xyz_from_the_same_pixel(built):
    path, _ = built
    plain, aug = KeyposeDataset(path, "train"), KeyposeDataset(path, "train", augment=True)
    torch.manual_seed(1)
    for i in range(3):
        a, b = plain[i], aug[i]
        src = torch.cat([a["rgb"], a["xyz"]], 1)[0].reshape(6, -1).T
        out = torch.cat([b["rgb"], b["xyz"]], 1)[0].reshape(6, -1).T
        assert not torch.equal(out, src)
        known = {tuple(r) for r in src.tolist()}
        assert all(tuple(r) in known for r in out.tolist())


def test_scene_motion_is_one_rigid_motion_of_points_and_poses():
    from maniskill_dda.data.augmentation import SceneMotion, random_scene_motion
    from maniskill_dda.nn.rotations import quat_to_matrix

    gen = torch.Generator().manual_seed(3)
    motion = random_scene_motion(0.3, 0.05, torch.tensor([0.1, -0.2, 0.4]), generator=gen)
    assert abs(motion.yaw) <= 0.3 and float(motion.shift.abs().max()) <= 0.05
    pts = torch.rand(50, 3, generator=gen, dtype=torch.float64)
    moved = motion.points(pts)
    # distances are kept, heights only shift, and the pivot moves by the shift alone
    def distances(p):
        return (p[:, None] - p[None]).norm(dim=-1)

    assert torch.allclose(distances(moved), distances(pts), atol=1e-12)
    assert torch.allclose(moved[:, 2] - pts[:, 2], motion.shift[2].expand(50), atol=1e-12)
    assert torch.allclose(motion.points(motion.pivot), motion.pivot + motion.shift, atol=1e-12)
    # a pose's orientation turns with the world: R_world @ R_pose, and a point held in the gripper frame
    # moves with the scene
    q = torch.randn(6, 4, generator=gen, dtype=torch.float64)
    poses = torch.cat([torch.rand(6, 3, generator=gen, dtype=torch.float64), q / q.norm(dim=-1, keepdim=True),
                       torch.ones(6, 1, dtype=torch.float64)], -1)
    out = motion.poses(poses)
    assert torch.allclose(quat_to_matrix(out[:, 3:7]), motion.rotation @ quat_to_matrix(poses[:, 3:7]), atol=1e-12)
    local = torch.tensor([0.0, 0.0, 0.1], dtype=torch.float64)
    tip = poses[:, :3] + quat_to_matrix(poses[:, 3:7]) @ local
    assert torch.allclose(out[:, :3] + quat_to_matrix(out[:, 3:7]) @ local, motion.points(tip), atol=1e-12)
    assert torch.equal(out[:, 7], poses[:, 7])
    assert torch.isnan(motion.points(torch.full((3,), float("nan")))).all()
    identity = SceneMotion(0.0, torch.zeros(3), torch.zeros(3))
    assert torch.allclose(identity.poses(poses), poses, atol=1e-12)


def test_scene_augmentation_moves_the_scene_and_its_labels_together_and_keeps_the_images(built):
    path, _ = built
    plain = KeyposeDataset(path, "train")
    aug = KeyposeDataset(path, "train", augment=True, augment_space="scene", max_yaw=0.2, max_shift=0.05)
    torch.manual_seed(2)
    for i in range(3):
        a, b = plain[i], aug[i]
        assert torch.equal(a["rgb"], b["rgb"])
        assert not torch.allclose(a["xyz"], b["xyz"])
        # the distance from every pixel's point to the target keypose is kept
        pa, pb = a["xyz"].movedim(1, -1).reshape(-1, 3), b["xyz"].movedim(1, -1).reshape(-1, 3)
        da = (pa - a["action"][-1, :3]).norm(dim=-1)
        db = (pb - b["action"][-1, :3]).norm(dim=-1)
        assert torch.allclose(da, db, atol=1e-4)
        assert torch.allclose((a["proprio"][:, :3] - a["action"][-1, :3]).norm(dim=-1),
                              (b["proprio"][:, :3] - b["action"][-1, :3]).norm(dim=-1), atol=1e-5)
        ra, rb = (s["referent_position"] - s["action"][-1, :3] for s in (a, b))
        assert torch.equal(ra.isnan(), rb.isnan())
        if not ra.isnan().any():
            assert torch.allclose(ra.norm(), rb.norm(), atol=1e-5)
    with pytest.raises(ValueError, match="augment_space"):
        KeyposeDataset(path, "train", augment=True, augment_space="colour")


def test_cached_image_features_give_the_samples_plus_the_precomputed_features(built):
    from maniskill_dda.data.feature_cache import CachedImageFeatures

    path, _ = built
    plain = KeyposeDataset(path, "train")
    calls = []

    def compute(rgb):
        calls.append(len(rgb))
        return (rgb.mean(dim=(2, 3, 4)), rgb[:, :, :, ::4, ::4] * 2)

    cached = CachedImageFeatures(plain, compute, chunk=3, progress=False)
    assert sum(calls) == len(plain) and max(calls) <= 3 and len(cached) == len(plain)
    assert np.array_equal(cached.keypose_index, plain.keypose_index)
    for i in (0, len(plain) - 1):
        s = cached[i]
        assert torch.equal(s["rgb"], plain[i]["rgb"])
        assert torch.allclose(s["image_features"][0], plain[i]["rgb"].mean(dim=(1, 2, 3)))
        assert torch.allclose(s["image_features"][1], plain[i]["rgb"][:, :, ::4, ::4] * 2)
    batch = collate([cached[0], cached[1]])
    assert batch["image_features"][1].shape[0] == 2
    with pytest.raises(ValueError, match="cache_image_features=false"):
        CachedImageFeatures(plain, lambda rgb: None, progress=False)


# ------------------------------------------------------------------------------------------ errors
def test_bad_inputs_are_clear_errors(built, demos, tmp_path):
    path, _ = built
    out = tmp_path / "x.h5"
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no demos found"):
        build_training_set([tmp_path / "empty"], out)
    with pytest.raises(ValueError, match="no demos found"):
        build_training_set([], out)
    partial = tmp_path / "partial" / TASKS[0]
    partial.mkdir(parents=True)
    shutil.copy(demos / TASKS[0] / "annotations.json", partial)
    with pytest.raises(ValueError, match="missing.*observations.h5"):
        build_training_set([partial.parent], out)
    with pytest.raises(ValueError, match="camera.*wrist.*not present"):
        build_training_set([demos], out, cameras=["wrist"])
    with pytest.raises(ValueError, match="image size mismatch"):
        build_training_set([demos], out, image_size=64)
    assert not out.exists()
    with pytest.raises(ValueError, match="unknown camera"):
        KeyposeDataset(path, "train", cameras=["left_shoulder"])
    with pytest.raises(ValueError, match="unknown split"):
        KeyposeDataset(path, "test")
    no_val = tmp_path / "no_val.h5"
    build_training_set([demos / TASKS[1]], no_val, val_fraction=0.0)
    with pytest.raises(ValueError, match="split 'val'.*no samples"):
        KeyposeDataset(no_val, "val")


def test_write_is_atomic(demos, tmp_path, monkeypatch, capsys):
    path = tmp_path / "train.h5"
    build_dataset_cli([demos / TASKS[1]], path, val_fraction=0.0)
    assert "samples" in capsys.readouterr().out
    before = path.read_bytes()

    def boom(*args, **kwargs):
        raise RuntimeError("forced failure while writing")

    monkeypatch.setattr(training_set_mod, "_scene_bounds", boom)
    with pytest.raises(RuntimeError, match="forced failure"):
        build_training_set([demos], path)
    with pytest.raises(RuntimeError, match="forced failure"):
        build_training_set([demos], tmp_path / "fresh.h5")
    assert path.read_bytes() == before  # the previous file is untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["train.h5"]  # no partial or temporary file


def test_corrupt_training_set_names_the_file(tmp_path):
    bad = tmp_path / "broken.h5"
    bad.write_bytes(b"not an hdf5 file at all")
    with pytest.raises(ValueError, match=r"broken\.h5.*not a readable HDF5 file.*mdda build-dataset"):
        KeyposeDataset(bad, "train")


def test_unknown_policy_fails_before_demos_are_built(demos, tmp_path, capsys):
    from maniskill_dda.cli import main as cli_main

    run = tmp_path / "run"
    with pytest.raises(SystemExit):
        cli_main(["train", "--policy", "nope", "--data", str(demos), "--out", str(run)])
    assert "unknown policy" in capsys.readouterr().err
    assert not (run / "dataset.h5").exists()


def test_samples_know_their_task(built):
    path, _ = built
    ds = KeyposeDataset(path, "train")
    assert set(ds.task_names) == set(TASKS)
    for i in range(len(ds)):
        sample = ds[i]
        assert ds.task_names[i] == ds.stats.tasks[int(sample["task_id"])]
        assert ("jar" in sample["instruction"]) == (ds.task_names[i] == "RLB-CloseJar-v1")


def test_samples_carry_their_keypose_index(built):
    path, _ = built
    ds = KeyposeDataset(path, "train")
    with h5py.File(path, "r") as f:
        stored = f["samples/keypose_index"][:][f["splits/train"][:]]
    assert [ds[i]["keypose_index"] for i in range(len(ds))] == stored.tolist()
    assert 0 in stored and stored.max() > 0


def test_each_sample_knows_where_the_named_object_is(built, demos):
    """Collection records the referent at every observation frame; the training set keeps, per sample, its
    point nearest the target keypose, and the expert's keyposes go to it (privileged, for training only)."""
    path, _ = built
    anns = _annotations(demos)
    for ann in anns.values():
        for ep in ann["episodes"]:
            assert len(ep["referents"]) == len(ep["observation_frames"])
            assert all(r and r["name"] and np.isfinite(r["points"]).all() for r in ep["referents"])
    ds = KeyposeDataset(path, "train")
    with h5py.File(path, "r") as f:
        referent = f["samples/referent_position"][:]
        keypose = f["samples/keypose"][:, :3]
        episode = f["samples/episode"][:]
        task_of = f["episodes/task"].asstr()[:]
    assert np.isfinite(referent).all()
    for e in np.unique(episode):
        rows = episode == e
        # the expert reaches the named jar (to put the lid on it) or the named drawer's handle
        assert np.linalg.norm(keypose[rows] - referent[rows], axis=1).min() < 0.05, task_of[e]
    item = ds[0]
    torch.testing.assert_close(item["referent_position"], torch.from_numpy(referent[int(ds.indices[0])]))


def test_training_on_cached_image_features_repeats_the_uncached_run(built, tmp_path):
    """With 3D augmentation the images never change, so caching the frozen trunk changes nothing but speed."""
    from maniskill_dda import train as train_mod

    path, _ = built
    common = {"cameras": ("front",), "image_size": 32, "embedding_dim": 24, "num_heads": 2, "batch_size": 2,
              "val_every": 3, "augment_space": "scene"}
    runs = {}
    for cache in (False, True):
        result = train_mod.train("3dda", [path], tmp_path / f"cache{cache}", preset="cpu", steps=3, progress=False,
                                 overrides={**common, "cache_image_features": cache})
        runs[cache] = result.losses
        record = json.loads((tmp_path / f"cache{cache}" / "run.json").read_text())
        assert record["train"]["cache_image_features"] is cache and record["forward_precision"] == "none"
    np.testing.assert_allclose(runs[True], runs[False], rtol=1e-4)
    with pytest.raises(ValueError, match="augment_space"):
        train_mod.train("3dda", [path], tmp_path / "bad", preset="cpu", steps=1, progress=False,
                        overrides={**common, "augment_space": "image", "cache_image_features": True})


# ---------------------------------------------------------------- merging gripper-only keyposes
def _commanded_states(targets, start_open: bool) -> list[tuple]:
    """The (pose, gripper) states an executor passes through on `targets`: reach each pose with the gripper
    as it was, then actuate; consecutive repeats collapsed."""
    states, was = [], start_open
    for t in np.asarray(targets, dtype=np.float64):
        pose, now = tuple(np.round(t[:7], 4)), bool(t[7] > 0.5)
        for state in ((pose, was), (pose, now)):
            if not states or states[-1] != state:
                states.append(state)
        was = now
    return states


def test_gripper_only_keyposes_need_the_same_pose_and_a_gripper_change():
    q = np.array([0.0, 1.0, 0.0, 0.0])
    turned = np.array([np.cos(0.05), np.sin(0.05), 0.0, 0.0])  # another orientation
    base = np.array([0.1, 0.2, 0.3])
    rows = np.array([[*base, *q, 1], [*base, *-q, 0], [*base, *q, 0], [*(base + [0.002, 0, 0]), *q, 1],
                     [*(base + [0.002, 0, 0]), *turned, 0], [*(base + [0.002, 0, 0]), *turned, 1]])
    # q and -q are one rotation; a pure gripper repeat, a 2 mm move and a 0.1 rad turn are not gripper-only
    assert gripper_only_keyposes(rows).tolist() == [False, True, False, False, False, True]
    with pytest.raises(ValueError, match=r"\(K, 8\)"):
        gripper_only_keyposes(rows[:, :7])


def test_merged_keyposes_replay_the_same_commands_with_histories_of_the_kept_observations(built):
    path, _ = built
    plain = KeyposeDataset(path, "train", nhist=NHIST)
    merged = KeyposeDataset(path, "train", nhist=NHIST, merge_actuation=True)
    assert len(merged) < len(plain)
    for e in np.unique(plain.episodes):
        rows = np.flatnonzero(plain.episodes == e)
        kept = np.flatnonzero(merged.episodes == e)
        before, after = plain._action[rows, 0].numpy(), merged._action[kept, 0].numpy()
        start_open = bool(plain._proprio[rows[0], -1, 7] > 0.5)
        assert _commanded_states(after, start_open) == _commanded_states(before, start_open)
        assert not gripper_only_keyposes(after).any()
        assert merged.keypose_index[kept].tolist() == list(range(len(kept)))
        # the kept samples are original observations, and each history holds only kept observations
        current = plain._proprio[rows, -1].numpy()
        kept_current = merged._proprio[kept, -1].numpy()
        assert all(any(np.array_equal(c, o) for o in current) for c in kept_current)
        for j in range(len(kept)):
            expect = kept_current[[max(0, j - NHIST + 1 + t) for t in range(NHIST)]]
            np.testing.assert_array_equal(merged._proprio[kept[j]].numpy(), expect)
        if plain.task_names[rows[0]] == "RLB-CloseJar-v1":  # its expert grasps and releases in place
            assert len(rows) - len(kept) == 2
    sample = merged[0]
    assert sample["action"].shape == (1, 8) and sample["keypose_index"] == 0


def test_merge_actuation_refuses_what_it_cannot_merge(built):
    path, _ = built
    with pytest.raises(ValueError, match="keypose-mode"):
        KeyposeDataset(path, "train", traj_mode=True, merge_actuation=True)
    targets = np.tile(np.array([0.1, 0.2, 0.3, 1, 0, 0, 0, 1.0]), (3, 1))
    with pytest.raises(ValueError, match="same split"):
        merge_actuation(np.zeros(2), np.array([0, 2]), targets[:2], np.zeros((2, 3, 8)))
    targets[1, 7], targets[2, 0], targets[2, 7] = 0.0, 0.15, 0.0  # close in place, then move closed
    keep, new, hist, index = merge_actuation(np.zeros(3), np.arange(3), targets, np.arange(72.0).reshape(3, 3, 8))
    assert keep.tolist() == [0, 2] and new[:, 7].tolist() == [0.0, 0.0] and index.tolist() == [0, 1]
    assert targets[0, 7] == 1.0  # the input is left as it was
    np.testing.assert_array_equal(hist[1], np.arange(72.0).reshape(3, 3, 8)[[0, 0, 2], -1])
