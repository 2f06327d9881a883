"""Why an episode failed: what each prediction went to, and a failure class measured from the record.

At every prediction of an evaluated episode the episode runners
(:mod:`maniskill_dda.evaluation.episode`, and the CALVIN mirror's chained one) read the task's
declaration of named objects (``declare_objects()``,
:mod:`maniskill_dda.tasks.common.named_objects`: privileged simulator state, never given to a
policy) and record on the step, with :func:`measure_prediction` and :func:`measure_action`:

- ``target``: the predicted position (a keypose's; a trajectory's last waypoint), world metres;
- ``nearest_object``, ``nearest_distance``, ``nearest_role``: the named object nearest to where
  the prediction sends the hand, the distance (m) and its role (``referent``, ``distractor``,
  ``other``). Where the prediction sends the hand is the predicted position and, while the
  gripper holds a named object, that object's points carried rigidly with the hand to the
  predicted pose (a lid over a jar is the lid's place, not the hand's); the held object itself
  is left out (a group loses only the member held);
- ``referent``, ``referent_distance``, ``distractor_distance``: the declared referent at this
  prediction (it can change within an episode: the next button of a sequence), the same distance
  to it (None when it is held or there is none) and to the nearest distractor (None when none);
- ``grasp_distance``: the predicted position's distance to the nearest named object that a grasp
  can hold (None when there is none);
- ``gripper_closed``: whether the action closed the gripper (open before it, closed after it);
- ``holding``: the named object the gripper holds after the action (``agent.is_grasping``), or None.

Named objects and positions are read before the action runs: what the policy saw when it chose.

:func:`classify` turns one failed episode's record into one class, from the record alone, so
results written before these fields existed are classified by the same rules (only the classes
whose fields they lack cannot fire). The classes, tested in this order, the first that holds:

``exception``
    the episode ended by an exception (``ended_by == "exception"``: the policy raised, or gave or
    saw non-finite values); its ``error`` says which.
``planner_failure``
    at least half (`planner_share`) of the predictions failed to plan (step ``failure`` is
    ``ik_failed``, ``planning_failed`` or ``collision``: the executor found no motion and the arm
    did not move).
``wrong_object``
    of the predictions at which the referent matters (:func:`referent_matters`: the task declares
    a referent and a distractor, and the nearest named object, within `attend` metres, is one of
    them), more than half were nearest a distractor.
``missed_grasp``
    the episode's last grasp attempt (a step that closed the gripper within `grasp_near` metres of
    a graspable named object) ended holding nothing.
``near_referent_no_state_change``
    at some prediction the hand (or what it held) got within `near` metres of the referent (the
    prediction's ``referent_distance`` plus the executor's ``position_error``, which bounds the
    distance actually reached), yet the success condition never held.
``out_of_predictions``
    none of the above, and the episode used all its predictions (``ended_by == "max_keyposes"``).
``out_of_steps``
    none of the above, and a chain's subtask used all its env steps (``ended_by == "step_budget"``:
    CALVIN gives each subtask 360) before its predictions ran out.
``other``
    none of the above: the policy stopped early (``policy_done``).

Referent accuracy (:func:`referent_accuracy`) is the share of the predictions at which the
referent matters whose nearest named object is the referent: as in the grounding probe
(:mod:`maniskill_dda.evaluation.grounding_probe`), nearer the named object than any other the word
could have named. Predictions that go to neither (the lid, the block to push, the open air) do
not count; a task whose instruction names no particular object, or whose referent has no
alternative at that moment, has no such predictions.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from maniskill_dda.actions import Keypose, Trajectory
from maniskill_dda.geometry import quat_to_matrix

#: step failures that mean no motion was planned (the arm did not move)
PLANNER_FAILURES: tuple[str, ...] = ("ik_failed", "planning_failed", "collision")
#: the failure classes, in the order :func:`classify` tests them
FAILURE_CLASSES: tuple[str, ...] = ("exception", "planner_failure", "wrong_object", "missed_grasp",
                                    "near_referent_no_state_change", "out_of_predictions", "out_of_steps", "other")
#: metres: a prediction goes to its nearest named object only within this distance of it (farther, it is on
#: its way: a pre-grasp, a hop over the scene)
ATTEND_RADIUS = 0.05
#: metres: "within a few cm" of the referent
NEAR = 0.05
#: metres: a gripper closing this near a graspable named object is an attempt to grasp it
GRASP_NEAR = 0.04
#: share of the predictions that must fail to plan for a planner failure
PLANNER_SHARE = 0.5
#: the step fields :func:`measure_prediction` and :func:`measure_action` add
STEP_FIELDS: tuple[str, ...] = ("target", "nearest_object", "nearest_distance", "nearest_role", "referent",
                                "referent_distance", "distractor_distance", "grasp_distance", "gripper_closed",
                                "holding")


def _round(x: float | None, digits: int = 4) -> float | None:
    return None if x is None else round(float(x), digits)


def action_target(action: Keypose | Trajectory) -> np.ndarray:
    """The pose [x, y, z, qw, qx, qy, qz] an action ends at: a keypose's, a trajectory's last waypoint."""
    if isinstance(action, Keypose):
        return action.pose7()
    if isinstance(action, Trajectory):
        return np.concatenate([action.positions[-1], action.quats[-1]])
    raise TypeError(f"expected a Keypose or a Trajectory, got {type(action).__name__}")


def carried(points: np.ndarray, tcp: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Points (k, 3) held rigidly by the hand at TCP pose `tcp` (7,), moved with it to the TCP pose `target` (7,)."""
    tcp, target = np.asarray(tcp, dtype=np.float64), np.asarray(target, dtype=np.float64)
    rotation = quat_to_matrix(target[3:]) @ quat_to_matrix(tcp[3:]).T
    return (np.asarray(points, dtype=np.float64).reshape(-1, 3) - tcp[:3]) @ rotation.T + target[:3]


