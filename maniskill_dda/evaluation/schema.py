"""The evaluation result JSON: its JSON Schema (draft 2020-12, checked by the `jsonschema` library)
and :func:`validate_result`, which also checks the summary against the episodes."""

from __future__ import annotations

import os
from typing import Any

import jsonschema

from maniskill_dda.evaluation.statistics import summarize
from maniskill_dda.evaluation.taxonomy import FAILURE_CLASSES
from maniskill_dda.io import read_json
from maniskill_dda.seeds import EVAL_SEED_START

RESULT_KIND = "maniskill_dda.eval_result"
SCHEMA_VERSION = 1
SAMPLERS = ("ddpm", "ddim")


_TIMINGS = {"type": "object", "required": ["reset_s", "render_s", "inference_s", "planning_s", "physics_s",
                                           "video_s", "total_s"],
            "additionalProperties": {"type": "number", "minimum": 0}}
_STEP = {"type": "object", "required": ["prediction", "action", "reached", "failure"],
         "properties": {"prediction": {"type": "integer", "minimum": 0},
                        "action": {"enum": ["keypose", "trajectory"]},
                        "reached": {"type": "boolean"},
                        "failure": {"type": ["string", "null"]},
                        "detail": {"type": "string"},
                        "planner": {"type": ["string", "null"]},
                        "position_error": {"type": "number"},
                        "rotation_error": {"type": "number"},
                        "steps": {"type": "integer", "minimum": 0},
                        # named-object fields (taxonomy.py), on the steps of tasks that declare named objects
                        "target": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3},
                        "nearest_object": {"type": ["string", "null"]},
                        "nearest_distance": {"type": ["number", "null"], "minimum": 0},
                        "nearest_role": {"enum": ["referent", "distractor", "other", None]},
                        "referent": {"type": ["string", "null"]},
                        "referent_distance": {"type": ["number", "null"], "minimum": 0},
                        "distractor_distance": {"type": ["number", "null"], "minimum": 0},
                        "grasp_distance": {"type": ["number", "null"], "minimum": 0},
                        "gripper_closed": {"type": "boolean"},
                        "holding": {"type": ["string", "null"]}}}
