"""`mdda check-task`: the generic conformance checks that every registered task must pass.

The checks hold for any task registered with ``@register_task``, in this repository or in
another package (an entry point of the group ``maniskill_dda.tasks``, or ``mdda --import``):

- ``docstring``: the class documents itself in ManiSkill's sections (Task Description,
  Randomizations, Success Conditions);
- ``reset``: a reset is deterministic (the same seed gives the same simulator state, variation,
  instruction and images; another seed gives another scene);
- ``randomised``: with the variation and the paraphrase pinned, other seeds still give other scenes;
- ``unsolved``: no reset is already a success;
- ``variations``: every variation has distinct paraphrases, the reset options ``variation`` and
  ``template`` pin them without touching the rest of the scene, and an out-of-range variation is
  a clear error;
- ``expert``: the scripted expert solves the task on N seeds at least at a given rate, within the
  task's keypose budget;
- ``wrong-outcome``: the module-level ``wrong_outcome(env)`` of the task's module sets up a
  plausible but wrong final state, which must not count as a success;
- ``cameras``: every camera's posed observation is consistent: each pixel's world xyz reprojects
  through its intrinsics and extrinsics onto that pixel at its depth, and what one camera sees is
  not seen through by another;
- ``replay``: a demo collected by `mdda collect` replays to success in ManiSkill's own replay tool
  (``python -m mani_skill.trajectory.replay_trajectory``).

Each ``check_*`` function returns a :class:`CheckResult` (one PASS/FAIL line with its figure);
:func:`check_task` runs them all on one task, and the generic task tests call the same functions.
"""

from __future__ import annotations

import importlib
import os
import re
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import tyro

if TYPE_CHECKING:
    import gymnasium as gym

    from maniskill_dda.control import KeyposeExecutor

__all__ = ["CheckResult", "TaskReport", "CHECKS", "DOC_SECTIONS", "make_check_env", "check_docstring",
           "check_reset", "check_randomised", "check_unsolved_at_reset", "check_variations", "check_expert",
           "check_wrong_outcome", "check_cameras", "replay_with_maniskill", "check_replay", "check_task",
           "check_task_cli"]

#: the checks of `check_task`, in the order they run
CHECKS: tuple[str, ...] = ("docstring", "reset", "randomised", "unsolved", "variations", "expert", "wrong-outcome",
                           "cameras", "replay")
#: the sections of ManiSkill's task docstrings that every task class must have
DOC_SECTIONS: tuple[str, ...] = ("**Task Description:**", "**Randomizations:**", "**Success Conditions:**")
#: points of one camera that must fall inside another's image before the see-through test of the pair counts
MIN_SHARED_PIXELS = 100
#: a point one camera sees counts as seen through by another where that one's depth is this much farther (m)
SEE_THROUGH_MARGIN = 0.02
#: ... everywhere in a window of this many pixels around where the point falls: a thin part (a bar, a finger)
#: or an edge that falls between the other camera's pixels is no sign of a wrong camera
SEE_THROUGH_WINDOW = 3


@dataclass(frozen=True)
class CheckResult:
    """The outcome of one conformance check: passed or not, the measured figure, and what went wrong."""

    name: str
    passed: bool
    figure: str
    detail: str = ""

    def line(self) -> str:
        """One line: ``PASS name  figure`` (with what failed, for a failure)."""
        text = f"{'PASS' if self.passed else 'FAIL'}  {self.name:<14} {self.figure}"
        return text + (f": {self.detail}" if self.detail else "")


@dataclass
class TaskReport:
    """Every check's result for one task; the task conforms when all of them passed."""

    task: str
    checks: list[CheckResult] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def passed(self) -> bool:
        """Whether every check passed."""
        return all(c.passed for c in self.checks)

    @property
    def failed(self) -> list[str]:
        """The names of the checks that failed."""
        return [c.name for c in self.checks if not c.passed]

    def to_dict(self) -> dict[str, Any]:
        """The report as plain data (for JSON)."""
        return {"task": self.task, "passed": self.passed, "seconds": self.seconds,
                "checks": [asdict(c) for c in self.checks]}


