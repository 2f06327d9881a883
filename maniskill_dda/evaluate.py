"""Closed-loop evaluation of a policy (or a checkpoint) on tasks, with a resumable result JSON.

Every episode:
- is seeded from the held-out range: seed `EVAL_SEED_START + seed + i` for episode i, the
  same seeds for every task; the env is reset with `reconfigure=True`, which rebuilds the
  PhysX scene, so an episode's outcome depends on its seed only (not on the episodes that
  ran before it in the process: PhysX keeps contact state across plain resets, and a
  resumed run must give what an uninterrupted one gives);
- runs up to the task's `max_keyposes` predictions: render the posed observation (the
  cameras only when the policy's `needs_cameras` is true, the default), add Gaussian noise of
  standard deviation `depth_noise` metres to every xyz coordinate (the noisy-depth
  ablation), check it is finite, `policy.act(obs)`, execute the `Keypose` with
  `KeyposeExecutor` or the `Trajectory` with `TrajectoryExecutor`, then check
  `env.evaluate()`: success is `success_once` (the episode stops at the first success);
- records seed, variation, instruction, success, the number of predictions, each
  unsuccessful step's failure (ik_failed / planning_failed / collision / not_reached /
  exception with its text) and wall time split into reset, rendering, inference, planning
  and physics (`env.step`), plus video time.
An exception inside an episode (from the policy, or a ValueError for a non-finite
observation) is recorded on that episode, and the run goes on.

Policies with `needs_env = True` (the oracle) get `attach_env(env, keypose_executor)` after
every reset. `act` returning None ends the episode. A policy with a diffusion sampler
exposes `set_sampler(sampler, steps)` for `--sampler/--sampler-steps`.

The result JSON is rewritten atomically after every episode; a rerun with the same path
skips the (task, seed) pairs it holds, and refuses to mix settings (policy config,
checkpoint, seed, depth noise, sampler) with a clear error. `validate_result(path)` checks a
file against `RESULT_SCHEMA` (a JSON Schema, validated by the small checker below: the
`jsonschema` package is not a dependency) and the summary against the episodes.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import gymnasium as gym
import jsonschema
import numpy as np
import torch

from maniskill_dda.actions import Keypose, Trajectory
from maniskill_dda.control.keypose_executor import ExecutionOutcome, KeyposeExecutor
from maniskill_dda.control.trajectory_executor import TrajectoryExecutor
from maniskill_dda.io import read_json, write_json_atomic
from maniskill_dda.observation import CameraView, PosedObservation, ProprioHistory
from maniskill_dda.policies.base import Policy, get_policy_entry, make_config
from maniskill_dda.provenance import provenance
from maniskill_dda.seeds import EVAL_SEED_START
from maniskill_dda.tasks import get_task
from maniskill_dda.tasks.common.base import RLBENCH_CAMERAS

RESULT_KIND = "maniskill_dda.eval_result"
SCHEMA_VERSION = 1
Z95 = 1.959963984540054  # the standard normal's 97.5% quantile
SAMPLERS = ("ddpm", "ddim")
# Settings that must agree between a result file and a run resuming it.
MATCHED_SETTINGS = ("seed", "depth_noise", "sampler", "steps", "reconfigure_each_episode")
VIDEO_FPS = 10
VIDEO_EVERY = 2  # control steps per video frame (20 Hz control: 10 frames per second of simulation)


# ---------------------------------------------------------------------------- statistics
def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (95% by default); (0, 1) when n = 0."""
    if n < 0 or not 0 <= successes <= n:
        raise ValueError(f"need 0 <= successes <= n, got {successes}/{n}")
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


# ---------------------------------------------------------------------------- schema
_TIMINGS = {"type": "object", "required": ["reset_s", "render_s", "inference_s", "planning_s", "physics_s",
                                           "video_s", "total_s"],
            "additionalProperties": {"type": "number", "minimum": 0}}
_STEP = {"type": "object", "required": ["prediction", "action", "reached", "failure"],
         "properties": {"prediction": {"type": "integer", "minimum": 0},
                        "action": {"enum": ["keypose", "trajectory"]},
                        "reached": {"type": "boolean"},
                        "failure": {"type": ["string", "null"]},
                        "detail": {"type": "string"},
                        "planner": {"type": ["string", "null"]},
                        "position_error": {"type": "number"},
                        "rotation_error": {"type": "number"},
                        "steps": {"type": "integer", "minimum": 0}}}
