"""Keypose planning cost: ms per keypose the planner reaches, and per keypose it cannot reach.

    .venv/bin/python benchmarks/planning_speed.py [--task RLB-OpenDrawer-v1] [--targets 12]

A poor policy mostly predicts poses the arm cannot take, and each of those costs the full
chain of planners (joint line, screw, RRT) before it is given up; that is most of an
evaluation episode's time for such a policy. This draws random TCP poses over the table
(position in the workspace box, any orientation) and times `KeyposeExecutor.move_to` on
them from one start, split by outcome. It runs each pose twice, once with the goal IK shared
between the planners of a move (as the executor does) and once solved by each planner, and
prints both with their ratio: the outcomes must be the same. Prints figures; not a test.
"""

from __future__ import annotations

import time

import gymnasium as gym
import maniskill_dda.tasks  # noqa: F401  (registers the tasks)
import numpy as np
import tyro

from maniskill_dda.control import KeyposeExecutor
from maniskill_dda.geometry import axis_angle_to_quat


def _targets(n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.RandomState(seed)
    out = []
    for _ in range(n):
        p = np.array([rng.uniform(-0.2, 0.3), rng.uniform(-0.4, 0.4), rng.uniform(0.0, 0.5)])
        axis = rng.normal(size=3)
        out.append(np.concatenate([p, axis_angle_to_quat(axis / np.linalg.norm(axis), rng.uniform(0, np.pi))]))
    return out


def main(task: str = "RLB-OpenDrawer-v1", targets: int = 12) -> None:
    """Time `move_to` on --targets random poses from one start of --task, both ways, and print the table.

    Args:
        task: the task whose scene and start the moves use.
        targets: random TCP poses to move to (seeded).
    """
    env = gym.make(task, obs_mode="state_dict", render_every_step=False)
    ex = KeyposeExecutor(env)
    shared_solve = ex.solve_ik

    def unshared(target):  # every planner solves the goal's IK itself
        return ex.ik.solve(target, ex.qpos())

    rows = {"shared": {}, "per planner": {}}
    for i, target in enumerate(_targets(targets)):
        outcomes = []
        for mode in ("shared", "per planner"):
            env.reset(seed=0)
            ex.reset()
            ex.solve_ik = shared_solve if mode == "shared" else unshared
            t0 = time.perf_counter()
            out = ex.move_to(target)
            ms = 1000 * (time.perf_counter() - t0)
            kind = "reached" if out.failure is None else out.failure
            rows[mode].setdefault(kind, []).append(ms)
            outcomes.append((out.failure, out.detail))
        if outcomes[0] != outcomes[1]:
            raise SystemExit(f"target {i}: the outcome differs: {outcomes}")
    print(f"{task}, {targets} random poses, same outcome both ways")
    print("| outcome | poses | ms, goal IK shared | ms, per planner | ratio |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for kind in sorted(rows["shared"]):
        a, b = np.mean(rows["shared"][kind]), np.mean(rows["per planner"][kind])
        print(f"| {kind} | {len(rows['shared'][kind])} | {a:.0f} | {b:.0f} | {b / a:.2f} |")


if __name__ == "__main__":
    tyro.cli(main, description=__doc__)