def measure_prediction(objects: Mapping[str, Any], target: np.ndarray, tcp: np.ndarray,
                       held: tuple[str, Any] | None) -> dict:
    """The named-object fields of one prediction (see the module docstring), before its action runs.

    `objects`: the task's declaration now; `target`: the predicted TCP pose (7,); `tcp`: the TCP
    pose now (7,); `held`: (name, entity) of the named object the gripper holds now, or None.
    """
    target = np.asarray(target, dtype=np.float64)
    pool = dict(objects)
    reach = target[None, :3]
    if held is not None:
        name, entity = held
        part, rest = pool[name].split(entity)
        if rest is None:
            del pool[name]
        else:
            pool[name] = rest
        reach = np.concatenate([reach, carried(part, tcp, target)])
    distance = {name: obj.distance(reach) for name, obj in pool.items()}
    referent = next((name for name, obj in objects.items() if obj.role == "referent"), None)
    distractors = [distance[name] for name, obj in pool.items() if obj.role == "distractor"]
    graspable = [obj.distance(target[:3]) for obj in pool.values() if obj.grasp_entities]
    nearest = min(distance, key=distance.get) if distance else None
    return {"target": [round(float(v), 4) for v in target[:3]],
            "nearest_object": nearest,
            "nearest_distance": _round(distance[nearest]) if nearest is not None else None,
            "nearest_role": pool[nearest].role if nearest is not None else None,
            "referent": referent,
            "referent_distance": _round(distance.get(referent)),
            "distractor_distance": _round(min(distractors)) if distractors else None,
            "grasp_distance": _round(min(graspable)) if graspable else None}


def measure_action(gripper_open_before: bool, gripper_open_after: bool, held_after: tuple[str, Any] | None) -> dict:
    """The fields of one prediction after its action ran: whether it closed the gripper, what it holds."""
    return {"gripper_closed": bool(gripper_open_before and not gripper_open_after),
            "holding": held_after[0] if held_after is not None else None}