_EPISODE = {
    "type": "object",
    "required": ["task", "episode", "seed", "variation", "instruction", "success", "num_predictions",
                 "failures", "steps", "error", "ended_by", "timings"],
    "properties": {
        "task": {"type": "string"},
        "episode": {"type": "integer", "minimum": 0},
        "seed": {"type": "integer", "minimum": EVAL_SEED_START},
        "variation": {"type": ["integer", "null"]},
        "instruction": {"type": ["string", "null"]},
        "success": {"type": "boolean"},
        "num_predictions": {"type": "integer", "minimum": 0},
        "failures": {"type": "array", "items": {
            "type": "object", "required": ["prediction", "reason", "detail"],
            "properties": {"prediction": {"type": "integer", "minimum": 0}, "reason": {"type": "string"},
                           "detail": {"type": "string"}}}},
        "steps": {"type": "array", "items": _STEP},
        "error": {"type": ["string", "null"]},
        "ended_by": {"enum": ["success", "max_keyposes", "policy_done", "exception"]},
        "timings": _TIMINGS,
        "video": {"type": ["string", "null"]},
    },
}
_TASK_SUMMARY = {
    "type": "object",
    "required": ["episodes", "successes", "success_rate", "ci95", "std", "seeds", "mean_predictions",
                 "errors", "seconds_per_episode"],
    "properties": {
        "episodes": {"type": "integer", "minimum": 1},
        "successes": {"type": "integer", "minimum": 0},
        "success_rate": {"type": "number", "minimum": 0, "maximum": 1},
        "ci95": {"type": "array", "items": {"type": "number", "minimum": 0, "maximum": 1},
                 "minItems": 2, "maxItems": 2},
        "std": {"type": "number", "minimum": 0},
        "seeds": {"type": "array", "items": {"type": "integer"}},
        "mean_predictions": {"type": "number", "minimum": 0},
        "errors": {"type": "integer", "minimum": 0},
        "seconds_per_episode": {"type": "number", "minimum": 0},
        "timings_mean": _TIMINGS,
    },
}
RESULT_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "maniskill-dda evaluation result",
    "type": "object",
    "required": ["kind", "schema_version", "policy", "settings", "provenance", "created", "updated",
                 "episodes", "summary"],
    "properties": {
        "kind": {"enum": [RESULT_KIND]},
        "schema_version": {"enum": [SCHEMA_VERSION]},
        "policy": {"type": "object", "required": ["name", "preset", "config", "checkpoint"],
                   "properties": {"name": {"type": "string"}, "preset": {"type": "string"},
                                  "config": {"type": "object", "required": ["policy", "cameras", "image_size"]},
                                  "checkpoint": {"type": ["string", "null"]},
                                  "trained_tasks": {"type": ["array", "null"], "items": {"type": "string"}}}},
        "settings": {"type": "object",
                     "required": ["tasks", "episodes", "seed", "seed_start", "depth_noise", "sampler", "steps",
                                  "reconfigure_each_episode"],
                     "properties": {"tasks": {"type": "array", "items": {"type": "string"}, "minItems": 1},
                                    "episodes": {"type": "integer", "minimum": 1},
                                    "seed": {"type": "integer", "minimum": 0},
                                    "seed_start": {"type": "integer", "minimum": EVAL_SEED_START},
                                    "depth_noise": {"type": "number", "minimum": 0},
                                    "sampler": {"enum": [*SAMPLERS, None]},
                                    "steps": {"type": ["integer", "null"], "minimum": 1},
                                    "reconfigure_each_episode": {"type": "boolean"}}},
        "provenance": {"type": "object", "required": ["maniskill_dda", "git_commit"]},
        "created": {"type": "string"},
        "updated": {"type": "string"},
        "episodes": {"type": "array", "items": _EPISODE},
        "summary": {"type": "object", "required": ["tasks", "mean_success", "episodes", "timings_total"],
                    "properties": {"tasks": {"type": "object", "additionalProperties": _TASK_SUMMARY},
                                   "mean_success": {"type": ["number", "null"], "minimum": 0, "maximum": 1},
                                   "episodes": {"type": "integer", "minimum": 0},
                                   "timings_total": _TIMINGS}},
    },
}

