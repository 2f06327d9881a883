"""How much a keypose policy's prediction depends on the scene and on the instruction.

Usage:
    OMP_NUM_THREADS=1 python benchmarks/scene_sensitivity.py --checkpoint leaderboard/checkpoints/3dda_cpu_foundation \
        --data ~/mdda-runs/data/foundation50.h5 [--split val] [--max-pairs 20] [--seed 0] \
        [--sampler ddim --sampler-steps 10] [--json out.json]

A policy that localises objects in the point cloud moves its first prediction of an episode
(the first keypose, which has to find the object) when the scene changes; a policy that
memorised a per-task mean pose does not. All measurements are open loop on the training set's
samples, with `torch.manual_seed` set identically before the two `act` calls being compared
so both see the same diffusion noise (the seed of a sample is `--seed` + its position in the
list of loaded samples).

1. Scene sensitivity, per task, on the first-keypose samples of `--split` (the sample with
   the smallest keypose index of each episode): for pairs (a, b) of the same task (and the
   same variation when the task has such pairs, else any two of the task) whose targets are
   at least 2 cm apart, the hybrid observation has a's proprio and instruction and b's images
   and xyz. With d = target(b) - target(a) and delta = pred(hybrid) - pred(a):
   s = dot(delta, d) / |d|^2 (1 = the prediction follows the target exactly, 0 = it ignores
   the scene) and the norm ratio |delta| / |d|. Also: |pred(hybrid) - target(b)| ("hybrid err").
2. Instruction sensitivity: each first-keypose sample's instruction is swapped for one of
   another variation of its task (the instruction strings the file stores for that task and
   variation), same images and seed; the shift |pred(swapped) - pred(a)| (cm) is shown next
   to the median distance between the sample's target and the first-keypose targets of the
   other variation's episodes (and, for scale, of other episodes of its own variation). The
   swap to a paraphrase (another string of the same variation) should shift little.
3. For context, the median position error (cm) of the first keyposes and of later keyposes.

`--max-pairs` caps, per task, the scene pairs, the first-keypose samples loaded, the
instruction swaps and the later-keypose samples. The core functions (`scene_sensitivity`,
`instruction_sensitivity`, `position_errors`, `sensitivity_report`) take a policy and a list
of samples (dicts in `KeyposeDataset`'s layout, optionally with `episode`, `keypose_index`,
`task` and `first_keypose`), so they run without files.
"""

from __future__ import annotations

import json
import sys
import time
from collections import defaultdict
from collections.abc import Hashable, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal, NoReturn

import h5py
import numpy as np
import torch
import tyro

MIN_TARGET_DISTANCE = 0.02  # m: scene pairs whose targets are closer than this are skipped


# ---------------------------------------------------------------------------------------------- helpers
def _median(xs: Sequence[float]) -> float | None:
    return float(np.median(xs)) if len(xs) else None


def _task(sample: dict[str, Any]) -> Hashable:
    """The task key of a sample: its `task` name when present, else its task id."""
    return sample["task"] if "task" in sample else int(sample["task_id"])


def _target(sample: dict[str, Any]) -> np.ndarray:
    return np.asarray(sample["action"][-1, :3], dtype=np.float64)


def _variation(sample: dict[str, Any]) -> int:
    return int(sample["variation"])


def _episode(sample: dict[str, Any], i: int) -> Hashable:
    return int(sample["episode"]) if "episode" in sample else ("sample", i)


class Predictor:
    """`policy.predict` on dataset samples, returning the predicted position, seeded and cached.

    `torch.manual_seed(seed)` is called right before every prediction, so two calls with the same
    seed draw the same diffusion noise; results are cached by `key` (when given) and seed.
    """

    def __init__(self, policy: Any, cameras: Sequence[str] | None = None) -> None:
        self.policy = policy
        self.cameras = tuple(cameras if cameras is not None else policy.config.cameras)
        self.calls = 0
        self._cache: dict[tuple, np.ndarray] = {}

    def __call__(self, sample: dict[str, Any], seed: int, key: Hashable | None = None) -> np.ndarray:
        """The predicted position (3,) for `sample` with torch seeded by `seed`."""
        if key is not None and (key, seed) in self._cache:
            return self._cache[(key, seed)]
        from maniskill_dda.train import final_position, predict_sample

        torch.manual_seed(int(seed))
        with torch.no_grad():
            position = final_position(predict_sample(self.policy, sample))
        self.calls += 1
        if key is not None:
            self._cache[(key, seed)] = position
        return position