def _result(name: str, problems: list[str], figure: str) -> CheckResult:
    return CheckResult(name, not problems, figure, "; ".join(problems[:5]) + (" ..." if len(problems) > 5 else ""))


def _scene_state(env: gym.Env) -> np.ndarray:
    return env.unwrapped.get_state().cpu().numpy()


def make_check_env(task: str, cameras: Sequence[str] | None = None, image_size: int | None = 64,
                   **env_kwargs: Any) -> tuple[gym.Env, KeyposeExecutor]:
    """(env, keypose executor) of `task` set up as collection and evaluation make them: cameras render only
    on request, success is tested only when asked. `cameras` default to every camera the task has;
    `image_size` None keeps the task's own resolution."""
    import gymnasium as gym

    from maniskill_dda.control import KeyposeExecutor
    from maniskill_dda.heap import freeze_heap
    from maniskill_dda.tasks import get_task

    cls = get_task(task)
    freeze_heap()
    kwargs: dict[str, Any] = dict(obs_mode="rgb+depth+segmentation", render_every_step=False,
                                  success_every_step=False, reward_mode="none",
                                  cameras=tuple(cameras) if cameras is not None else tuple(cls.available_cameras))
    if image_size is not None:
        kwargs["image_size"] = int(image_size)
    env = gym.make(task, **{**kwargs, **env_kwargs})
    return env, KeyposeExecutor(env)


# ------------------------------------------------------------------------------------------------ the checks
def check_docstring(cls: type) -> CheckResult:
    """The task class's docstring has every section of :data:`DOC_SECTIONS`."""
    doc = cls.__doc__ or ""
    missing = [s.strip("*:") for s in DOC_SECTIONS if s not in doc]
    return _result("docstring", [f"{cls.__name__}'s docstring lacks the section(s) {missing}"] if missing else [],
                   f"{len(DOC_SECTIONS) - len(missing)}/{len(DOC_SECTIONS)} sections")


def _images(env: gym.Env) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    obs = env.unwrapped.posed_observation()
    return {name: (view.rgb, view.depth) for name, view in obs.cameras.items()}


def check_reset(env: gym.Env, seed: int = 0, other_seed: int | None = None, images: bool = True) -> CheckResult:
    """Reset with `seed` twice: the same simulator state, variation, instruction and (with `images`) the same
    rendered images; reset with `other_seed` (default seed + 1): another scene."""
    base = env.unwrapped
    other_seed = seed + 1 if other_seed is None else other_seed
    env.reset(seed=seed)
    first = (_scene_state(env), base.variation, base.instruction, _images(env) if images else {})
    env.reset(seed=other_seed)
    other = _scene_state(env)
    env.reset(seed=seed)
    again = (_scene_state(env), base.variation, base.instruction, _images(env) if images else {})
    problems = []
    if first[0].shape != again[0].shape or not np.allclose(first[0], again[0]):
        problems.append(f"seed {seed} gave two different simulator states")
    if first[1:3] != again[1:3]:
        problems.append(f"seed {seed} gave variation/instruction {first[1:3]} then {again[1:3]}")
    differ = [c for c in first[3] if not all(np.array_equal(a, b) for a, b in zip(first[3][c], again[3][c],
                                                                               strict=True))]
    if differ:
        problems.append(f"seed {seed} rendered other images in camera(s) {differ}")
    if first[0].shape == other.shape and np.allclose(first[0], other):
        problems.append(f"seeds {seed} and {other_seed} gave the same scene")
    what = f"state ({first[0].size} values)" + (f" and {len(first[3])} camera images" if images else "")
    return _result("reset", problems, f"seed {seed} twice: same {what}; seed {other_seed}: another scene")


