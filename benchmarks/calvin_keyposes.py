"""CALVIN keypose discovery against the experts: how well the motion heuristic finds their keyposes.

    .venv/bin/python benchmarks/calvin_keyposes.py --variant D --chains 10

Plays chains of 5 instructions with the scripted experts on the CALVIN play desk (as the
oracle does in the chained evaluation), records the TCP position and the gripper command of
every env step, runs `discover_keyposes_motion` on each chain's whole path (play data has no
episode boundaries per subtask), and matches the found frames with the frames where the
experts' keyposes ended. Prints precision and recall within +-3 and +-8 frames, keyposes per
chain, and the discovery time. Prints figures; not a test.
"""

from __future__ import annotations

import time
from typing import Literal

import gymnasium as gym
import maniskill_dda.tasks  # noqa: F401  (registers the tasks)
import numpy as np
import tyro

from maniskill_dda.control import KeyposeExecutor
from maniskill_dda.data.keyposes import KeyposeMatch, MotionKeyposeParams, discover_keyposes_motion, match_keyposes


class _Recorder(gym.Wrapper):
    """Keeps the TCP position and the gripper command (open when > 0) after every step."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.positions: list[np.ndarray] = []
        self.gripper: list[bool] = []

    def step(self, action):
        out = self.env.step(action)
        self.positions.append(self.env.unwrapped.tcp_position())
        self.gripper.append(bool(np.asarray(action).reshape(-1)[-1] > 0))
        return out


def main(variant: Literal["A", "B", "C", "D"] = "D", chains: int = 10, min_gap: int = 5) -> None:
    """Play --chains expert chains on the play desk of --variant and print how well discovery finds their keyposes.

    Args:
        variant: the CALVIN environment.
        chains: expert chains of 5 instructions to play (seeds 1 000 000, 1 000 001, ...).
        min_gap: `MotionKeyposeParams.min_gap`: a rest ends a keypose only this many frames after the previous one.
    """
    env = _Recorder(gym.make("CALVIN-PlayTable-v1", env_variant=variant, obs_mode="state_dict",
                             render_every_step=False))
    base, executor = env.unwrapped, KeyposeExecutor(env)
    params = MotionKeyposeParams(min_gap=min_gap)
    discover_keyposes_motion(np.zeros((3, 3)), np.ones(3, bool), params)  # imports scipy outside the timing
    totals = {3: KeyposeMatch(0, 0, 0), 8: KeyposeMatch(0, 0, 0)}
    found_n, expert_n, frames, secs = [], [], [], 0.0
    for i in range(chains):
        seed = 1_000_000 + i
        env.reset(seed=seed)
        executor.reset()
        base.kinematics, base.joint_state = executor.ik, executor.qpos
        env.positions, env.gripper = [base.tcp_position()], [True]
        ends: list[int] = []
        for name in base.sample_chain(np.random.default_rng([seed, 1])):
            base.set_subtask(name)
            for keypose in base.expert_keyposes():
                executor.execute(keypose)
                ends.append(len(env.positions) - 1)
                if bool(base.evaluate()["success"][0]):
                    break
        t0 = time.perf_counter()
        found = discover_keyposes_motion(np.stack(env.positions), np.asarray(env.gripper), params)
        secs += time.perf_counter() - t0
        for tol in totals:
            totals[tol] = totals[tol] + match_keyposes(found, ends, tol)
        found_n.append(len(found))
        expert_n.append(len(ends))
        frames.append(len(env.positions))
    env.close()
    print(f"CALVIN-PlayTable-v1 env {variant}, {chains} expert chains of 5, min_gap {min_gap}")
    print(f"frames per chain {np.mean(frames):.0f}; keyposes per chain: expert {np.mean(expert_n):.1f}, "
          f"found {np.mean(found_n):.1f}")
    for tol, m in totals.items():
        print(f"within +-{tol} frames: precision {m.precision:.2f}, recall {m.recall:.2f}")
    print(f"discovery: {1000 * secs / chains:.2f} ms per chain")


if __name__ == "__main__":
    tyro.cli(main, description=__doc__)
