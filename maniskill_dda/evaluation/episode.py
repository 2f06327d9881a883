"""The single-instruction episode runner: one task's env, executors and policy; one episode per seed.

This is the runner of the RLBench-mirror tasks (an episode is one instruction, up to the
task's ``max_keyposes`` predictions); :mod:`maniskill_dda.evaluation.runner` asks
:data:`EPISODE_RUNNERS` for the runner of a task's ``episode_kind``.

For a task that declares named objects (``declare_objects()``), every step also records what
its prediction went to: the nearest named object, the referent, the grasp (the fields of
:mod:`maniskill_dda.evaluation.taxonomy`), from privileged state that the policy never sees; and
every episode this runner plays records its ``failure_class`` (``taxonomy.classify``; None on a
success). The chained runner (:mod:`maniskill_dda.evaluation.chain_episode`) records both, the class
from the failed subtask's steps.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from maniskill_dda.actions import Keypose, Trajectory
from maniskill_dda.control.keypose_executor import ExecutionOutcome, KeyposeExecutor
from maniskill_dda.control.trajectory_executor import TrajectoryExecutor
from maniskill_dda.evaluation.statistics import zero_timings
from maniskill_dda.evaluation.taxonomy import action_target, classify, measure_action, measure_prediction
from maniskill_dda.evaluation.video import VideoRecorder
from maniskill_dda.observation import CameraView, PosedObservation, ProprioHistory
from maniskill_dda.policies.base import Policy
from maniskill_dda.tasks import get_task


class _StepClock(gym.Wrapper):
    """Times `env.step` (physics) and hands each step to the video recorder (timed apart)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.physics_s = 0.0
        self.recorder: VideoRecorder | None = None

    def step(self, action):
        t0 = time.perf_counter()
        out = self.env.step(action)
        self.physics_s += time.perf_counter() - t0
        if self.recorder is not None:
            self.recorder.on_step()
        return out


def render_observation(base, proprio: np.ndarray, with_cameras: bool) -> PosedObservation:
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