def check_randomised(env: gym.Env, seeds: Iterable[int] = (0, 1, 2)) -> CheckResult:
    """With variation 0 and paraphrase 0 pinned, each seed of `seeds` gives a scene unlike the previous one's."""
    seeds = list(seeds)
    states = []
    for seed in seeds:
        env.reset(seed=seed, options={"variation": 0, "template": 0})
        states.append(_scene_state(env))
    same = [i for i in range(1, len(seeds)) if np.allclose(states[i - 1], states[i])]
    problems = [f"seeds {seeds[i - 1]} and {seeds[i]} gave the same scene with variation 0 pinned" for i in same]
    return _result("randomised", problems, f"{len(seeds) - 1 - len(same)}/{len(seeds) - 1} seeds after the first "
                                           "give another scene with the variation pinned")


def check_unsolved_at_reset(env: gym.Env, seeds: Iterable[int] = range(5)) -> CheckResult:
    """No reset of `seeds` is already a success."""
    seeds = list(seeds)
    solved = []
    for seed in seeds:
        env.reset(seed=seed)
        if bool(env.unwrapped.evaluate()["success"][0]):
            solved.append(seed)
    return _result("unsolved", [f"seed {s} is a success at reset" for s in solved],
                   f"{len(solved)}/{len(seeds)} resets already a success")


_OUT_OF_RANGE = re.compile(r"variation .* out of range .*\[0, ")


def check_variations(env: gym.Env, seed: int = 5) -> CheckResult:
    """Every variation has at least two distinct paraphrases; the reset options pin the variation and the
    paraphrase, and pinning the variation a seed draws anyway leaves its scene unchanged; a variation out of
    range is a ValueError naming the valid range."""
    base = env.unwrapped
    cls = type(base)
    n = int(cls.num_variations)
    problems = []
    counts = []
    for v in range(n):
        templates = cls.instructions(v)
        counts.append(len(templates))
        if len(templates) < 2 or len(set(templates)) != len(templates):
            problems.append(f"variation {v} needs at least two distinct paraphrases, has {templates}")
    last = n - 1
    if counts and counts[last] >= 2:
        env.reset(seed=0, options={"variation": last, "template": 1})
        if base.variation != last or base.instruction != cls.instructions(last)[1]:
            problems.append(f"options variation={last}, template=1 gave variation {base.variation}, "
                            f"instruction '{base.instruction}'")
    env.reset(seed=seed)
    drawn, free = base.variation, _scene_state(env)
    env.reset(seed=seed, options={"variation": drawn})
    if not np.allclose(_scene_state(env), free):
        problems.append(f"pinning seed {seed}'s own variation {drawn} changed its scene")
    for bad in (n, -1):
        try:
            env.reset(seed=0, options={"variation": bad})
            problems.append(f"variation {bad} was accepted; the valid range is [0, {last}]")
        except ValueError as e:
            if not _OUT_OF_RANGE.search(str(e)):
                problems.append(f"variation {bad}: the error '{e}' does not name the valid range")
    env.reset(seed=0)
    fewest = min(counts) if counts else 0
    return _result("variations", problems, f"{n} variations, at least {fewest} paraphrases each; options pin them")


def check_expert(env: gym.Env, executor: KeyposeExecutor, seeds: Iterable[int], min_rate: float = 0.8) -> CheckResult:
    """The scripted expert (`expert_keyposes`, through the keypose executor) solves at least `min_rate` of the
    episodes of `seeds`, each within the task's keypose budget."""
    from maniskill_dda.data.expert import run_expert

    seeds = list(seeds)
    max_keyposes = env.unwrapped.max_keyposes
    unsolved, malformed, seconds, keyposes = [], [], [], []
    for seed in seeds:
        env.reset(seed=seed)
        run = run_expert(env, executor)
        seconds.append(run.seconds)
        if not run.success:
            unsolved.append(f"seed {seed}: {run.failure}")
            continue
        keyposes.append(len(run.keyposes))
        if not 1 <= len(run.keyposes) <= max_keyposes or run.keypose_steps != sorted(run.keypose_steps):
            malformed.append(f"seed {seed}: {len(run.keyposes)} keyposes at steps {run.keypose_steps} "
                             f"(1 to {max_keyposes}, in order)")
    solved = len(seeds) - len(unsolved)
    rate = solved / len(seeds) if seeds else 0.0
    figure = (f"{solved}/{len(seeds)} seeds ({100 * rate:.0f}%, needs {100 * min_rate:.0f}%), "
              f"{np.mean(seconds) if seconds else 0.0:.1f} s per episode, "
              f"up to {max(keyposes) if keyposes else 0} keyposes")
    problems = malformed + unsolved if seeds else ["no seeds"]
    passed = bool(seeds) and rate >= min_rate and not malformed
    # a pass below 100% still names the seeds that failed
    return CheckResult("expert", passed, figure, "; ".join(problems[:5]) + (" ..." if len(problems) > 5 else ""))