def _predictor(policy: Any, cameras: Sequence[str] | None, predictor: Predictor | None) -> Predictor:
    return predictor if predictor is not None else Predictor(policy, cameras)


def first_keypose_indices(samples: Sequence[dict[str, Any]]) -> list[int]:
    """Indices (into `samples`) of the first keypose of each episode, in list order.

    When every sample carries a boolean `first_keypose` (set by a caller that loaded only some
    samples of an episode), those flagged are the first keyposes. Otherwise the first keypose
    of an episode is its sample with the smallest `keypose_index`; samples without one count
    in list (file) order, so the first of each episode is taken. Samples without `episode`
    are each their own episode.
    """
    if samples and all("first_keypose" in s for s in samples):
        return [i for i, s in enumerate(samples) if s["first_keypose"]]
    best: dict[Hashable, int] = {}
    for i, s in enumerate(samples):
        ep = _episode(s, i)
        if ep not in best:
            best[ep] = i
        elif "keypose_index" in s and int(s["keypose_index"]) < int(samples[best[ep]].get("keypose_index", 0)):
            best[ep] = i
    return sorted(best.values())


def _by_task(samples: Sequence[dict[str, Any]], indices: Sequence[int]) -> dict[Hashable, list[int]]:
    out: dict[Hashable, list[int]] = defaultdict(list)
    for i in indices:
        out[_task(samples[i])].append(i)
    return dict(out)


def _spread(items: Sequence[Any], n: int) -> list[Any]:
    """At most n items, evenly spaced over `items` (all of them when n >= len)."""
    if n >= len(items):
        return list(items)
    return [items[int(j)] for j in np.unique(np.linspace(0, len(items) - 1, n).round().astype(int))]


# ---------------------------------------------------------------------------------------------- 1. scene
def scene_sensitivity(policy: Any, samples: Sequence[dict[str, Any]], cameras: Sequence[str] | None = None,
                      max_pairs: int = 20, seed: int = 0, min_distance: float = MIN_TARGET_DISTANCE,
                      predictor: Predictor | None = None) -> dict[str, Any]:
    """Scene sensitivity of the first-keypose predictions, per task and overall.

    For ordered pairs (a, b) of first-keypose samples of one task (of one variation when the
    task has such pairs at least `min_distance` apart, else of any variation), hybrid = a with
    b's `rgb` and `xyz`; d = target(b) - target(a), delta = pred(hybrid) - pred(a), both
    predicted with torch seeded by `seed` + a's index. Per pair: s = dot(delta, d) / |d|^2,
    ratio = |delta| / |d|, and |pred(hybrid) - target(b)|. Up to `max_pairs` pairs per task,
    a seeded draw. Returns {"tasks": {task: {...}}, "overall": {...}}; medians are None
    where a task has no pair.
    """
    predict = _predictor(policy, cameras, predictor)
    first = first_keypose_indices(samples)
    rng = np.random.default_rng(seed)
    tasks: dict[Hashable, dict[str, Any]] = {}
    all_s, all_ratio = [], []
    for task, idx in sorted(_by_task(samples, first).items(), key=lambda kv: str(kv[0])):
        same, cross, close = [], [], 0
        for a in idx:
            for b in idx:
                if a == b:
                    continue
                if np.linalg.norm(_target(samples[b]) - _target(samples[a])) < min_distance:
                    close += 1
                    continue
                (same if _variation(samples[a]) == _variation(samples[b]) else cross).append((a, b))
        candidates, pairing = (same, "same variation") if same else (cross, "any variation")
        if len(candidates) > max_pairs:
            candidates = [candidates[j] for j in sorted(rng.permutation(len(candidates))[:max_pairs])]
        s_list, ratio_list, dist_list, hybrid_err = [], [], [], []
        for a, b in candidates:
            sa, sb = samples[a], samples[b]
            d = _target(sb) - _target(sa)
            p_a = predict(sa, seed + a, key=("plain", a))
            p_h = predict(dict(sa, rgb=sb["rgb"], xyz=sb["xyz"]), seed + a, key=("scene", a, b))
            delta = p_h - p_a
            s_list.append(float(np.dot(delta, d) / np.dot(d, d)))
            ratio_list.append(float(np.linalg.norm(delta) / np.linalg.norm(d)))
            dist_list.append(100 * float(np.linalg.norm(d)))
            hybrid_err.append(100 * float(np.linalg.norm(p_h - _target(sb))))
        all_s += s_list
        all_ratio += ratio_list
        tasks[task] = {
            "first_keyposes": len(idx), "pairing": pairing if candidates else "none", "pairs": len(candidates),
            "skipped_close_pairs": close, "median_s": _median(s_list), "mean_s": float(np.mean(s_list)) if s_list
            else None, "median_norm_ratio": _median(ratio_list), "median_target_distance_cm": _median(dist_list),
            "median_hybrid_error_cm": _median(hybrid_err), "s": s_list, "norm_ratio": ratio_list,
        }
    overall = {"pairs": len(all_s), "median_s": _median(all_s), "mean_s": float(np.mean(all_s)) if all_s else None,
               "median_norm_ratio": _median(all_ratio)}
    return {"tasks": tasks, "overall": overall, "min_target_distance_cm": 100 * min_distance}


