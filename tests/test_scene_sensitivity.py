"""The metrics of benchmarks/scene_sensitivity.py, checked with fake policies on synthetic samples."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from maniskill_dda.actions import Keypose

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "scene_sensitivity.py"
_spec = importlib.util.spec_from_file_location("scene_sensitivity", _PATH)
ss = importlib.util.module_from_spec(_spec)
sys.modules["scene_sensitivity"] = ss
_spec.loader.exec_module(ss)

CAMERAS = ("front", "wrist")
QUAT = np.array([1.0, 0.0, 0.0, 0.0])


class _Fake:
    """A policy whose position is `fn(item)` for each batch item (its `xyz` maps and `instruction`)."""

    def __init__(self, fn) -> None:
        self.fn = fn
        self.config = SimpleNamespace(cameras=CAMERAS)

    def predict(self, batch) -> list[Keypose]:
        items = [SimpleNamespace(xyz=xyz, instruction=text) for xyz, text in zip(batch["xyz"], batch["instruction"],
                                                                                  strict=True)]
        return [Keypose(self.fn(item), QUAT, True) for item in items]


def follows_scene(obs) -> np.ndarray:
    """The mean of the xyz maps (V, 3, H, W): moves exactly with the scene."""
    return obs.xyz.double().mean(dim=(0, 2, 3)).numpy()


def constant(obs) -> np.ndarray:
    return np.array([0.1, -0.2, 0.3])


def noisy_constant(obs) -> np.ndarray:
    """A constant plus diffusion-like noise from torch's global RNG."""
    return np.array([0.1, -0.2, 0.3]) + 0.05 * torch.randn(3).numpy()


DRAWERS = {"top": 0.4, "middle": 0.3, "bottom": 0.2}


def follows_instruction(obs) -> np.ndarray:
    """Height from the drawer word of the instruction, so paraphrases agree."""
    word = next(w for w in DRAWERS if w in obs.instruction)
    return np.array([0.0, 0.0, DRAWERS[word]])


def _sample(target, episode: int, keypose_index: int, variation: int = 0, task: str = "T",
            instruction: str = "open the top drawer", scene=None) -> dict:
    """One sample whose xyz maps are all `scene` (default: the target)."""
    scene = np.asarray(target if scene is None else scene, dtype=np.float32)
    xyz = torch.from_numpy(np.broadcast_to(scene[None, :, None, None], (len(CAMERAS), 3, 4, 4)).copy())
    action = torch.zeros(1, 8)
    action[0, :3] = torch.as_tensor(target, dtype=torch.float32)
    action[0, 3] = 1.0
    return {"rgb": torch.full((len(CAMERAS), 3, 4, 4), 0.5), "xyz": xyz, "proprio": torch.zeros(3, 8),
            "action": action, "instruction": instruction, "task_id": torch.tensor(0),
            "variation": torch.tensor(variation), "episode": episode, "keypose_index": keypose_index, "task": task}


def _episodes(n: int = 4, variation_of=lambda e: 0) -> list[dict]:
    """n episodes of two keyposes; first-keypose targets 10 cm apart, later ones fixed."""
    out = []
    for e in range(n):
        out.append(_sample([0.1 * e, 0.0, 0.1], e, 0, variation_of(e)))
        out.append(_sample([0.5, 0.5, 0.5], e, 1, variation_of(e)))
    return out


def test_first_keypose_indices_use_the_keypose_index_or_file_order():
    samples = _episodes(3)
    assert ss.first_keypose_indices(samples) == [0, 2, 4]
    shuffled = [samples[1], samples[0], samples[3], samples[2]]  # later keypose listed first
    assert ss.first_keypose_indices(shuffled) == [1, 3]
    no_index = [{k: v for k, v in s.items() if k != "keypose_index"} for s in shuffled]
    assert ss.first_keypose_indices(no_index) == [0, 2]
    # A subset that lacks some episodes' first keyposes: the caller's flags decide.
    flagged = [dict(s, first_keypose=s["keypose_index"] == 0) for s in samples[1:]]
    assert ss.first_keypose_indices(flagged) == [1, 3]