def check_wrong_outcome(env: gym.Env, seeds: Iterable[int] = range(3)) -> CheckResult:
    """The task module's ``wrong_outcome(env)`` (a plausible but wrong final state) is no success on any of
    `seeds`."""
    cls = type(env.unwrapped)
    module = importlib.import_module(cls.__module__)
    wrong_outcome: Callable[[Any], None] | None = getattr(module, "wrong_outcome", None)
    if wrong_outcome is None:
        return CheckResult("wrong-outcome", False, "no wrong_outcome(env)",
                           f"{module.__name__} defines no module-level wrong_outcome(env): add one that sets up a "
                           "plausible but wrong final state (wrong colour, wrong drawer)")
    seeds = list(seeds)
    counted = []
    for seed in seeds:
        env.reset(seed=seed)
        wrong_outcome(env)
        if bool(env.unwrapped.evaluate()["success"][0]):
            counted.append(seed)
    return _result("wrong-outcome", [f"seed {s}: a wrong outcome counted as success" for s in counted],
                   f"{len(counted)}/{len(seeds)} wrong outcomes counted as success")


def _camera_problems(name: str, view, size: tuple[int, int] | None) -> tuple[list[str], float]:
    """Problems of one camera view and its worst reprojection error in pixels."""
    problems = []
    h, w = view.depth.shape
    if view.rgb.shape != (h, w, 3) or view.rgb.dtype != np.uint8 or view.xyz.shape != (h, w, 3):
        problems.append(f"{name}: rgb {view.rgb.shape} {view.rgb.dtype} and xyz {view.xyz.shape} do not match "
                        f"the depth map {(h, w)}")
        return problems, float("inf")
    if size is not None and (h, w) != size:
        problems.append(f"{name}: {w}x{h} pixels, asked for {size[1]}x{size[0]}")
    k = view.intrinsic.astype(np.float64)
    if not (k[0, 0] > 0 and k[1, 1] > 0 and 0 < k[0, 2] < w and 0 < k[1, 2] < h
            and np.allclose(k[2], [0, 0, 1]) and abs(k[1, 0]) < 1e-9):
        problems.append(f"{name}: intrinsics {k.round(3).tolist()} are not a pinhole camera for {w}x{h} pixels")
    pose = view.cam2world.astype(np.float64)
    rot = pose[:3, :3]
    if not (np.allclose(rot.T @ rot, np.eye(3), atol=1e-4) and np.linalg.det(rot) > 0
            and np.allclose(pose[3], [0, 0, 0, 1])):
        problems.append(f"{name}: cam2world is not a rigid transform")
    valid = view.depth > 0
    if valid.mean() < 0.05:
        problems.append(f"{name}: only {100 * valid.mean():.1f}% of its pixels see anything")
    if problems or not valid.any():
        return problems, float("inf")
    world2cam = np.linalg.inv(pose)
    cam = view.xyz[valid].astype(np.float64) @ world2cam[:3, :3].T + world2cam[:3, 3]
    v, u = np.nonzero(valid)
    z = cam[:, 2]
    u_hat = k[0, 0] * cam[:, 0] / z + k[0, 2] - 0.5  # the xyz of a pixel comes from its centre
    v_hat = k[1, 1] * cam[:, 1] / z + k[1, 2] - 0.5
    error = float(np.max(np.hypot(u_hat - u, v_hat - v)))
    depth_error = float(np.max(np.abs(z - view.depth[valid])))
    if error > 0.05:
        problems.append(f"{name}: a pixel's xyz reprojects {error:.3f} px from the pixel")
    if depth_error > 1e-3:
        problems.append(f"{name}: a pixel's xyz lies {1000 * depth_error:.1f} mm off its depth")
    return problems, error