class TaskRunner:
    """One task's env, executors and policy binding; runs episodes."""

    def __init__(self, task: str, policy: Policy, depth_noise: float, video_dir: Path | None,
                 reconfigure: bool, env_kwargs: dict[str, Any] | None = None) -> None:
        from maniskill_dda.data.collect import make_env

        cfg = policy.config
        self.task, self.policy, self.depth_noise, self.video_dir = task, policy, depth_noise, video_dir
        self.reconfigure = reconfigure
        # A policy that reads no cameras (the oracle) gets the task's first one, whatever its config names.
        cameras = tuple(cfg.cameras) if policy.needs_cameras else tuple(get_task(task).available_cameras[:1])
        # Success is tested after each keypose (`base.evaluate()`), so the per-step test is skipped.
        env_kwargs = {"success_every_step": False, "reward_mode": "none", **(env_kwargs or {})}
        self.env = _StepClock(make_env(task, cameras, cfg.image_size, **env_kwargs))
        self.base = self.env.unwrapped
        self.keypose_executor = KeyposeExecutor(self.env)
        self.trajectory_executor = TrajectoryExecutor(self.env, keypose_executor=self.keypose_executor)
        self.with_cameras = policy.needs_cameras
        self.needs_env = policy.needs_env

    def close(self) -> None:
        """Close the task's env."""
        self.env.close()

    def execute(self, action: Keypose | Trajectory) -> tuple[str, ExecutionOutcome]:
        """Run one predicted action through its executor; returns ("keypose" | "trajectory", outcome)."""
        if isinstance(action, Keypose):
            return "keypose", self.keypose_executor.execute(action)
        if isinstance(action, Trajectory):
            return "trajectory", self.trajectory_executor.execute(action)
        raise TypeError(f"policy.act returned {type(action).__name__}; expected Keypose, Trajectory or None")

    def begin_episode(self, seed: int, variation: int | None = None) -> tuple[ProprioHistory, np.random.Generator]:
        """Reset the env and policy for an episode with `seed` (and `variation`, else the seed's own); returns
        the proprio history and the episode's noise RNG. Also seeds torch, so that an episode's outcome does
        not depend on the ones run before it (a diffusion policy draws its noise from torch's global RNG)."""
        env, base, policy = self.env, self.base, self.policy
        options = {"reconfigure": True} if self.reconfigure else {}
        if variation is not None:
            options["variation"] = variation
        env.reset(seed=seed, options=options)
        self.keypose_executor.reset()
        policy.reset()
        if self.needs_env:
            policy.attach_env(env, self.keypose_executor)
        history = ProprioHistory(policy.config.nhist)
        history.push(base.proprio_state())
        torch.manual_seed(seed)
        return history, np.random.default_rng(seed)

    def start_video(self, name: str, instruction: str) -> VideoRecorder | None:
        """The episode's video recorder (None without a video folder), hooked to the env's steps."""
        if self.video_dir is None:
            return None
        recorder = VideoRecorder(self.base, self.video_dir / f"{name}.mp4", instruction)
        self.env.recorder = recorder
        return recorder

    def predict_and_execute(self, k: int, history: ProprioHistory, rng: np.random.Generator, timings: dict,
                            rec: dict, recorder: VideoRecorder | None) -> ExecutionOutcome | None:
        """Prediction `k`: render, add depth noise, check, `act`, execute; appends the step (and any failure)
        to `rec` and the time to `timings`. Returns the execution outcome, or None when the policy stops."""
        env, base = self.env, self.base
        t0 = time.perf_counter()
        obs = render_observation(base, history.array(), self.with_cameras)
        obs = add_depth_noise(obs, self.depth_noise, rng)
        obs.validate()
        timings["render_s"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        with torch.no_grad():
            action = self.policy.act(obs)
        timings["inference_s"] += time.perf_counter() - t0
        if action is None:
            return None
        scene, objects, was_open = None, None, self.keypose_executor.gripper_command > 0
        if isinstance(action, (Keypose, Trajectory)):
            objects = base.declare_objects()
        if objects is not None:  # privileged state, for the record only
            held = None if was_open else base.grasped(objects)
            tcp = np.concatenate(base.pose_of(base.agent.tcp))
            scene = measure_prediction(objects, action_target(action), tcp, held)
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
        if scene is not None:
            now_open = self.keypose_executor.gripper_command > 0
            rec["steps"][-1].update(scene, **measure_action(was_open, now_open,
                                                            None if now_open else base.grasped(objects)))
        if outcome.failure is not None:
            rec["failures"].append({"prediction": k, "reason": outcome.failure, "detail": outcome.detail})
        history.push(base.proprio_state())
        return outcome

    def finish_episode(self, rec: dict, recorder: VideoRecorder | None, timings: dict, t_start: float) -> dict:
        """Close the video (a broken one never loses the result) and put the timings on the record."""
        if recorder is not None:
            try:
                rec["video"] = recorder.finish(rec["success"], _episode_reason(rec))
            except Exception as e:
                rec["error"] = rec["error"] or f"video: {type(e).__name__}: {e}"
            timings["video_s"] = recorder.seconds
        timings["total_s"] = time.perf_counter() - t_start
        rec["timings"] = {k: round(v, 5) for k, v in timings.items()}
        return rec

    def run_episode(self, index: int, seed: int) -> dict:
        """Play episode `index` with `seed` to success, the keypose budget or a stop; returns its record."""
        t_start = time.perf_counter()
        timings = zero_timings()
        base = self.base
        rec: dict[str, Any] = {"task": self.task, "episode": index, "seed": seed, "variation": None,
                               "instruction": None, "success": False, "num_predictions": 0, "failures": [],
                               "steps": [], "error": None, "ended_by": "max_keyposes", "video": None}
        recorder = None
        k = 0
        try:
            t0 = time.perf_counter()
            history, rng = self.begin_episode(seed)
            timings["reset_s"] = time.perf_counter() - t0
            rec["variation"], rec["instruction"] = int(base.variation), str(base.instruction)
            recorder = self.start_video(f"{self.task}_seed{seed}", base.instruction)
            for k in range(base.max_keyposes):
                if self.predict_and_execute(k, history, rng, timings, rec, recorder) is None:
                    rec["ended_by"] = "policy_done"
                    break
                if bool(base.evaluate()["success"][0]):
                    rec["success"], rec["ended_by"] = True, "success"
                    break
        except Exception as e:  # one episode's crash is recorded; the run goes on
            rec["error"] = f"{type(e).__name__}: {e}"
            rec["ended_by"] = "exception"
            rec["failures"].append({"prediction": k, "reason": "exception", "detail": rec["error"]})
        finally:
            self.env.recorder = None
        rec["failure_class"] = None if rec["success"] else classify(rec)
        return self.finish_episode(rec, recorder, timings, t_start)


def _episode_reason(rec: dict) -> str:
    if rec["success"]:
        return "success"
    if rec["error"]:
        return rec["error"]
    if rec["ended_by"] == "policy_done":
        return "policy stopped without solving the task"
    if "chain" in rec:
        return f"chain ended after {rec['chain']['completed']} of {len(rec['chain']['subtasks'])} subtasks"
    last = rec["failures"][-1]["reason"] if rec["failures"] else "task not solved"
    return f"{last} after {rec['num_predictions']} predictions"


#: the episode runner of each task ``episode_kind`` (the chained runner adds itself: `chain_episode.py`)
EPISODE_RUNNERS: dict[str, type] = {"single_instruction": TaskRunner}