def test_scene_following_policy_has_sensitivity_one():
    res = ss.scene_sensitivity(_Fake(follows_scene), _episodes(4), max_pairs=20)
    task = res["tasks"]["T"]
    assert task["pairs"] == 12 and task["pairing"] == "same variation"
    assert task["median_s"] == pytest.approx(1.0, abs=1e-5)
    assert task["median_norm_ratio"] == pytest.approx(1.0, abs=1e-5)
    assert task["median_hybrid_error_cm"] == pytest.approx(0.0, abs=1e-3)
    assert res["overall"]["median_s"] > 0.5


@pytest.mark.parametrize("fn", [constant, noisy_constant])
def test_scene_blind_policy_has_sensitivity_zero(fn):
    """Exactly 0, also for a noisy policy: both predictions of a pair get the same seed."""
    res = ss.scene_sensitivity(_Fake(fn), _episodes(4), max_pairs=5, seed=3)
    assert res["tasks"]["T"]["pairs"] == 5
    assert all(s == 0.0 for s in res["tasks"]["T"]["s"])
    assert res["overall"]["median_s"] == 0.0 and res["overall"]["median_norm_ratio"] == 0.0


def test_scene_pairs_prefer_one_variation_and_skip_close_targets():
    samples = _episodes(4, variation_of=lambda e: e % 2)  # variation 0: episodes 0, 2; variation 1: 1, 3
    samples.append(_sample([0.205, 0.0, 0.1], 9, 0, 0))  # 0.5 cm from episode 2's target
    res = ss.scene_sensitivity(_Fake(follows_scene), samples)["tasks"]["T"]
    assert res["pairing"] == "same variation"
    assert res["pairs"] == 2 + 2 + 2  # (0,2) (0,9) (1,3), both orders; (2,9) is too close
    assert res["skipped_close_pairs"] == 2
    one_each = _episodes(3, variation_of=lambda e: e)
    res = ss.scene_sensitivity(_Fake(follows_scene), one_each)["tasks"]["T"]
    assert res["pairing"] == "any variation" and res["pairs"] == 6


def _drawer_samples() -> list[dict]:
    texts = {0: ["open the top drawer", "slide the top drawer open"], 1: ["open the bottom drawer"]}
    height = {0: DRAWERS["top"], 1: DRAWERS["bottom"]}
    out = []
    for e in range(4):
        v = e % 2
        out.append(_sample([0.03 * e, 0.0, height[v]], e, 0, v, instruction=texts[v][e // 2 % len(texts[v])],
                           scene=[0.0, 0.0, 0.0]))
        out.append(_sample([0.5, 0.5, 0.5], e, 1, v, instruction=texts[v][0]))
    return out


def test_instruction_swap_moves_an_instruction_following_policy():
    res = ss.instruction_sensitivity(_Fake(follows_instruction), _drawer_samples())
    task = res["tasks"]["T"]
    assert task["variations"] == 2 and task["swaps"] == 4
    assert task["median_shift_cm"] == pytest.approx(20.0, abs=1e-4)  # top <-> bottom drawer
    assert 19.0 < task["median_target_distance_other_variation_cm"] < 21.0
    assert task["median_target_distance_same_variation_cm"] == pytest.approx(6.0, abs=1e-4)
    # Only variation 0 has a paraphrase; "open" and "slide ... open" of the top drawer agree.
    assert task["paraphrase_swaps"] == 2 and task["median_paraphrase_shift_cm"] == pytest.approx(0.0, abs=1e-6)


def test_instruction_swap_leaves_a_blind_policy_alone():
    res = ss.instruction_sensitivity(_Fake(noisy_constant), _drawer_samples(), seed=1)
    assert res["overall"]["median_shift_cm"] == 0.0 and res["overall"]["median_paraphrase_shift_cm"] == 0.0


def test_report_errors_and_json_friendly_output():
    samples = _drawer_samples()
    report = ss.sensitivity_report(_Fake(follows_instruction), samples, max_pairs=20)
    err = report["errors"]["overall"]
    assert err["first_n"] == 4 and err["later_n"] == 4
    # First keyposes: the instruction gives the height; x is off by 0, 3, 6, 9 cm.
    assert err["first_median_cm"] == pytest.approx(4.5, abs=1e-4)
    # Shared cache: the unswapped first-keypose predictions are made once.
    assert report["scene"]["overall"]["pairs"] == 4  # (0, 2) and (1, 3), both orders
    assert report["act_calls"] == 4 + 4 + 2 + 4 + 4
    text = ss.format_report(report)
    assert "| T |" in text and "Scene sensitivity" in text