def _see_through(a, b) -> tuple[float, int]:
    """Of camera view `a`'s points inside view `b`'s image: the fraction where `b` sees farther than the point
    (through a surface `a` sees) all around where it falls, and how many there are."""
    from scipy.ndimage import minimum_filter

    pts = a.xyz[a.depth > 0].astype(np.float64)
    world2cam = np.linalg.inv(b.cam2world.astype(np.float64))
    cam = pts @ world2cam[:3, :3].T + world2cam[:3, 3]
    z = cam[:, 2]
    k = b.intrinsic.astype(np.float64)
    ahead = z > 0.02
    zs = np.where(ahead, z, 1.0)
    u, v = k[0, 0] * cam[:, 0] / zs + k[0, 2], k[1, 1] * cam[:, 1] / zs + k[1, 2]
    h, w = b.depth.shape
    inside = ahead & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    if not inside.any():
        return 0.0, 0
    nearest = minimum_filter(np.where(b.depth > 0, b.depth, np.inf), size=SEE_THROUGH_WINDOW, mode="nearest")
    seen = nearest[np.floor(v[inside]).astype(int), np.floor(u[inside]).astype(int)]
    through = seen > z[inside] + SEE_THROUGH_MARGIN
    return float(through.mean()), int(inside.sum())


def check_cameras(env: gym.Env, seed: int = 0, max_see_through: float = 0.05) -> CheckResult:
    """Every camera's posed observation is consistent after a reset with `seed`: rgb, xyz and depth of one
    size, a pinhole intrinsic and a rigid extrinsic, each pixel's xyz reprojecting onto that pixel at its depth;
    across cameras, at most `max_see_through` of the points one camera sees lie where another sees farther
    (a wrong pose or intrinsic moves them off the surfaces); proprioception with a unit wxyz quaternion and the
    episode's instruction."""
    base = env.unwrapped
    env.reset(seed=seed)
    obs = base.posed_observation()
    problems = []
    try:
        obs.validate()
    except ValueError as e:
        problems.append(str(e))
    size = getattr(base, "image_size", None)
    size = (int(size), int(size)) if isinstance(size, (int, np.integer)) else None
    worst = 0.0
    for name, view in obs.cameras.items():
        found, error = _camera_problems(name, view, size)
        problems += found
        worst = max(worst, error)
    missing = [c for c in base.cameras if c not in obs.cameras]
    if missing:
        problems.append(f"camera(s) {missing} are missing from the observation")
    through, pairs = 0.0, 0
    for a, va in obs.cameras.items():
        for b, vb in obs.cameras.items():
            if a == b:
                continue
            fraction, shared = _see_through(va, vb)
            if shared < MIN_SHARED_PIXELS:
                continue
            pairs += 1
            through = max(through, fraction)
            if fraction > max_see_through:
                problems.append(f"{b} sees through {100 * fraction:.0f}% of what {a} sees (at most "
                                f"{100 * max_see_through:.0f}%): a camera pose or intrinsic is off")
    proprio = obs.proprio
    if proprio.ndim != 2 or proprio.shape[1] != 8:
        problems.append(f"proprio has shape {proprio.shape}, not (history, 8)")
    elif abs(float(np.linalg.norm(proprio[-1, 3:7])) - 1.0) > 1e-3 or not 0.0 <= proprio[-1, 7] <= 1.0:
        problems.append(f"proprio {proprio[-1].round(3).tolist()}: the quaternion is not unit or the openness "
                        "is outside [0, 1]")
    if not obs.instruction or obs.instruction != base.instruction:
        problems.append(f"the observation's instruction '{obs.instruction}' is not the episode's "
                        f"'{base.instruction}'")
    shape = "x".join(map(str, next(iter(obs.cameras.values())).depth.shape[::-1])) if obs.cameras else "-"
    cross = (f"cross-view see-through at most {100 * through:.1f}% over {pairs} pairs" if pairs
             else "one camera, no cross-view test")
    return _result("cameras", problems, f"{len(obs.cameras)} camera(s) {shape}: reprojection error at most "
                                        f"{worst:.3f} px, {cross}")


