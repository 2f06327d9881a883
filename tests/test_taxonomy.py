"""Failure taxonomy: tasks declare their named objects and referent, episodes record what each prediction went
to, failed episodes are classified from the record alone, and the summary and report carry the classes."""

from __future__ import annotations

import copy
import re
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest
from conftest import TASK_IDS
from maniskill_dda.tasks import get_task
from maniskill_dda.tasks.common.named_objects import DISTRACTOR, REFERENT, ROLES, NamedObject
from maniskill_dda.tasks.common.panda_env import REST_DOWN

from maniskill_dda.actions import Keypose
from maniskill_dda.evaluation import evaluate, make_policy, summarize, validate_result
from maniskill_dda.evaluation.taxonomy import (
    GRASP_NEAR,
    NEAR,
    STEP_FIELDS,
    carried,
    carries_taxonomy,
    classify,
    measure_prediction,
    referent_accuracy,
)
from maniskill_dda.policies.base import Policy, PolicyConfig, register_policy
from maniskill_dda.report import failure_rows, results_text

CHEAP_TASK = "RLB-SlideBlock-v1"
ROOT = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------- declarations of the 18 tasks
def _words(text: str) -> set[str]:
    return set(re.findall(r"[a-z]+", text.lower()))


@pytest.mark.parametrize("task", TASK_IDS)
def test_every_task_declares_its_named_objects_and_a_referent_among_them(task, env_cache):
    env, _ = env_cache(task, obs_mode="state_dict")
    base = env.unwrapped
    n = get_task(task).num_variations
    for k, variation in enumerate(sorted({0, 1 % n, n - 1})):
        env.reset(seed=1000 + k, options={"variation": variation})
        objects = base.declare_objects()
        assert objects and all(isinstance(o, NamedObject) and o.role in ROLES for o in objects.values())
        for name, obj in objects.items():
            assert obj.points.ndim == 2 and obj.points.shape[1] == 3 and np.isfinite(obj.points).all(), name
            # named objects are in the scene (on or above the table), not parked away
            assert np.all(obj.points[:, 2] > -0.01) and np.all(np.abs(obj.points[:, :2]) < 0.6), (name, obj.points)
            for entity in obj.grasp_entities:
                assert entity.pose is not None
        assert {n: o.points.tolist() for n, o in objects.items()} == {
            n: p.tolist() for n, p in base.named_objects().items()}
        referent = base.referent()
        roles = [o.role for o in objects.values()]
        if referent is None:
            # only PlaceCups names no particular object ("place 2 cups on the cup holder")
            assert task == "RLB-PlaceCups-v1" and REFERENT not in roles and DISTRACTOR not in roles
            continue
        assert roles.count(REFERENT) == 1 and objects[referent].role == REFERENT
        # the words that tell the referent from the other named objects are the instruction's
        others = set().union(*[_words(n) for n in objects if n != referent])
        distinct = _words(referent) - others
        assert distinct and distinct <= _words(base.instruction), (referent, base.instruction)


def test_close_jar_names_the_jar_of_the_instructed_colour(env_cache):
    """The referent is the jar whose colour the instruction names, at that jar's top; the lid is grasped."""
    env, _ = env_cache("RLB-CloseJar-v1", obs_mode="state_dict")
    base = env.unwrapped
    env.reset(seed=1003)
    objects = base.declare_objects()
    jar_top = base.pose_of(base.target_jar)[0] + [0, 0, 0.09]
    assert np.allclose(objects[base.referent()].points[0], jar_top)
    other = next(n for n, o in objects.items() if o.role == DISTRACTOR)
    assert np.allclose(objects[other].points[0], base.pose_of(base.other_jar)[0] + [0, 0, 0.09])
    assert objects["lid"].grasp is base.lid and objects[base.referent()].grasp is None


