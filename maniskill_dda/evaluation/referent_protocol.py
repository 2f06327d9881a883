"""Referent accuracy on real tasks: in one held-out layout, does the prediction go where each instruction says?

Two ways of asking the same question, chosen per seed by what the task's variations do:

- **Reset per variation** (the referent moves with the variation, as SlideBlock's four fixed-colour
  zones): the task is reset once per variation with ``options={"variation": v}``. The layout comes
  from the seed, so only the instruction and its referent change. The scripted expert runs under
  every variation; the **scored keypose** is the first whose position differs between variations
  by more than ``DIFFER`` (2 cm), and each variation's target is its expert's position there.
- **Instruction swap** (the variation's colour is painted on the object at the seed's place, as
  CloseJar's named jar and PushButtons' first button, so resets per variation leave the referent
  where it was): the scene of the seed is reset once, and the policy is asked under the
  instruction of every variation whose instruction (same template) names another of the scene's
  choice objects first (``declare_objects()``'s referent and distractors). The scored keypose is
  the expert's first one within ``DIFFER`` of the referent in the horizontal plane (the keypose
  that brings the lid over the named jar, the hover over the first button); a choice's target is
  that keypose moved by the choice's offset from the referent.

Before the scored prediction the expert's own earlier keyposes are executed, so the policy sees
the state of a successful episode (a policy that reads the env, the oracle, plays them itself).
A prediction is **correct** when the nearest of the targets is its instruction's (targets within
``DIFFER`` of each other count as one). A policy deaf to the instruction predicts the same point
under every instruction of a scene and is correct for one target group only: ``chance`` is the
mean of ``1 / groups``.

Everything runs through the evaluation's own task runner (the same env, executor, rendering and
policy calls as ``mdda eval``), with torch seeded by the seed before each prediction, so results
are reproducible on the CPU.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
import torch

from maniskill_dda.data.expert import run_expert
from maniskill_dda.evaluation.episode import TaskRunner, render_observation
from maniskill_dda.evaluation.taxonomy import action_target
from maniskill_dda.policies.base import Policy

__all__ = ["DIFFER", "ReferentTrial", "choice_instructions", "referent_trials", "scored_keypose", "summarize_trials"]

#: metres: expert targets closer than this are the same target
DIFFER = 0.02


@dataclass
class ReferentTrial:
    """One scored prediction of the protocol.

    Attributes:
        task, seed: the scene.
        variation: whose instruction the policy was given.
        protocol: "reset" (one reset per variation) or "swap" (one scene, swapped instructions).
        keypose: the scored keypose's index.
        correct: the nearest target is this instruction's (None when the policy gave no action).
        error: metres from the prediction to this instruction's target.
        margin: metres to the nearest other target group minus ``error`` (> 0 when correct).
        groups: distinct targets in the scene (chance is 1 / groups).
    """

    task: str
    seed: int
    variation: int
    protocol: str
    keypose: int
    correct: bool | None
    error: float | None
    margin: float | None
    groups: int


def scored_keypose(targets: dict[int, np.ndarray]) -> int | None:
    """The first keypose index at which the variations' expert positions (v -> (K_v, 3)) differ by more than
    ``DIFFER``; None when they never do."""
    depth = min(len(t) for t in targets.values())
    for k in range(depth):
        points = np.stack([t[k] for t in targets.values()])
        if np.linalg.norm(points[:, None] - points[None], axis=-1).max() > DIFFER:
            return k
    return None


def _groups(points: dict[int, np.ndarray]) -> dict[int, int]:
    """Key -> target group id: targets within ``DIFFER`` of a group's first member join it."""
    heads: list[np.ndarray] = []
    group = {}
    for v, p in points.items():
        for g, head in enumerate(heads):
            if np.linalg.norm(p - head) <= DIFFER:
                group[v] = g
                break
        else:
            group[v] = len(heads)
            heads.append(p)
    return group


def _score(pred: np.ndarray | None, asked: int, targets: dict[int, np.ndarray]) -> tuple:
    """(correct, error, margin, groups) of a prediction for instruction `asked` among `targets`."""
    group = _groups(targets)
    n = len(set(group.values()))
    if pred is None:
        return None, None, None, n
    dist = {u: float(np.linalg.norm(pred - t)) for u, t in targets.items()}
    others = [d for u, d in dist.items() if group[u] != group[asked]]
    nearest_other = min(others) if others else float("inf")
    return bool(dist[asked] < nearest_other), dist[asked], nearest_other - dist[asked], n


def _expert_positions(runner: TaskRunner, seed: int, variation: int) -> np.ndarray | None:
    """The positions (K, 3) of the expert's executed keyposes under (seed, variation); None if it failed."""
    runner.env.reset(seed=seed, options={"variation": variation, "reconfigure": True})
    run = run_expert(runner.env, runner.keypose_executor)
    if not run.success:
        return None
    return np.array([np.asarray(kp.position, dtype=float) for kp in run.keyposes])