_ENDED_BY = ["success", "max_keyposes", "policy_done", "exception", "step_budget"]
_CHAIN = {
    "type": "object",
    "required": ["subtasks", "instructions", "completed", "length", "max_subtask_steps", "results"],
    "properties": {
        "subtasks": {"type": "array", "items": {"type": "string"}},
        "instructions": {"type": "array", "items": {"type": "string"}},
        "completed": {"type": "integer", "minimum": 0},
        "length": {"type": "integer", "minimum": 1},
        "max_subtask_steps": {"type": "integer", "minimum": 1},
        "results": {"type": "array", "items": {
            "type": "object", "required": ["subtask", "success", "predictions", "env_steps", "ended_by"],
            "properties": {"subtask": {"type": "string"}, "success": {"type": "boolean"},
                           "predictions": {"type": "integer", "minimum": 0},
                           "env_steps": {"type": "integer", "minimum": 0}, "ended_by": {"enum": _ENDED_BY},
                           "first_step": {"type": "integer", "minimum": 0,
                                          "description": "index in the episode's steps of the subtask's first"},
                           "failure_class": {"enum": list(FAILURE_CLASSES),
                                             "description": "the failed subtask's class, from its steps"}}}},
    },
}
_EPISODE = {
    "type": "object",
    "required": ["task", "episode", "seed", "variation", "instruction", "success", "num_predictions",
                 "failures", "steps", "error", "ended_by", "timings"],
    "properties": {
        "task": {"type": "string"},
        "episode": {"type": "integer", "minimum": 0},
        "seed": {"type": "integer", "minimum": EVAL_SEED_START},
        "variation": {"type": ["integer", "null"]},
        "instruction": {"type": ["string", "null"]},
        "success": {"type": "boolean"},
        "num_predictions": {"type": "integer", "minimum": 0},
        "failures": {"type": "array", "items": {
            "type": "object", "required": ["prediction", "reason", "detail"],
            "properties": {"prediction": {"type": "integer", "minimum": 0}, "reason": {"type": "string"},
                           "detail": {"type": "string"}}}},
        "steps": {"type": "array", "items": _STEP},
        "error": {"type": ["string", "null"]},
        "ended_by": {"enum": _ENDED_BY},
        "timings": _TIMINGS,
        "video": {"type": ["string", "null"]},
        "chain": _CHAIN,
        "failure_class": {"enum": [*FAILURE_CLASSES, None],
                          "description": "taxonomy.classify of a failed episode (of a chain: of its failed "
                                         "subtask's steps); null on a success; absent from results recorded "
                                         "before the taxonomy"},
    },
}
_TASK_SUMMARY = {
    "type": "object",
    "required": ["episodes", "successes", "success_rate", "ci95", "std", "seeds", "mean_predictions",
                 "errors", "seconds_per_episode"],
    "properties": {
        "episodes": {"type": "integer", "minimum": 1},
        "successes": {"type": "integer", "minimum": 0},
        "success_rate": {"type": "number", "minimum": 0, "maximum": 1},
        "ci95": {"type": "array", "items": {"type": "number", "minimum": 0, "maximum": 1},
                 "minItems": 2, "maxItems": 2},
        "std": {"type": "number", "minimum": 0},
        "seeds": {"type": "array", "items": {"type": "integer"}},
        "mean_predictions": {"type": "number", "minimum": 0},
        "errors": {"type": "integer", "minimum": 0},
        "seconds_per_episode": {"type": "number", "minimum": 0},
        "timings_mean": _TIMINGS,
        "chain": {"type": "object", "required": ["length", "chains", "success_at", "avg_len"],
                  "properties": {"length": {"type": "integer", "minimum": 1},
                                 "chains": {"type": "integer", "minimum": 1},
                                 "success_at": {"type": "array", "items": {"type": "number", "minimum": 0,
                                                                           "maximum": 1}},
                                 "avg_len": {"type": "number", "minimum": 0}}},
        "failure_classes": {"type": "object", "propertyNames": {"enum": list(FAILURE_CLASSES)},
                            "additionalProperties": {"type": "integer", "minimum": 1}},
        "main_failure": {"enum": [*FAILURE_CLASSES, None]},
        "referent_accuracy": {"type": ["number", "null"], "minimum": 0, "maximum": 1},
        "referent_predictions": {"type": "integer", "minimum": 0},
    },
}
RESULT_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "maniskill-dda evaluation result",
    "type": "object",
    "required": ["kind", "schema_version", "policy", "settings", "provenance", "created", "updated",
                 "episodes", "summary"],
    "properties": {
        "kind": {"enum": [RESULT_KIND]},
        "schema_version": {"enum": [SCHEMA_VERSION]},
        "policy": {"type": "object", "required": ["name", "preset", "config", "checkpoint"],
                   "properties": {"name": {"type": "string"}, "preset": {"type": "string"},
                                  "config": {"type": "object", "required": ["policy", "cameras", "image_size"]},
                                  "checkpoint": {"type": ["string", "null"],
                                                 "description": "the weights folder, relative to this file's "
                                                                "folder where they share a parent, else absolute; "
                                                                "null for a weight-free policy"},
                                  "trained_tasks": {"type": ["array", "null"], "items": {"type": "string"}}}},
        "settings": {"type": "object",
                     "required": ["tasks", "episodes", "seed", "seed_start", "depth_noise", "sampler", "steps",
                                  "reconfigure_each_episode"],
                     "properties": {"tasks": {"type": "array", "items": {"type": "string"}, "minItems": 1},
                                    "episodes": {"type": "integer", "minimum": 1},
                                    "seed": {"type": "integer", "minimum": 0},
                                    "seed_start": {"type": "integer", "minimum": EVAL_SEED_START},
                                    "depth_noise": {"type": "number", "minimum": 0},
                                    "sampler": {"enum": [*SAMPLERS, None]},
                                    "steps": {"type": ["integer", "null"], "minimum": 1},
                                    "reconfigure_each_episode": {"type": "boolean"}}},
        "provenance": {"type": "object", "required": ["maniskill_dda", "git_commit"]},
        "created": {"type": "string"},
        "updated": {"type": "string"},
        "episodes": {"type": "array", "items": _EPISODE},
        "summary": {"type": "object", "required": ["tasks", "mean_success", "episodes", "timings_total"],
                    "properties": {"tasks": {"type": "object", "additionalProperties": _TASK_SUMMARY},
                                   "mean_success": {"type": ["number", "null"], "minimum": 0, "maximum": 1},
                                   "episodes": {"type": "integer", "minimum": 0},
                                   "timings_total": _TIMINGS}},
    },
}

_VALIDATOR = jsonschema.Draft202012Validator(RESULT_SCHEMA)


def schema_errors(value: Any) -> list[str]:
    """Errors of `value` against :data:`RESULT_SCHEMA` (JSON Schema draft 2020-12, checked by
    the `jsonschema` library), each as ``$.json.path: message``, in document order."""
    errors = sorted(_VALIDATOR.iter_errors(value), key=lambda e: list(map(str, e.absolute_path)))
    return [f"{e.json_path}: {e.message}" for e in errors]


def validate_result(path_or_data: str | os.PathLike | dict) -> dict:
    """Check a result file (or its loaded dict) against the schema and its summary against its
    episodes; returns the data, or raises ValueError listing the problems."""
    data = path_or_data if isinstance(path_or_data, dict) else read_json(path_or_data, "evaluation result")
    where = "result" if isinstance(path_or_data, dict) else str(path_or_data)
    errors = schema_errors(data)
    if not errors:
        keys = [(e["task"], e["seed"]) for e in data["episodes"]]
        if len(set(keys)) != len(keys):
            errors.append("$.episodes: a (task, seed) pair appears twice")
        expected = summarize(data["episodes"])
        for task, s in data["summary"]["tasks"].items():
            e = expected["tasks"].get(task)
            if (e is None or e["episodes"] != s["episodes"] or e["successes"] != s["successes"]
                    or e.get("failure_classes") != s.get("failure_classes")):
                errors.append(f"$.summary.tasks.{task}: does not match the episodes")
        missing = sorted(set(expected["tasks"]) - set(data["summary"]["tasks"]))
        if missing:
            errors.append(f"$.summary.tasks: no summary for {missing}")
    if errors:
        shown = "; ".join(errors[:10]) + (f"; ... ({len(errors) - 10} more)" if len(errors) > 10 else "")
        raise ValueError(f"{where} is not a valid evaluation result: {shown}")
    return data
