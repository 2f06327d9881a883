"""The chained episode runner of the CALVIN-mirror tasks: one episode is a chain of instructions.

CALVIN's long-horizon protocol, as run here for tasks whose ``episode_kind`` is
``"calvin_chain"``:
- after the reset, the env draws the chain (``env.sample_chain(rng, length)``, from the
  episode seed and the start state: see `tasks/calvin/chains.py`), `chain_length` (5)
  subtasks long, and a paraphrase of each subtask's instruction;
- the subtasks are given one after the other without a reset: ``env.set_subtask(name,
  template)`` snapshots the state the subtask's oracle compares with and sets the
  instruction the observations carry; the policy is reset (and a `needs_env` policy
  re-attached) at each new instruction;
- a subtask gets at most the task's ``max_keyposes`` predictions and ``max_subtask_steps``
  env steps (CALVIN: 360); it succeeds as soon as its oracle holds after a prediction, and
  the next instruction follows at once; the chain ends at the first failed subtask.

The record is the single-instruction one (success = the whole chain done, the predictions
and failures of all its subtasks, each step with the named-object fields of the taxonomy: the
desk declares its blocks, fixtures and places with the current subtask's referent) plus
``chain``: the subtasks, their instructions, how many were completed, and per subtask its
predictions, env steps, how it ended and its first step's index. A failed chain's
``failure_class`` is that of its failed subtask, from that subtask's steps
(:func:`chain_failure_class`). The summary's
chain metrics (success after 1..5 subtasks, average length) are in `statistics.py`.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from maniskill_dda.evaluation.episode import EPISODE_RUNNERS, TaskRunner
from maniskill_dda.evaluation.statistics import zero_timings
from maniskill_dda.evaluation.taxonomy import classify


class ChainRunner(TaskRunner):
    """Runs chained episodes (CALVIN's protocol) on one task; see the module docstring."""

    def run_episode(self, index: int, seed: int) -> dict:
        """Play the chain of episode `index` with `seed` up to its first failed subtask; returns its record."""
        t_start = time.perf_counter()
        timings = zero_timings()
        base = self.base
        length, budget = int(base.chain_length), int(base.max_subtask_steps)
        chain: dict[str, Any] = {"subtasks": [], "instructions": [], "completed": 0, "length": length,
                                 "max_subtask_steps": budget, "results": []}
        rec: dict[str, Any] = {"task": self.task, "episode": index, "seed": seed, "variation": None,
                               "instruction": None, "success": False, "num_predictions": 0, "failures": [],
                               "steps": [], "error": None, "ended_by": "max_keyposes", "video": None,
                               "chain": chain}
        recorder = None
        k = 0
        try:
            t0 = time.perf_counter()
            history, rng = self.begin_episode(seed)
            chain_rng = np.random.default_rng([seed, 1])  # apart from the depth-noise stream
            names = base.sample_chain(chain_rng, length)
            templates = [int(chain_rng.integers(len(base.subtask_instructions(n)))) for n in names]
            chain["subtasks"] = list(names)
            chain["instructions"] = [base.subtask_instructions(n)[t] for n, t in zip(names, templates, strict=True)]
            timings["reset_s"] = time.perf_counter() - t0
            rec["instruction"] = chain["instructions"][0] if names else None
            recorder = self.start_video(f"{self.task}_seed{seed}", rec["instruction"] or "")
            for name, template in zip(names, templates, strict=True):
                base.set_subtask(name, template)
                if recorder is not None:
                    recorder.instruction = base.instruction
                self.policy.reset()
                if self.needs_env:
                    self.policy.attach_env(self.env, self.keypose_executor)
                result = {"subtask": name, "success": False, "predictions": 0, "env_steps": 0,
                          "ended_by": "max_keyposes", "first_step": len(rec["steps"])}
                chain["results"].append(result)
                while result["predictions"] < base.max_keyposes:
                    if result["env_steps"] >= budget:
                        result["ended_by"] = "step_budget"
                        break
                    outcome = self.predict_and_execute(k, history, rng, timings, rec, recorder)
                    if outcome is None:
                        result["ended_by"] = "policy_done"
                        break
                    k += 1
                    result["predictions"] += 1
                    result["env_steps"] += int(outcome.steps)
                    if bool(base.evaluate()["success"][0]):
                        result["success"], result["ended_by"] = True, "success"
                        break
                if not result["success"]:
                    rec["ended_by"] = result["ended_by"]
                    break
                chain["completed"] += 1
            rec["success"] = bool(names) and chain["completed"] == len(names)
            if rec["success"]:
                rec["ended_by"] = "success"
        except Exception as e:  # one chain's crash is recorded; the run goes on
            rec["error"] = f"{type(e).__name__}: {e}"
            rec["ended_by"] = "exception"
            rec["failures"].append({"prediction": k, "reason": "exception", "detail": rec["error"]})
            if chain["results"] and not chain["results"][-1]["success"]:
                chain["results"][-1]["ended_by"] = "exception"
        finally:
            self.env.recorder = None
        rec["failure_class"] = None if rec["success"] else chain_failure_class(rec)
        return self.finish_episode(rec, recorder, timings, t_start)


def chain_failure_class(rec: dict) -> str:
    """The failure class of a failed chain: that of its failed subtask, classified from that subtask's
    steps alone (`taxonomy.classify`; a subtask that ran out of env steps is ``out_of_steps`` unless a
    class before it holds); also set on the failed subtask's result. A chain that failed before its
    first subtask began is classified whole."""
    results = rec["chain"]["results"]
    if not results or results[-1]["success"]:
        return classify(rec)
    failed = results[-1]
    part = {"success": False, "ended_by": failed["ended_by"], "steps": rec["steps"][failed.get("first_step", 0):]}
    failed["failure_class"] = classify(part)
    return failed["failure_class"]


EPISODE_RUNNERS["calvin_chain"] = ChainRunner