def _predict_at(runner: TaskRunner, seed: int, variation: int, k: int, instructions: Sequence[str | None]
                ) -> list[np.ndarray | None]:
    """Reset (seed, variation), execute the expert's first `k` keyposes, then ask the policy once per
    instruction (None: the scene's own), torch seeded alike; the predicted positions."""
    history, _ = runner.begin_episode(seed, variation=variation)
    base, policy = runner.base, runner.policy
    base.kinematics, base.joint_state = runner.keypose_executor.ik, runner.keypose_executor.qpos
    expert = iter(base.expert_keyposes())
    for _ in range(k):
        # A policy that reads the env (the oracle) plays the prefix itself: its keyposes are the expert's.
        keypose = policy.act(render_observation(base, history.array(), False)) if runner.needs_env else next(expert)
        runner.execute(keypose)
        history.push(base.proprio_state())
    obs = render_observation(base, history.array(), runner.with_cameras)
    obs.validate()
    preds = []
    for text in instructions:
        torch.manual_seed(seed)
        asked = obs if text is None else dataclasses.replace(obs, instruction=text)
        with torch.no_grad():
            action = policy.act(asked)
        preds.append(None if action is None else action_target(action)[:3])
    return preds


def _first_choice(text: str, names: Sequence[str]) -> str | None:
    """The choice name that `text` mentions first, or None."""
    found = [(text.find(n), n) for n in names if n in text]
    return min(found)[1] if found else None


def choice_instructions(base) -> tuple[dict[str, np.ndarray], dict[str, tuple[int, str]]]:
    """The scene's choice objects (referent and distractors: name -> point) and, per choice that some variation's
    instruction (in the scene's template) names first, that (variation, instruction); the referent's is the
    scene's own."""
    cls = type(base)
    objects = base.declare_objects() or {}
    choices = {n: o.points[0] for n, o in objects.items() if o.role in ("referent", "distractor")}
    referent = next((n for n, o in objects.items() if o.role == "referent"), None)
    own = cls.instructions(base.variation)
    template = own.index(base.instruction) if base.instruction in own else 0
    asked = {referent: (int(base.variation), str(base.instruction))} if referent is not None else {}
    for u in range(min(cls.num_variations, 500)):
        texts = cls.instructions(u)
        text = texts[template % len(texts)]
        name = _first_choice(text, list(choices))
        if name is not None and name not in asked:
            asked[name] = (u, text)
    return choices, asked


def _swap_trials(runner: TaskRunner, task: str, seed: int, variation: int, positions: np.ndarray
                 ) -> list[ReferentTrial]:
    """The instruction-swap protocol in the scene of (seed, variation), whose expert went to `positions`."""
    runner.env.reset(seed=seed, options={"variation": variation, "reconfigure": True})
    choices, asked = choice_instructions(runner.base)
    referent = next((n for n, (u, _) in asked.items() if u == variation), None)
    if referent is None or len(asked) < 2:
        return []
    near = [i for i, p in enumerate(positions) if np.linalg.norm(p[:2] - choices[referent][:2]) <= DIFFER]
    if not near:
        return []
    k = near[0]
    targets = {u: positions[k] + (choices[name] - choices[referent]) for name, (u, _) in asked.items()}
    texts = [None if u == variation else text for u, text in asked.values()]
    preds = _predict_at(runner, seed, variation, k, texts)
    return [ReferentTrial(task, seed, u, "swap", k, *_score(pred, u, targets))
            for (u, _), pred in zip(asked.values(), preds, strict=True)]


def referent_trials(policy: Policy, task: str, seeds: Sequence[int], max_variations: int = 8) -> list[dict]:
    """Run the protocol on `task` for each seed; one :class:`ReferentTrial` (as a dict) per scored prediction.

    The reset protocol uses the first `max_variations` variations; the swap protocol looks for the other
    choices' instructions among the first 500 variations (:func:`choice_instructions`). A seed whose expert
    fails, or where the instruction changes nothing the protocol can score, gives no trials.
    """
    runner = TaskRunner(task, policy, depth_noise=0.0, video_dir=None, reconfigure=True)
    try:
        chosen = list(range(min(runner.base.num_variations, max_variations)))
        rows: list[ReferentTrial] = []
        for seed in seeds:
            first = {v: p for v in chosen[:2] if (p := _expert_positions(runner, seed, v)) is not None}
            if not first:
                continue
            if len(first) == 2 and scored_keypose(first) is not None:
                expert = dict(first)
                for v in chosen[2:]:
                    if (p := _expert_positions(runner, seed, v)) is not None:
                        expert[v] = p
                k = scored_keypose(expert)
                targets = {v: p[k] for v, p in expert.items()}
                for v in expert:
                    (pred,) = _predict_at(runner, seed, v, k, [None])
                    rows.append(ReferentTrial(task, seed, v, "reset", k, *_score(pred, v, targets)))
            else:
                v, positions = next(iter(first.items()))
                rows += _swap_trials(runner, task, seed, v, positions)
        return [asdict(r) for r in rows]
    finally:
        runner.close()


def summarize_trials(rows: list[dict]) -> dict:
    """Accuracy, chance (mean 1 / groups), median error (m) and the count of a list of trials."""
    scored = [r for r in rows if r["correct"] is not None]
    if not scored:
        return {"n": len(rows), "accuracy": None, "chance": None, "median_error": None}
    return {"n": len(rows), "accuracy": float(np.mean([r["correct"] for r in scored])),
            "chance": float(np.mean([1.0 / r["groups"] for r in scored])),
            "median_error": float(np.median([r["error"] for r in scored]))}