_REPLAYED = re.compile(r"Replayed (\d+) episodes, (\d+)/(\d+)")


def replay_with_maniskill(traj_path: str | os.PathLike, cwd: str | os.PathLike | None = None,
                          timeout: float = 600) -> tuple[int, int, str]:
    """Replay a trajectory file with ManiSkill's own tool in a fresh process; (succeeded, replayed, output).

    The tool makes the env from the id stored in the file (``maniskill_dda:TASK``), so the
    package, and the plugins it loads, must import by themselves; ``cwd`` (default: a temporary
    folder) keeps the working directory from helping. A ValueError when the tool fails or
    prints no count.
    """
    with tempfile.TemporaryDirectory(prefix="mdda-replay-") as tmp:
        proc = subprocess.run([sys.executable, "-m", "mani_skill.trajectory.replay_trajectory", "--traj-path",
                               str(Path(traj_path).resolve()), "--no-save-traj"],
                              cwd=cwd or tmp, capture_output=True, text=True, timeout=timeout)
    output = proc.stdout + proc.stderr
    m = _REPLAYED.search(output)
    if proc.returncode != 0 or m is None:
        last = next((line for line in reversed(output.strip().splitlines()) if line.strip()), "no output")
        raise ValueError(f"ManiSkill's replay tool failed on {traj_path} (exit {proc.returncode}): {last}")
    return int(m.group(2)), int(m.group(3)), output


def check_replay(task: str, seed: int = 0, camera: str | None = None, image_size: int = 32,
                 out: str | os.PathLike | None = None) -> CheckResult:
    """Collect one demo of `task` (`mdda collect`'s own collection, from `seed` on) and replay it to success with
    ManiSkill's replay tool. The demo goes to a temporary folder, or to `out` (kept)."""
    from maniskill_dda.data.collect import CollectRequest, collect_task
    from maniskill_dda.tasks import get_task

    camera = camera or get_task(task).available_cameras[0]
    with tempfile.TemporaryDirectory(prefix="mdda-check-") as tmp:
        folder = Path(out) if out is not None else Path(tmp)
        start = time.perf_counter()
        try:
            summary = collect_task(CollectRequest(task=task, episodes=1, seed=seed, cameras=(camera,),
                                                  image_size=image_size), folder, progress=False)
        except Exception as e:  # noqa: BLE001  (a collection that raises is this check's failure)
            return CheckResult("replay", False, "no demo", f"collecting one demo raised {type(e).__name__}: {e}")
        if not summary["complete"]:
            return CheckResult("replay", False, f"no demo in {summary['attempted']} attempts",
                               "the expert solved none of the seeds tried; see the expert check")
        try:
            succeeded, replayed, _ = replay_with_maniskill(folder / task / "trajectory.h5")
        except (ValueError, subprocess.TimeoutExpired) as e:
            return CheckResult("replay", False, "replay failed", str(e))
    figure = (f"{succeeded}/{replayed} demo(s) replayed to success by mani_skill.trajectory.replay_trajectory "
              f"({time.perf_counter() - start:.0f} s with the collection)")
    passed = replayed >= 1 and succeeded == replayed
    return CheckResult("replay", passed, figure, "" if passed else "the replayed actions do not solve the task "
                       "again: the episode depends on something its seed and reset options do not fix")