# ---------------------------------------------------------------------------------------------- 2. instruction
def instruction_table(samples: Sequence[dict[str, Any]]) -> dict[tuple[Hashable, int], list[str]]:
    """{(task, variation): sorted distinct instruction strings} of `samples`."""
    table: dict[tuple[Hashable, int], set[str]] = defaultdict(set)
    for s in samples:
        table[(_task(s), _variation(s))].add(str(s["instruction"]))
    return {k: sorted(v) for k, v in table.items()}


def reference_targets(samples: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The first-keypose targets of `samples`: [{task, variation, episode, target (3,)}]."""
    return [{"task": _task(samples[i]), "variation": _variation(samples[i]), "episode": _episode(samples[i], i),
             "target": _target(samples[i])} for i in first_keypose_indices(samples)]


def instruction_sensitivity(policy: Any, samples: Sequence[dict[str, Any]], cameras: Sequence[str] | None = None,
                            instructions: dict[tuple[Hashable, int], list[str]] | None = None,
                            reference: Sequence[dict[str, Any]] | None = None, max_samples: int = 20, seed: int = 0,
                            predictor: Predictor | None = None) -> dict[str, Any]:
    """Shift of the first-keypose prediction when the instruction is swapped, per task and overall.

    `instructions` ({(task, variation): strings}, default: those of `samples`) supplies the
    swaps: for first-keypose sample number j of a task (up to `max_samples`, evenly spaced),
    an instruction of another variation of its task (variations and strings taken in turn)
    and a paraphrase (another string of its own variation), each predicted with the same
    images and the seed of the unswapped prediction. `reference` (first-keypose targets with
    task, variation, episode; default: those of `samples`) gives, per swap, the median
    distance from the sample's target to the other variation's targets, and to the targets of
    other episodes of its own variation. Distances and shifts are in cm.
    """
    predict = _predictor(policy, cameras, predictor)
    table = instructions if instructions is not None else instruction_table(samples)
    refs = list(reference) if reference is not None else reference_targets(samples)
    tasks: dict[Hashable, dict[str, Any]] = {}
    all_shift, all_para = [], []
    for task, idx in sorted(_by_task(samples, first_keypose_indices(samples)).items(), key=lambda kv: str(kv[0])):
        variations = sorted(v for (t, v) in table if t == task)
        shift, other_dist, same_dist, para = [], [], [], []
        for j, a in enumerate(_spread(idx, max_samples)):
            sa = samples[a]
            va, instr = _variation(sa), str(sa["instruction"])
            p_a = predict(sa, seed + a, key=("plain", a))
            others = [v for v in variations if v != va]
            if others:
                vb = others[j % len(others)]
                strings = table[(task, vb)]
                p_b = predict(dict(sa, instruction=strings[j % len(strings)]), seed + a,
                              key=("instruction", a, strings[j % len(strings)]))
                shift.append(100 * float(np.linalg.norm(p_b - p_a)))
                d_other = [np.linalg.norm(r["target"] - _target(sa)) for r in refs
                           if r["task"] == task and r["variation"] == vb]
                if d_other:
                    other_dist.append(100 * float(np.median(d_other)))
                d_same = [np.linalg.norm(r["target"] - _target(sa)) for r in refs if r["task"] == task
                          and r["variation"] == va and r["episode"] != _episode(sa, a)]
                if d_same:
                    same_dist.append(100 * float(np.median(d_same)))
            paraphrases = [x for x in table.get((task, va), []) if x != instr]
            if paraphrases:
                text = paraphrases[j % len(paraphrases)]
                p_p = predict(dict(sa, instruction=text), seed + a, key=("instruction", a, text))
                para.append(100 * float(np.linalg.norm(p_p - p_a)))
        all_shift += shift
        all_para += para
        tasks[task] = {
            "variations": len(variations), "swaps": len(shift), "median_shift_cm": _median(shift),
            "median_target_distance_other_variation_cm": _median(other_dist),
            "median_target_distance_same_variation_cm": _median(same_dist),
            "paraphrase_swaps": len(para), "median_paraphrase_shift_cm": _median(para),
        }
    overall = {"swaps": len(all_shift), "median_shift_cm": _median(all_shift), "paraphrase_swaps": len(all_para),
               "median_paraphrase_shift_cm": _median(all_para)}
    return {"tasks": tasks, "overall": overall}


# ---------------------------------------------------------------------------------------------- 3. errors
def position_errors(policy: Any, samples: Sequence[dict[str, Any]], cameras: Sequence[str] | None = None,
                    max_later: int = 20, seed: int = 0, predictor: Predictor | None = None) -> dict[str, Any]:
    """Median position error (cm) of the first keyposes (all) and later keyposes (up to `max_later` per task)."""
    predict = _predictor(policy, cameras, predictor)
    first = first_keypose_indices(samples)
    first_set = set(first)
    later = [i for i in range(len(samples)) if i not in first_set]
    tasks: dict[Hashable, dict[str, Any]] = {}
    every: dict[str, list[float]] = {"first": [], "later": []}
    by_first, by_later = _by_task(samples, first), _by_task(samples, later)
    for task in sorted(set(by_first) | set(by_later), key=str):
        errs: dict[str, list[float]] = {"first": [], "later": []}
        for kind, idx in (("first", by_first.get(task, [])), ("later", _spread(by_later.get(task, []), max_later))):
            for i in idx:
                p = predict(samples[i], seed + i, key=("plain", i))
                errs[kind].append(100 * float(np.linalg.norm(p - _target(samples[i]))))
            every[kind] += errs[kind]
        tasks[task] = {"first_n": len(errs["first"]), "first_median_cm": _median(errs["first"]),
                       "later_n": len(errs["later"]), "later_median_cm": _median(errs["later"])}
    overall = {"first_n": len(every["first"]), "first_median_cm": _median(every["first"]),
               "later_n": len(every["later"]), "later_median_cm": _median(every["later"])}
    return {"tasks": tasks, "overall": overall}


def sensitivity_report(policy: Any, samples: Sequence[dict[str, Any]], cameras: Sequence[str] | None = None,
                       max_pairs: int = 20, seed: int = 0,
                       instructions: dict[tuple[Hashable, int], list[str]] | None = None,
                       reference: Sequence[dict[str, Any]] | None = None) -> dict[str, Any]:
    """All three measurements on `samples`, sharing one prediction cache: {scene, instruction, errors}."""
    predict = Predictor(policy, cameras)
    return {
        "scene": scene_sensitivity(policy, samples, max_pairs=max_pairs, seed=seed, predictor=predict),
        "instruction": instruction_sensitivity(policy, samples, instructions=instructions, reference=reference,
                                               max_samples=max_pairs, seed=seed, predictor=predict),
        "errors": position_errors(policy, samples, max_later=max_pairs, seed=seed, predictor=predict),
        "act_calls": predict.calls,
    }


# ---------------------------------------------------------------------------------------------- CLI
def _fmt(x: float | None, digits: int = 2) -> str:
    return "–" if x is None else f"{x:.{digits}f}"


def format_report(report: dict[str, Any]) -> str:
    """The report as compact markdown tables."""
    sc, ins, er = report["scene"], report["instruction"], report["errors"]
    lines = [f"### Scene sensitivity (first keyposes; s = 1 follows the target, 0 ignores the scene; pairs with "
             f"targets < {sc['min_target_distance_cm']:.0f} cm apart skipped)", "",
             "| task | pairing | pairs | skipped | target Δ cm | median s | median ‖Δpred‖/‖Δtarget‖ | hybrid err cm |",
             "|---|---|--:|--:|--:|--:|--:|--:|"]
    for task, r in sc["tasks"].items():
        lines.append(f"| {task} | {r['pairing']} | {r['pairs']} | {r['skipped_close_pairs']} | "
                     f"{_fmt(r['median_target_distance_cm'], 1)} | {_fmt(r['median_s'])} | "
                     f"{_fmt(r['median_norm_ratio'])} | {_fmt(r['median_hybrid_error_cm'], 1)} |")
    o = sc["overall"]
    lines.append(f"| **all** | | {o['pairs']} | | | {_fmt(o['median_s'])} | {_fmt(o['median_norm_ratio'])} | |")
    lines += ["", "### Instruction sensitivity (first keyposes, same images and seed; cm)", "",
              "| task | variations | swaps | shift: other variation | target dist: other variation | "
              "target dist: same variation | paraphrase swaps | shift: paraphrase |",
              "|---|--:|--:|--:|--:|--:|--:|--:|"]
    for task, r in ins["tasks"].items():
        lines.append(f"| {task} | {r['variations']} | {r['swaps']} | {_fmt(r['median_shift_cm'], 1)} | "
                     f"{_fmt(r['median_target_distance_other_variation_cm'], 1)} | "
                     f"{_fmt(r['median_target_distance_same_variation_cm'], 1)} | {r['paraphrase_swaps']} | "
                     f"{_fmt(r['median_paraphrase_shift_cm'], 1)} |")
    o = ins["overall"]
    lines.append(f"| **all** | | {o['swaps']} | {_fmt(o['median_shift_cm'], 1)} | | | {o['paraphrase_swaps']} | "
                 f"{_fmt(o['median_paraphrase_shift_cm'], 1)} |")
    lines += ["", "### Position error (cm, median)", "",
              "| task | first n | first keypose | later n | later keyposes |", "|---|--:|--:|--:|--:|"]
    for task, r in list(er["tasks"].items()) + [("**all**", er["overall"])]:
        lines.append(f"| {task} | {r['first_n']} | {_fmt(r['first_median_cm'])} | {r['later_n']} | "
                     f"{_fmt(r['later_median_cm'])} |")
    return "\n".join(lines)


def _strings(ds: h5py.Dataset) -> list[str]:
    return [x.decode() if isinstance(x, bytes) else str(x) for x in ds[:]]


def _first_rows(episode: np.ndarray, keypose_index: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Positions into `rows` of each episode's smallest keypose index (ties: the earliest)."""
    best: dict[int, int] = {}
    for j, r in enumerate(rows):
        ep = int(episode[r])
        if ep not in best or keypose_index[r] < keypose_index[rows[best[ep]]]:
            best[ep] = j
    return np.array(sorted(best.values()), dtype=np.int64)


def _usage_error(message: str) -> NoReturn:
    print(f"{Path(__file__).name}: error: {message}", file=sys.stderr)
    raise SystemExit(2)


def main(
    checkpoint: Path,
    data: Path,
    which: Literal["best", "last"] = "best",
    split: Literal["train", "val"] = "val",
    max_pairs: int = 20,
    seed: int = 0,
    sampler: Literal["ddim", "ddpm"] | None = None,
    sampler_steps: int | None = None,
    json_out: Annotated[Path | None, tyro.conf.arg(name="json")] = None,
) -> None:
    """Load the first and some later keyposes of --split, measure the three sensitivities and print their tables.

    Args:
        checkpoint: a 3dda run folder or checkpoint folder.
        data: a training set built by build_training_set (.h5).
        which: the run's best or last checkpoint.
        split: the split of --data to measure on.
        max_pairs: per task: scene pairs, swaps, samples loaded.
        seed: the seed of a sample's predictions is this + its position in the loaded samples.
        sampler: the diffusion sampler; none given: the checkpoint's.
        sampler_steps: DDIM steps (calls policy.set_sampler).
        json_out: also write the figures as JSON to this path.
    """
    if max_pairs < 1:
        _usage_error("--max-pairs must be >= 1")

    from maniskill_dda.io import write_json_atomic
    from maniskill_dda.policies.checkpoint import load_policy
    from maniskill_dda.train import load_datasets

    t0 = time.perf_counter()
    policy = load_policy(checkpoint, which=which)
    if sampler_steps is not None or sampler is not None:
        policy.set_sampler(sampler or policy.config.sampler, sampler_steps)
    cameras = tuple(policy.config.cameras)
    dataset, _, _ = load_datasets([Path(data).expanduser()], split, policy.config, augment=False)
    with h5py.File(Path(data).expanduser(), "r") as f:
        tasks = json.loads(f.attrs["stats"])["tasks"]
        s = f["samples"]
        episode, keypose_index = s["episode"][:], s["keypose_index"][:]
        task_id, variation, targets, proprio = s["task_id"][:], s["variation"][:], s["keypose"][:], s["proprio"][:]
        ids = f["splits"][split][:]
        eg = f["episodes"]
        ep_task, ep_var, ep_instr = _strings(eg["task"]), eg["variation"][:], _strings(eg["instruction"])
    # The first keypose of each episode: the smallest stored keypose index. Its proprio history is the
    # initial pose repeated (build_training_set pads with frame 0), which checks the choice.
    split_first = _first_rows(episode, keypose_index, ids)
    not_initial = [int(ids[j]) for j in split_first if not np.allclose(proprio[ids[j]], proprio[ids[j]][-1])]
    if not_initial and proprio.shape[1] > 1:
        print(f"warning: {len(not_initial)} first-keypose samples lack the repeated initial proprio "
              f"(rows {not_initial[:5]})")
    picks: list[int] = []
    first_set = set(split_first.tolist())
    for t in range(len(tasks)):
        firsts = [int(j) for j in split_first if task_id[ids[j]] == t]
        laters = [j for j in range(len(ids)) if task_id[ids[j]] == t and j not in first_set]
        picks += _spread(firsts, max(2, max_pairs)) + _spread(laters, max_pairs)
    samples = []
    for j in sorted(picks):
        row = int(ids[j])
        samples.append(dict(dataset[j], episode=int(episode[row]), keypose_index=int(keypose_index[row]),
                            task=tasks[int(task_id[row])], first_keypose=j in first_set))
    instructions: dict[tuple[Hashable, int], set[str]] = defaultdict(set)
    for t, v, text in zip(ep_task, ep_var, ep_instr, strict=True):
        instructions[(t, int(v))].add(text)
    all_first = _first_rows(episode, keypose_index, np.arange(len(episode)))
    reference = [{"task": tasks[int(task_id[r])], "variation": int(variation[r]), "episode": int(episode[r]),
                  "target": targets[r, :3].astype(np.float64)} for r in all_first]
    report = sensitivity_report(policy, samples, cameras, max_pairs=max_pairs, seed=seed,
                                instructions={k: sorted(v) for k, v in instructions.items()}, reference=reference)
    seconds = time.perf_counter() - t0
    sampling = f"{policy.config.sampler}" + (f" {policy.config.ddim_steps} steps" if policy.config.sampler == "ddim"
                                             else "")
    print(f"{checkpoint} ({which}), {data} {split} split: {len(split_first)} episodes, "
          f"{len(samples)} samples loaded, {report['act_calls']} act calls, {sampling}, seed {seed}, "
          f"{seconds:.0f} s\n")
    print(format_report(report))
    if json_out:
        write_json_atomic(json_out, {
            "checkpoint": str(checkpoint), "which": which, "data": str(data), "split": split,
            "max_pairs": max_pairs, "seed": seed, "sampler": policy.config.sampler,
            "ddim_steps": policy.config.ddim_steps, "cameras": list(cameras), "episodes": len(split_first),
            "samples": len(samples), "seconds": seconds, **report})


if __name__ == "__main__":
    tyro.cli(main, description=__doc__)
