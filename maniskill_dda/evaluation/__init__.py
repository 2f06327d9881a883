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
checkpoint, seed, depth noise, sampler) with a clear error. The checkpoint is recorded relative
to the result's folder where they share a parent folder (`checkpoint_reference`,
`resolve_checkpoint`), so a cloned repository or a moved sweep folder keeps naming its
weights. `validate_result(path)` checks a file against `RESULT_SCHEMA` (a JSON Schema, checked
with the `jsonschema` library) and the summary against the episodes.

Modules: `runner` (`evaluate()`, resuming), `episode` (the single-instruction episode runner
and the `EPISODE_RUNNERS` seam that a task's `episode_kind` selects), `chain_episode` (CALVIN's
chains of instructions), `policies` (building
and checking the evaluated policy), `schema`, `statistics` (Wilson intervals, summaries),
`video`, `merge` (shards of one evaluation into one result).
"""

from maniskill_dda.evaluation.chain_episode import ChainRunner
from maniskill_dda.evaluation.episode import EPISODE_RUNNERS, TaskRunner, add_depth_noise
from maniskill_dda.evaluation.merge import merge_results
from maniskill_dda.evaluation.policies import (
    check_policy_fits,
    checkpoint_reference,
    load_checkpoint_policy,
    make_policy,
    resolve_checkpoint,
)
from maniskill_dda.evaluation.runner import evaluate
from maniskill_dda.evaluation.schema import RESULT_KIND, RESULT_SCHEMA, SAMPLERS, SCHEMA_VERSION, validate_result
from maniskill_dda.evaluation.statistics import Z95, summarize, wilson_interval

__all__ = ["ChainRunner", "EPISODE_RUNNERS", "TaskRunner", "add_depth_noise", "check_policy_fits",
           "checkpoint_reference", "resolve_checkpoint", "load_checkpoint_policy", "make_policy", "merge_results",
           "evaluate", "RESULT_KIND", "RESULT_SCHEMA", "SAMPLERS", "SCHEMA_VERSION", "validate_result", "Z95",
           "summarize", "wilson_interval"]