# ------------------------------------------------------------------------------------------------ one task
def check_task(task: str, seeds: int = 5, min_success: float | None = None, seed: int = 0, image_size: int = 64,
               replay: bool = True, on_result: Callable[[CheckResult], None] | None = None) -> TaskReport:
    """Run every check of :data:`CHECKS` on `task`; the report holds one result per check.

    The expert runs on `seeds` episode seeds from `seed` on and must solve at least `min_success` of them
    (default: the task's ``expert_success_floor``, 0.9 unless the task states its own); every camera the task
    has renders at `image_size`. `replay` False skips collecting and replaying a demo (the slowest check).
    `on_result` is called with each result as it comes. A check that raises fails with the error, and the
    others still run. A task id that is not registered is a ValueError listing the known ones.
    """
    from maniskill_dda.seeds import check_demo_seeds
    from maniskill_dda.tasks import get_task

    cls = get_task(task)
    if min_success is None:
        min_success = float(getattr(cls, "expert_success_floor", 0.9))
    if seeds < 1:
        raise ValueError(f"--seeds must be at least 1, got {seeds}")
    if not 0.0 <= min_success <= 1.0:
        raise ValueError(f"--min-success is a rate in [0, 1], got {min_success}")
    if image_size < 16:
        raise ValueError(f"--image-size must be at least 16, got {image_size}")
    check_demo_seeds(seed, max(seeds, 12))
    report = TaskReport(task)
    start = time.perf_counter()

    def add(name: str, check: Callable[[], CheckResult]) -> None:
        try:
            result = check()
        except Exception as e:  # noqa: BLE001  (a check that raises is that check's failure; the others go on)
            result = CheckResult(name, False, "raised", f"{type(e).__name__}: {' '.join(str(e).split())}")
        report.checks.append(result)
        if on_result is not None:
            on_result(result)

    add("docstring", lambda: check_docstring(cls))
    env, executor = make_check_env(task, image_size=image_size)
    try:
        add("reset", lambda: check_reset(env, seed))
        add("randomised", lambda: check_randomised(env, range(seed, seed + 3)))
        add("unsolved", lambda: check_unsolved_at_reset(env, range(seed, seed + max(seeds, 3))))
        add("variations", lambda: check_variations(env, seed + 5))
        add("expert", lambda: check_expert(env, executor, range(seed, seed + seeds), min_success))
        add("wrong-outcome", lambda: check_wrong_outcome(env, range(seed, seed + min(seeds, 3))))
        add("cameras", lambda: check_cameras(env, seed))
    finally:
        env.close()
    if replay:
        add("replay", lambda: check_replay(task, seed))
    report.seconds = time.perf_counter() - start
    return report


def check_task_cli(
    task: tyro.conf.Positional[str],
    seeds: int = 5,
    min_success: float | None = None,
    seed: int = 0,
    image_size: int = 64,
    replay: bool = True,
) -> None:
    """Run the generic conformance checks on TASK, a registered task of this repository or of another package:
    a deterministic reset, randomised scenes, variations and their paraphrases, the scripted expert's success,
    the wrong outcome, the cameras' posed observations, and a demo replayed by ManiSkill's replay tool.

    Prints one PASS/FAIL line per check with its figure; exits with status 1 when a check fails.

    Args:
        task: the task id to check (see `mdda tasks`; another package's task needs its package installed, or
            `mdda --import MODULE`).
        seeds: episode seeds the scripted expert is run on (SEED, SEED + 1, ...).
        min_success: the lowest expert success rate that passes, in [0, 1] (default: the task's
            expert_success_floor, 0.9 for this repository's own experts).
        seed: the first episode seed of every check (a demo seed, below 1 000 000).
        image_size: square resolution of every camera for the camera check.
        replay: collect one demo and replay it with ManiSkill's replay tool (the slowest check).
    """
    report = check_task(task, seeds=seeds, min_success=min_success, seed=seed, image_size=image_size,
                        replay=replay, on_result=lambda r: print(r.line(), flush=True))
    passed = sum(c.passed for c in report.checks)
    verdict = "conforms" if report.passed else f"FAILED {', '.join(report.failed)}"
    print(f"{task}: {passed}/{len(report.checks)} checks passed in {report.seconds:.0f} s; {verdict}")
    if not report.passed:
        sys.exit(1)