# ---------------------------------------------------------------- measuring one prediction
def test_a_held_object_is_carried_with_the_hand_and_left_out():
    """While the lid is held, a prediction goes where the lid would go with the hand; a group loses only its
    held member."""
    lid = object()
    objects = {"lid": NamedObject([0.0, 0.0, 0.2], grasp=lid), "red jar": NamedObject([0.3, 0.0, 0.1], REFERENT),
               "blue jar": NamedObject([0.0, 0.3, 0.1], DISTRACTOR)}
    tcp = np.array([0.0, 0.0, 0.25, 1.0, 0.0, 0.0, 0.0])
    target = np.array([0.3, 0.0, 0.15, 1.0, 0.0, 0.0, 0.0])  # the lid 5 cm below the hand lands on the red jar
    rec = measure_prediction(objects, target, tcp, ("lid", lid))
    assert rec["nearest_object"] == "red jar" and rec["nearest_distance"] == pytest.approx(0.0, abs=1e-6)
    assert rec["referent_distance"] == pytest.approx(0.0, abs=1e-6) and rec["grasp_distance"] is None
    free = measure_prediction(objects, target, tcp, None)
    assert free["nearest_object"] == "red jar" and free["nearest_distance"] == pytest.approx(0.05)
    quarter = np.array([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])  # a quarter turn about z
    assert np.allclose(carried([[0.1, 0, 0]], [0, 0, 0, 1, 0, 0, 0], [1, 0, 0, *quarter]), [[1.0, 0.1, 0.0]])
    a, b = object(), object()
    group = {"red blocks": NamedObject([[0, 0, 0], [0.5, 0, 0]], REFERENT, (a, b)),
             "blue blocks": NamedObject([[0.2, 0.0, 0.0]], DISTRACTOR, (object(),))}
    origin = np.array([0, 0, 0, 1, 0, 0, 0])
    rec = measure_prediction(group, origin + [0.45, 0, 0, 0, 0, 0, 0], origin, ("red blocks", a))
    assert rec["nearest_object"] == "red blocks" and rec["nearest_distance"] == pytest.approx(0.05)


# ---------------------------------------------------------------- classify() on hand-built records
def _step(k: int, **fields) -> dict:
    step = {"prediction": k, "action": "keypose", "reached": True, "failure": None, "detail": "", "planner": "screw",
            "position_error": 0.002, "rotation_error": 0.01, "steps": 40, "target": [0.0, 0.0, 0.2],
            "nearest_object": "lid", "nearest_distance": 0.3, "nearest_role": "other", "referent": "red jar",
            "referent_distance": 0.3, "distractor_distance": 0.3, "grasp_distance": 0.3, "gripper_closed": False,
            "holding": None}
    step.update(fields)
    return step


def _episode(steps: list[dict], ended_by: str = "max_keyposes", success: bool = False) -> dict:
    return {"task": "RLB-CloseJar-v1", "success": success, "ended_by": ended_by, "steps": steps,
            "num_predictions": len(steps), "error": "ValueError: boom" if ended_by == "exception" else None}


AT_DISTRACTOR = {"nearest_object": "blue jar", "nearest_role": "distractor", "nearest_distance": 0.01,
                 "distractor_distance": 0.01}
AT_REFERENT = {"nearest_object": "red jar", "nearest_role": "referent", "nearest_distance": 0.02,
               "referent_distance": 0.02}
PLAN_FAILED = {"failure": "ik_failed", "reached": False, "planner": None, "position_error": 0.4}
MISSED = {"gripper_closed": True, "grasp_distance": 0.01, "holding": None}
HELD = {"gripper_closed": True, "grasp_distance": 0.01, "holding": "lid"}