_VALIDATOR = jsonschema.Draft202012Validator(RESULT_SCHEMA)


def schema_errors(value: Any) -> list[str]:
    """Errors of `value` against :data:`RESULT_SCHEMA` (JSON Schema draft 2020-12, checked by
    the `jsonschema` library), each as ``$.json.path: message``, in document order."""
    errors = sorted(_VALIDATOR.iter_errors(value), key=lambda e: list(map(str, e.absolute_path)))
    return [f"{e.json_path}: {e.message}" for e in errors]


def validate_result(path_or_data: str | os.PathLike | dict) -> dict:
    """Check a result file (or its loaded dict) against the schema and its summary against its
    episodes; returns the data, or raises ValueError listing the problems."""
    data = path_or_data if isinstance(path_or_data, dict) else read_json(path_or_data, "evaluation result")
    where = "result" if isinstance(path_or_data, dict) else str(path_or_data)
    errors = schema_errors(data)
    if not errors:
        keys = [(e["task"], e["seed"]) for e in data["episodes"]]
        if len(set(keys)) != len(keys):
            errors.append("$.episodes: a (task, seed) pair appears twice")
        expected = summarize(data["episodes"])
        for task, s in data["summary"]["tasks"].items():
            e = expected["tasks"].get(task)
            if e is None or e["episodes"] != s["episodes"] or e["successes"] != s["successes"]:
                errors.append(f"$.summary.tasks.{task}: does not match the episodes")
        missing = sorted(set(expected["tasks"]) - set(data["summary"]["tasks"]))
        if missing:
            errors.append(f"$.summary.tasks: no summary for {missing}")
    if errors:
        shown = "; ".join(errors[:10]) + (f"; ... ({len(errors) - 10} more)" if len(errors) > 10 else "")
        raise ValueError(f"{where} is not a valid evaluation result: {shown}")
    return data


# ---------------------------------------------------------------------------- summary
_TIMING_KEYS = ("reset_s", "render_s", "inference_s", "planning_s", "physics_s", "video_s", "total_s")


def _zero_timings() -> dict[str, float]:
    return dict.fromkeys(_TIMING_KEYS, 0.0)


def summarize(episodes: Sequence[dict]) -> dict:
    """Per-task success, 95% Wilson interval, std, seeds and mean timings; the mean over tasks."""
    by_task: dict[str, list[dict]] = {}
    for ep in episodes:
        by_task.setdefault(ep["task"], []).append(ep)
    tasks = {}
    for task, eps in by_task.items():
        eps = sorted(eps, key=lambda e: e["seed"])
        n, k = len(eps), sum(bool(e["success"]) for e in eps)
        p = k / n
        lo, hi = wilson_interval(k, n)
        mean_t = {key: float(np.mean([e["timings"][key] for e in eps])) for key in _TIMING_KEYS}
        tasks[task] = {
            "episodes": n, "successes": k, "success_rate": p, "ci95": [lo, hi], "std": math.sqrt(p * (1 - p)),
            "seeds": [e["seed"] for e in eps],
            "mean_predictions": float(np.mean([e["num_predictions"] for e in eps])),
            "errors": sum(e["error"] is not None for e in eps),
            "seconds_per_episode": mean_t["total_s"], "timings_mean": mean_t,
        }
    total = _zero_timings()
    for ep in episodes:
        for key in _TIMING_KEYS:
            total[key] += ep["timings"][key]
    mean = float(np.mean([t["success_rate"] for t in tasks.values()])) if tasks else None
    return {"tasks": tasks, "mean_success": mean, "episodes": len(episodes), "timings_total": total}


# ---------------------------------------------------------------------------- policies
def make_policy(name: str, preset: str | None = None, **overrides: Any) -> Policy:
    """A registered policy built from its config alone (for policies such as the oracle that need no weights)."""
    entry = get_policy_entry(name)
    return entry.policy_cls(make_config(name, preset, **overrides))