# ----------------------------------------------------------------- rules on the record
def referent_matters(step: Mapping, attend: float = ATTEND_RADIUS) -> bool:
    """Whether the referent matters at this step: a referent and a distractor are declared, and the
    nearest named object, within `attend` metres, is one of them. False for steps without the fields."""
    return (step.get("referent") is not None and step.get("distractor_distance") is not None
            and step.get("nearest_role") in ("referent", "distractor")
            and step.get("nearest_distance") is not None and step["nearest_distance"] <= attend)


def grasp_attempt(step: Mapping, grasp_near: float = GRASP_NEAR) -> bool:
    """Whether the step closed the gripper within `grasp_near` metres of a graspable named object."""
    return bool(step.get("gripper_closed")) and step.get("grasp_distance") is not None \
        and step["grasp_distance"] <= grasp_near


def reached_referent(step: Mapping, near: float = NEAR) -> bool:
    """Whether the hand (or what it held) ended within `near` metres of the referent at this step: the
    predicted distance to it plus the executor's position error bound the distance reached."""
    d = step.get("referent_distance")
    return d is not None and d + float(step.get("position_error", 0.0)) <= near


def classify(episode: Mapping, *, attend: float = ATTEND_RADIUS, near: float = NEAR, grasp_near: float = GRASP_NEAR,
             planner_share: float = PLANNER_SHARE) -> str:
    """The failure class of a failed episode's record (one of :data:`FAILURE_CLASSES`; the rules are in the
    module docstring); a ValueError for a successful one, which has none."""
    if episode["success"]:
        raise ValueError("a successful episode has no failure class")
    steps: Sequence[Mapping] = episode["steps"]
    if episode["ended_by"] == "exception":
        return "exception"
    if steps and sum(s.get("failure") in PLANNER_FAILURES for s in steps) >= planner_share * len(steps):
        return "planner_failure"
    roles = [s["nearest_role"] for s in steps if referent_matters(s, attend)]
    if roles and 2 * roles.count("distractor") > len(roles):
        return "wrong_object"
    attempts = [s for s in steps if grasp_attempt(s, grasp_near)]
    if attempts and attempts[-1].get("holding") is None:
        return "missed_grasp"
    if any(reached_referent(s, near) for s in steps):
        return "near_referent_no_state_change"
    if episode["ended_by"] == "max_keyposes":
        return "out_of_predictions"
    if episode["ended_by"] == "step_budget":
        return "out_of_steps"
    return "other"


def carries_taxonomy(episode: Mapping) -> bool:
    """Whether an episode record carries a failure class (episodes recorded since the taxonomy, and chains
    since it reached them; None on a success)."""
    return "failure_class" in episode


def failure_counts(episodes: Iterable[Mapping]) -> dict[str, int]:
    """{class: count} of the recorded failure classes of the failed episodes, in :data:`FAILURE_CLASSES`
    order, classes that never occur left out."""
    counts = Counter(e["failure_class"] for e in episodes if not e["success"] and e.get("failure_class"))
    return {c: counts[c] for c in FAILURE_CLASSES if counts[c]}


def main_failure(counts: Mapping[str, int]) -> str | None:
    """The most frequent failure class (ties: the first in :data:`FAILURE_CLASSES` order); None without failures."""
    return max(counts, key=lambda c: (counts[c], -FAILURE_CLASSES.index(c))) if counts else None


def referent_counts(episodes: Iterable[Mapping], attend: float = ATTEND_RADIUS) -> tuple[int, int]:
    """(predictions nearest the referent, predictions at which the referent matters) over the episodes' steps."""
    hits = n = 0
    for ep in episodes:
        for step in ep["steps"]:
            if referent_matters(step, attend):
                n += 1
                hits += step["nearest_role"] == "referent"
    return hits, n


def referent_accuracy(episodes: Iterable[Mapping], attend: float = ATTEND_RADIUS) -> float | None:
    """Share of the predictions at which the referent matters whose nearest named object is the referent;
    None when there are no such predictions."""
    hits, n = referent_counts(episodes, attend)
    return hits / n if n else None