@pytest.mark.parametrize(("steps", "ended_by", "expected"), [
    ([_step(0, **AT_DISTRACTOR)], "exception", "exception"),
    ([_step(0, **PLAN_FAILED), _step(1, **PLAN_FAILED), _step(2), _step(3)], "max_keyposes", "planner_failure"),
    ([_step(0, **PLAN_FAILED), _step(1), _step(2)], "max_keyposes", "out_of_predictions"),  # a third: not dominant
    ([_step(0, **AT_DISTRACTOR), _step(1, **AT_DISTRACTOR), _step(2, **AT_REFERENT)], "policy_done", "wrong_object"),
    ([_step(0, **AT_DISTRACTOR), _step(1, **AT_REFERENT)], "max_keyposes", "near_referent_no_state_change"),
    ([_step(0, **{**AT_DISTRACTOR, "nearest_distance": 0.2}), _step(1)], "max_keyposes", "out_of_predictions"),
    ([_step(0, **HELD), _step(1, **MISSED)], "max_keyposes", "missed_grasp"),  # the last attempt missed
    ([_step(0, **MISSED), _step(1, **HELD)], "max_keyposes", "out_of_predictions"),  # a miss, then a grasp
    ([_step(0, **{**MISSED, "grasp_distance": GRASP_NEAR + 0.01})], "max_keyposes", "out_of_predictions"),
    ([_step(0, **{**AT_REFERENT, "position_error": NEAR})], "max_keyposes", "out_of_predictions"),  # never got there
    ([_step(0, **{**AT_REFERENT, **PLAN_FAILED}), _step(1), _step(2)], "max_keyposes", "out_of_predictions"),
    ([_step(0)], "step_budget", "out_of_steps"),  # a chain's subtask used all its env steps
    ([_step(0, **AT_DISTRACTOR)], "step_budget", "wrong_object"),
    ([_step(0)], "policy_done", "other"),
    ([], "policy_done", "other"),
])
def test_classify_measures_each_class_from_the_record(steps, ended_by, expected):
    assert classify(_episode(steps, ended_by)) == expected


def test_classify_rules_are_ordered_and_successes_have_no_class():
    with pytest.raises(ValueError, match="successful"):
        classify(_episode([_step(0)], "success", success=True))
    # a planner failure dominates what the unexecuted predictions aimed at
    assert classify(_episode([_step(0, **AT_DISTRACTOR, **PLAN_FAILED)])) == "planner_failure"
    # going to the distractor first is the wrong object even when the grasp then missed
    assert classify(_episode([_step(0, **AT_DISTRACTOR, **MISSED)])) == "wrong_object"
    assert classify(_episode([_step(0, **AT_REFERENT, **MISSED)])) == "missed_grasp"


def test_results_from_before_the_taxonomy_are_classified_by_the_same_rules():
    """Results recorded before the taxonomy lack the named-object fields and the class: the committed failed
    episodes, stripped of those fields, are classified by the same rules, and only the classes that do not
    need the fields fire."""
    from maniskill_dda.report import find_results

    results = [validate_result(f) for f in find_results([ROOT / "leaderboard" / "results"])]
    stripped = copy.deepcopy([e for r in results for e in r["episodes"] if "chain" not in e])
    for e in stripped:
        e.pop("failure_class", None)
        for s in e.get("steps") or []:
            for field in STEP_FIELDS:
                s.pop(field, None)
    failed = [e for e in stripped if not e["success"]]
    assert failed, "the committed results have failed episodes to classify"
    assert not any(carries_taxonomy(e) for e in stripped)
    classes = {classify(e) for e in failed}
    assert classes <= {"exception", "planner_failure", "out_of_predictions", "other"}
    assert "out_of_predictions" in classes
    assert all("failure_classes" not in t for t in summarize(stripped)["tasks"].values())


# ---------------------------------------------------------------- episodes: the oracle and probe policies
@dataclass
class _TaxonomyProbeConfig(PolicyConfig):
    name: ClassVar[str] = "test-taxonomy-probe"
    cameras: tuple[str, ...] = ("front",)
    image_size: int = 32
    nhist: int = 1
    behaviour: str = "distractor"  # "distractor" | "unreachable" | "idle" | "beside_lid"
    predictions: int = 3