def load_checkpoint_policy(run_dir: str | os.PathLike) -> Policy:
    """Load a trained policy from a run or checkpoint folder, with a clear error when it is missing."""
    path = Path(run_dir)
    if not path.exists():
        raise ValueError(f"checkpoint folder not found: {path} (give a run folder written by `mdda train`)")
    if not path.is_dir():
        raise ValueError(f"checkpoint {path} is not a folder (give a run folder written by `mdda train`)")
    from maniskill_dda.policies.checkpoint import load_policy

    return load_policy(path)


def check_policy_fits(policy: Policy, tasks: Sequence[str], source: str) -> None:
    """Raise ValueError when the policy was not trained on a task or asks for cameras the data lacks."""
    config = policy.config
    unknown = [c for c in config.cameras if c not in RLBENCH_CAMERAS]
    if unknown:
        raise ValueError(f"{source} asks for camera(s) {unknown}, which the tasks do not have "
                         f"(choose from {list(RLBENCH_CAMERAS)})")
    stats = policy.stats
    if stats is None:
        return
    trained = list(stats.tasks or [])
    if trained:
        untrained = [t for t in tasks if t not in trained]
        if untrained:
            raise ValueError(f"{source} was not trained on {untrained}; it was trained on {trained}")
    data_cams = list(stats.cameras or [])
    if data_cams:
        missing = [c for c in config.cameras if c not in data_cams]
        if missing:
            raise ValueError(f"{source} config uses camera(s) {missing} that its training data lacks "
                             f"(the data has {data_cams})")


def _policy_record(policy: Policy, checkpoint: str | None) -> dict:
    trained = list(policy.stats.tasks) if policy.stats is not None and policy.stats.tasks else None
    config = policy.config
    return {"name": config.name, "preset": config.preset, "config": config.to_dict(),
            "checkpoint": checkpoint, "trained_tasks": trained}