class _TaxonomyProbe(Policy):
    """Reads the env's declaration (privileged, as a test may): 'distractor' goes 4 cm above a distractor,
    'unreachable' asks for a pose out of reach, 'idle' waits high above the table, 'beside_lid' closes the
    gripper 3.5 cm beside the lid's knob. Stops after `predictions` predictions."""

    needs_env: ClassVar[bool] = True
    needs_cameras: ClassVar[bool] = False
    trainable: ClassVar[bool] = False

    def __init__(self, config=None, stats=None):
        super().__init__(config or _TaxonomyProbeConfig(), stats)
        self.env, self.calls, self.aimed = None, 0, []

    def attach_env(self, env, executor):
        self.env, self.calls = env.unwrapped, 0

    def reset(self):
        self.calls = 0

    def act(self, obs):
        self.calls += 1
        if self.calls > self.config.predictions:
            return None
        behaviour = self.config.behaviour
        if behaviour == "unreachable":
            return Keypose([1.2, 0.0, 0.3], REST_DOWN, True)
        if behaviour == "idle":
            return Keypose([-0.2, 0.0, 0.4], REST_DOWN, True)
        objects = self.env.declare_objects()
        if behaviour == "distractor":
            name = next(n for n, o in objects.items() if o.role == DISTRACTOR)
            self.aimed.append(name)
            return Keypose(objects[name].points[0] + [0.0, 0.0, 0.04], REST_DOWN, False)
        knob = objects["lid"].points[0]
        beside = knob + [0.035, 0.0, 0.012]  # the fingers close along y: across the air beside the knob
        return [Keypose(beside + [0, 0, 0.1], REST_DOWN, True), Keypose(beside, REST_DOWN, True),
                Keypose(beside, REST_DOWN, False)][min(self.calls, 3) - 1]


register_policy(_TaxonomyProbeConfig)(_TaxonomyProbe)


@pytest.fixture(scope="module")
def oracle_result(tmp_path_factory):
    out = tmp_path_factory.mktemp("taxonomy") / "oracle.json"
    evaluate(make_policy("oracle"), TASK_IDS, episodes=1, seed=0, out_json=out)
    return validate_result(out)


def test_the_oracle_goes_to_the_referent_at_its_decisive_predictions(oracle_result):
    summary = oracle_result["summary"]["tasks"]
    for ep in oracle_result["episodes"]:
        if ep["task"] not in (CHEAP_TASK, "RLB-CloseJar-v1"):
            continue
        assert ep["success"] and ep["failure_class"] is None
        assert all(set(STEP_FIELDS) <= set(s) for s in ep["steps"])
        assert {s["referent"] for s in ep["steps"]} == {ep["steps"][0]["referent"]} != {None}
        if ep["task"] == CHEAP_TASK:  # the push: the block (the hand's first stop) is no referent
            decisive = [s for s in ep["steps"] if s["nearest_role"] == "referent"]
            assert decisive and all(s["nearest_distance"] <= NEAR for s in decisive)
        else:  # CloseJar: the lid is grasped, then let go where the held lid meets the named jar
            grasp = next(s for s in ep["steps"] if s["gripper_closed"])
            assert grasp["holding"] == "lid" and grasp["grasp_distance"] <= GRASP_NEAR
            k = next(i for i, s in enumerate(ep["steps"]) if i and ep["steps"][i - 1]["holding"] and not s["holding"])
            decisive = [ep["steps"][k]]
            assert ep["steps"][k - 1]["nearest_object"] == ep["steps"][k - 1]["referent"]
        assert all(s["nearest_object"] == s["referent"] for s in decisive)
    for task in (CHEAP_TASK, "RLB-CloseJar-v1"):
        s = summary[task]
        assert s["referent_accuracy"] == 1.0 and s["referent_predictions"] >= 1
        assert s["failure_classes"] == {} and s["main_failure"] is None


def test_on_every_task_the_oracle_grasps_what_it_closes_on_and_reaches_the_referent(oracle_result):
    """Each task's declaration fits its expert: every grasp attempt holds a named object, the hand (or what it
    holds) gets within a few cm of the referent, and where the referent matters it is the one gone to."""
    from maniskill_dda.evaluation.taxonomy import grasp_attempt, reached_referent

    by_task = {ep["task"]: ep for ep in oracle_result["episodes"]}
    assert sorted(by_task) == TASK_IDS
    for task, ep in by_task.items():
        assert ep["success"] and ep["failure_class"] is None, task
        steps = ep["steps"]
        attempts = [s for s in steps if grasp_attempt(s)]
        if any(s["grasp_distance"] is not None for s in steps):  # the task has objects to grasp
            assert attempts and all(s["holding"] for s in attempts), (task, attempts)
        if task != "RLB-PlaceCups-v1":  # the only instruction that names no particular object
            assert any(reached_referent(s) for s in steps), task
        accuracy = oracle_result["summary"]["tasks"][task]["referent_accuracy"]
        # DragStick declares its other squares as no distractors (the dragging stick lies across them)
        assert accuracy == 1.0 if task not in ("RLB-PlaceCups-v1", "RLB-DragStick-v1") else accuracy is None, task