# ---------------------------------------------------------------------------- env plumbing
class _StepClock(gym.Wrapper):
    """Times `env.step` (physics) and hands each step to the video recorder (timed apart)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.physics_s = 0.0
        self.recorder: _VideoRecorder | None = None

    def step(self, action):
        t0 = time.perf_counter()
        out = self.env.step(action)
        self.physics_s += time.perf_counter() - t0
        if self.recorder is not None:
            self.recorder.on_step()
        return out


def _wrap_text(text: str, width: int) -> list[str]:
    lines, line = [], ""
    for word in text.split():
        if line and len(line) + 1 + len(word) > width:
            lines.append(line)
            line = word
        else:
            line = f"{line} {word}".strip()
    return [*lines, line] if line else lines


class _VideoRecorder:
    """Frames from the env's human render camera every `every` control steps, with text drawn on."""

    def __init__(self, base, path: Path, instruction: str, every: int = VIDEO_EVERY) -> None:
        self.base, self.path, self.instruction, self.every = base, path, instruction, every
        self.frames: list[np.ndarray] = []
        self.count = 0
        self.prediction = 0
        self.seconds = 0.0
        self.capture()

    def _frame(self) -> np.ndarray:
        img = self.base.render_rgb_array()
        if hasattr(img, "cpu"):
            img = img.cpu().numpy()
        img = np.asarray(img)
        return np.ascontiguousarray(img[0] if img.ndim == 4 else img).astype(np.uint8)

    def _annotate(self, img: np.ndarray, lines: list[tuple[str, tuple[int, int, int]]], top: bool) -> np.ndarray:
        import cv2

        h = img.shape[0]
        for i, (text, colour) in enumerate(lines):
            y = 18 + 16 * i if top else h - 10 - 16 * (len(lines) - 1 - i)
            cv2.putText(img, text, (6, y), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
            cv2.putText(img, text, (6, y), cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1, cv2.LINE_AA)
        return img

    def capture(self) -> None:
        t0 = time.perf_counter()
        img = self._frame()
        width = max(20, img.shape[1] // 8)
        img = self._annotate(img, [(t, (255, 255, 255)) for t in _wrap_text(self.instruction, width)], top=True)
        img = self._annotate(img, [(f"prediction {self.prediction}", (255, 255, 0))], top=False)
        self.frames.append(img)
        self.seconds += time.perf_counter() - t0

    def on_step(self) -> None:
        self.count += 1
        if self.count % self.every == 0:
            self.capture()

    def finish(self, success: bool, reason: str) -> str:
        """Write the mp4 (the last frame held for a second, with the outcome) and return its path."""
        import imageio.v2 as imageio

        t0 = time.perf_counter()
        self.capture()
        text = "SUCCESS" if success else f"FAILED: {reason}"
        colour = (0, 255, 0) if success else (255, 64, 64)
        last = self._annotate(self.frames[-1].copy(), [(t, colour) for t in _wrap_text(text, 40)], top=False)
        frames = [*self.frames[:-1], *([last] * VIDEO_FPS)]
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(f".{self.path.stem}.tmp{self.path.suffix}")
        imageio.mimwrite(tmp, frames, fps=VIDEO_FPS, macro_block_size=1)
        os.replace(tmp, self.path)
        self.seconds += time.perf_counter() - t0
        return str(self.path)


def _render_observation(base, proprio: np.ndarray, with_cameras: bool) -> PosedObservation:
    """The posed observation now (cameras rendered only if asked)."""
    if with_cameras:
        return base.posed_observation(proprio)
    return PosedObservation(cameras={}, proprio=np.asarray(proprio, np.float32), instruction=base.instruction)


def add_depth_noise(obs: PosedObservation, sigma: float, rng: np.random.Generator) -> PosedObservation:
    """Add N(0, sigma^2) metres to every coordinate of every camera's xyz point (in place)."""
    if sigma <= 0:
        return obs
    for name, view in obs.cameras.items():
        noisy = view.xyz + rng.normal(0.0, sigma, size=view.xyz.shape).astype(view.xyz.dtype)
        obs.cameras[name] = CameraView(view.rgb, noisy, view.intrinsic, view.cam2world, view.depth, view.seg)
    return obs


# ---------------------------------------------------------------------------- the loop
class _TaskRunner:
    """One task's env, executors and policy binding; runs episodes."""

    def __init__(self, task: str, policy: Policy, depth_noise: float, video_dir: Path | None,
                 reconfigure: bool) -> None:
        from maniskill_dda.data.collect import make_env

        cfg = policy.config
        self.task, self.policy, self.depth_noise, self.video_dir = task, policy, depth_noise, video_dir
        self.reconfigure = reconfigure
        self.env = _StepClock(make_env(task, tuple(cfg.cameras), cfg.image_size))
        self.base = self.env.unwrapped
        self.keypose_executor = KeyposeExecutor(self.env)
        self.trajectory_executor = TrajectoryExecutor(self.env, keypose_executor=self.keypose_executor)
        self.with_cameras = policy.needs_cameras
        self.needs_env = policy.needs_env

    def close(self) -> None:
        self.env.close()

    def execute(self, action: Keypose | Trajectory) -> tuple[str, ExecutionOutcome]:
        if isinstance(action, Keypose):
            return "keypose", self.keypose_executor.execute(action)
        if isinstance(action, Trajectory):
            return "trajectory", self.trajectory_executor.execute(action)
        raise TypeError(f"policy.act returned {type(action).__name__}; expected Keypose, Trajectory or None")

    def run_episode(self, index: int, seed: int) -> dict:
        t_start = time.perf_counter()
        timings = _zero_timings()
        env, base, policy = self.env, self.base, self.policy
        rec: dict[str, Any] = {"task": self.task, "episode": index, "seed": seed, "variation": None,
                               "instruction": None, "success": False, "num_predictions": 0, "failures": [],
                               "steps": [], "error": None, "ended_by": "max_keyposes", "video": None}
        recorder = None
        k = 0
        try:
            t0 = time.perf_counter()
            env.reset(seed=seed, options={"reconfigure": True} if self.reconfigure else {})
            self.keypose_executor.reset()
            policy.reset()
            if self.needs_env:
                policy.attach_env(env, self.keypose_executor)
            timings["reset_s"] = time.perf_counter() - t0
            rec["variation"], rec["instruction"] = int(base.variation), str(base.instruction)
            if self.video_dir is not None:
                recorder = _VideoRecorder(base, self.video_dir / f"{self.task}_seed{seed}.mp4", base.instruction)
                env.recorder = recorder
            history = ProprioHistory(policy.config.nhist)
            history.push(base.proprio_state())
            rng = np.random.default_rng(seed)
            # a stochastic policy (diffusion noise) draws from torch's global RNG: seeding it per
            # episode makes an episode's outcome independent of the episodes run before it
            torch.manual_seed(seed)
            for k in range(base.max_keyposes):
                t0 = time.perf_counter()
                obs = _render_observation(base, history.array(), self.with_cameras)
                obs = add_depth_noise(obs, self.depth_noise, rng)
                obs.validate()
                timings["render_s"] += time.perf_counter() - t0
                t0 = time.perf_counter()
                with torch.no_grad():
                    action = policy.act(obs)
                timings["inference_s"] += time.perf_counter() - t0
                if action is None:
                    rec["ended_by"] = "policy_done"
                    break
                phys0, video0 = env.physics_s, recorder.seconds if recorder else 0.0
                t0 = time.perf_counter()
                if recorder is not None:
                    recorder.prediction = k + 1
                kind, outcome = self.execute(action)
                elapsed = time.perf_counter() - t0
                physics = env.physics_s - phys0
                video = (recorder.seconds if recorder else 0.0) - video0
                timings["physics_s"] += physics
                timings["planning_s"] += max(0.0, elapsed - physics - video)
                rec["num_predictions"] = k + 1
                rec["steps"].append({"prediction": k, "action": kind, "reached": outcome.reached,
                                     "failure": outcome.failure, "detail": outcome.detail,
                                     "planner": outcome.planner, "position_error": round(outcome.position_error, 5),
                                     "rotation_error": round(outcome.rotation_error, 5), "steps": outcome.steps})
                if outcome.failure is not None:
                    rec["failures"].append({"prediction": k, "reason": outcome.failure, "detail": outcome.detail})
                history.push(base.proprio_state())
                if bool(base.evaluate()["success"][0]):
                    rec["success"], rec["ended_by"] = True, "success"
                    break
        except Exception as e:  # one episode's crash is recorded; the run goes on
            rec["error"] = f"{type(e).__name__}: {e}"
            rec["ended_by"] = "exception"
            rec["failures"].append({"prediction": k, "reason": "exception", "detail": rec["error"]})
        finally:
            env.recorder = None
        if recorder is not None:
            try:
                rec["video"] = recorder.finish(rec["success"], _episode_reason(rec))
            except Exception as e:  # a broken video never loses the episode's result
                rec["error"] = rec["error"] or f"video: {type(e).__name__}: {e}"
            timings["video_s"] = recorder.seconds
        timings["total_s"] = time.perf_counter() - t_start
        rec["timings"] = {k: round(v, 5) for k, v in timings.items()}
        return rec


def _episode_reason(rec: dict) -> str:
    if rec["success"]:
        return "success"
    if rec["error"]:
        return rec["error"]
    if rec["ended_by"] == "policy_done":
        return "policy stopped without solving the task"
    last = rec["failures"][-1]["reason"] if rec["failures"] else "task not solved"
    return f"{last} after {rec['num_predictions']} predictions"


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _check_resume(existing: dict, policy_rec: dict, settings: dict, path: Path) -> None:
    problems = []
    if existing["policy"]["config"] != policy_rec["config"]:
        old, new = existing["policy"]["config"], policy_rec["config"]
        keys = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
        problems.append(f"policy config ({', '.join(f'{k}: {old.get(k)!r} vs {new.get(k)!r}' for k in keys)})")
    if existing["policy"]["checkpoint"] != policy_rec["checkpoint"]:
        problems.append(f"checkpoint ({existing['policy']['checkpoint']!r} vs {policy_rec['checkpoint']!r})")
    for key in MATCHED_SETTINGS:
        if existing["settings"].get(key) != settings[key]:
            problems.append(f"{key} ({existing['settings'].get(key)!r} vs {settings[key]!r})")
    if problems:
        raise ValueError(f"{path} holds results of a different evaluation: " + "; ".join(problems)
                         + ". Use another --out, or delete the file to start over.")


def evaluate(
    policy_or_checkpoint: Policy | str | os.PathLike,
    tasks: Sequence[str],
    episodes: int,
    seed: int,
    out_json: str | os.PathLike,
    video_dir: str | os.PathLike | None = None,
    depth_noise: float = 0.0,
    sampler: str | None = None,
    sampler_steps: int | None = None,
    reconfigure_each_episode: bool = True,
    progress: bool = False,
) -> dict:
    """Evaluate a policy instance, or the checkpoint in a run folder, on `tasks` for `episodes`
    held-out episodes each; returns the result (also in `out_json`, rewritten after every episode)."""
    tasks = list(dict.fromkeys(tasks))
    if not tasks:
        raise ValueError("give at least one task (see `mdda tasks`)")
    for t in tasks:
        get_task(t)
    if episodes < 1:
        raise ValueError(f"--episodes must be at least 1, got {episodes}")
    if seed < 0:
        raise ValueError(f"--seed must be >= 0 (episode seeds are {EVAL_SEED_START} + seed + i), got {seed}")
    if not (math.isfinite(depth_noise) and depth_noise >= 0):
        raise ValueError(f"--depth-noise must be a finite sigma >= 0 in metres, got {depth_noise}")
    if sampler is not None and sampler not in SAMPLERS:
        raise ValueError(f"--sampler must be one of {SAMPLERS}, got '{sampler}'")
    if sampler_steps is not None and sampler_steps < 1:
        raise ValueError(f"--sampler-steps must be at least 1, got {sampler_steps}")

    if isinstance(policy_or_checkpoint, Policy):
        policy, checkpoint = policy_or_checkpoint, None
        source = f"policy '{policy.config.name}'"
    else:
        policy = load_checkpoint_policy(policy_or_checkpoint)
        checkpoint = str(Path(policy_or_checkpoint).resolve())
        source = f"checkpoint {policy_or_checkpoint}"
    check_policy_fits(policy, tasks, source)
    if sampler is not None or sampler_steps is not None:
        if not policy.samplers:
            raise ValueError(f"{source} has no diffusion sampler: --sampler/--sampler-steps do not apply to it")
        policy.set_sampler(sampler, sampler_steps)
    if policy.needs_env and type(policy).attach_env is Policy.attach_env:
        raise ValueError(f"{source} sets needs_env but has no attach_env(env, executor)")
    policy.eval()

    out_json = Path(out_json)
    video = Path(video_dir) if video_dir is not None else None
    policy_rec = _policy_record(policy, checkpoint)
    settings = {"tasks": tasks, "episodes": episodes, "seed": seed, "seed_start": EVAL_SEED_START + seed,
                "depth_noise": float(depth_noise), "sampler": sampler, "steps": sampler_steps,
                "reconfigure_each_episode": bool(reconfigure_each_episode),
                "video_dir": str(video) if video is not None else None}
    if out_json.exists():
        result = validate_result(out_json)
        _check_resume(result, policy_rec, settings, out_json)
        result["settings"].update(
            tasks=list(dict.fromkeys([*result["settings"]["tasks"], *tasks])),
            episodes=max(result["settings"]["episodes"], episodes), video_dir=settings["video_dir"])
    else:
        now = _now()
        result = {"kind": RESULT_KIND, "schema_version": SCHEMA_VERSION, "policy": policy_rec, "settings": settings,
                  "provenance": provenance(), "created": now, "updated": now, "episodes": [],
                  "summary": summarize([])}
    done = {(e["task"], e["seed"]) for e in result["episodes"]}
    seeds = [EVAL_SEED_START + seed + i for i in range(episodes)]
    from tqdm import tqdm

    total = sum((t, s) not in done for t in tasks for s in seeds)
    bar = tqdm(total=total, desc="eval", unit="episode", disable=not progress)
    try:
        for task in tasks:
            todo = [(i, s) for i, s in enumerate(seeds) if (task, s) not in done]
            if not todo:
                continue
            runner = _TaskRunner(task, policy, depth_noise, video, reconfigure_each_episode)
            try:
                for i, s in todo:
                    rec = runner.run_episode(i, s)
                    result["episodes"].append(rec)
                    result["summary"] = summarize(result["episodes"])
                    result["updated"] = _now()
                    write_json_atomic(out_json, result)
                    bar.update(1)
                    bar.set_postfix(task=task, success=rec["success"])
            finally:
                runner.close()
    finally:
        bar.close()
    if not out_json.exists():  # everything was already done and nothing rewritten: still leave the file
        write_json_atomic(out_json, result)
    return result