def _probe(tmp_path, task: str, behaviour: str, predictions: int = 3, episodes: int = 1) -> tuple[dict, _TaxonomyProbe]:
    policy = _TaxonomyProbe(_TaxonomyProbeConfig(behaviour=behaviour, predictions=predictions))
    out = tmp_path / f"{behaviour}.json"
    evaluate(policy, [task], episodes=episodes, seed=0, out_json=out)
    return validate_result(out), policy


def test_a_policy_that_goes_to_a_distractor_is_the_wrong_object(tmp_path):
    result, policy = _probe(tmp_path, CHEAP_TASK, "distractor")
    ep = result["episodes"][0]
    assert not ep["success"] and ep["failure_class"] == "wrong_object" == classify(ep)
    assert [s["nearest_object"] for s in ep["steps"]] == policy.aimed
    assert all(s["nearest_role"] == "distractor" and s["nearest_object"] != s["referent"] for s in ep["steps"])
    s = result["summary"]["tasks"][CHEAP_TASK]
    assert s["failure_classes"] == {"wrong_object": 1} and s["main_failure"] == "wrong_object"
    assert s["referent_accuracy"] == 0.0 == referent_accuracy(result["episodes"])
    # the report's failure table names the task's main failure class
    row = failure_rows([result])[0]
    assert (row["task"], row["main_failure"], row["failed"]) == (CHEAP_TASK, "wrong_object", 1)
    text = results_text([result])
    line = next(x for x in text.splitlines() if x.startswith("| test-taxonomy-probe | RLB-SlideBlock-v1 | 1/1 |"))
    assert "| wrong_object |" in line and line.endswith("| 0.0 (3) |")
    # an edited class is caught by validation (the summary is recomputed from the episodes)
    bad = copy.deepcopy(result)
    bad["episodes"][0]["failure_class"] = "other"
    with pytest.raises(ValueError, match="does not match the episodes"):
        validate_result(bad)


def test_a_policy_asking_for_an_unreachable_pose_is_a_planner_failure(tmp_path):
    result, _ = _probe(tmp_path, CHEAP_TASK, "unreachable", predictions=2)
    ep = result["episodes"][0]
    assert {s["failure"] for s in ep["steps"]} == {"ik_failed"}
    assert ep["failure_class"] == "planner_failure"


def test_a_policy_doing_nothing_useful_runs_out_of_predictions(tmp_path):
    result, _ = _probe(tmp_path, CHEAP_TASK, "idle", predictions=1000)
    ep = result["episodes"][0]
    assert ep["ended_by"] == "max_keyposes" and ep["num_predictions"] == get_task(CHEAP_TASK).max_keyposes
    assert all(s["nearest_distance"] > 0.3 for s in ep["steps"])
    assert ep["failure_class"] == "out_of_predictions"
    assert result["summary"]["tasks"][CHEAP_TASK]["referent_accuracy"] is None


def test_closing_the_gripper_beside_the_lid_is_a_missed_grasp(tmp_path):
    result, _ = _probe(tmp_path, "RLB-CloseJar-v1", "beside_lid")
    ep = result["episodes"][0]
    close = ep["steps"][-1]
    assert close["gripper_closed"] and close["holding"] is None and close["grasp_distance"] <= GRASP_NEAR
    assert ep["failure_class"] == "missed_grasp"
    assert result["summary"]["tasks"]["RLB-CloseJar-v1"]["failure_classes"] == {"missed_grasp": 1}
