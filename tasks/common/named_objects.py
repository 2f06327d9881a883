"""Named objects: what a task's instructions talk about, declared as privileged simulator state.

A task declares its named objects with ``declare_objects()`` (see
:meth:`~maniskill_dda.tasks.common.panda_env.PandaTableEnv.declare_objects`): for each object
(or place) an instruction can name, its name ("red jar", "blue target", "top drawer handle"),
its current world points, its role and, for an object the gripper picks up, the entity that
``agent.is_grasping`` tests. The evaluator reads the declaration at every prediction to record
which named object the prediction went to (:mod:`maniskill_dda.evaluation.taxonomy`); a policy
never sees it.

Roles:

- ``referent``: the object the current variation's instance word (a colour, a position, a size,
  an item's name) picks; at most one per declaration. In a task of several steps it is the one
  that word picks (CloseJar: the named jar, not the lid that is carried to it).
- ``distractor``: an object the same word could have picked instead (the other jar, the other
  zones): a prediction that goes to it rather than to the referent is the mistake the word
  guards against.
- ``other``: any other named object (the lid to carry, the block to push, the cupboard).

Points: a named object has one or more world points; the nearest of them counts. Most objects
have one, at the place a keypose goes to or over (a jar's top, a handle, a zone's centre); a long
object has several along its length (the stick, the money), and a group that the instruction
names as one has one per member (the four red blocks).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from maniskill_dda.geometry import quat_to_matrix

REFERENT = "referent"
DISTRACTOR = "distractor"
OTHER = "other"
ROLES: tuple[str, ...] = (REFERENT, DISTRACTOR, OTHER)


@dataclass(frozen=True)
class NamedObject:
    """One named object of a task's declaration: world points (k, 3), its role, what a grasp of it holds.

    `grasp` is the actor or link (or a tuple of them, for a group) that ``agent.is_grasping``
    tests; None for an object that is not picked up (a zone, a jar the lid goes on).
    """

    points: np.ndarray
    role: str = OTHER
    grasp: Any = None

    def __post_init__(self) -> None:
        points = np.asarray(self.points, dtype=np.float64).reshape(-1, 3)
        if not len(points) or not np.all(np.isfinite(points)):
            raise ValueError(f"a named object needs finite points, got {points}")
        if self.role not in ROLES:
            raise ValueError(f"role must be one of {ROLES}, got '{self.role}'")
        object.__setattr__(self, "points", points)

    @property
    def grasp_entities(self) -> tuple:
        """The entities a grasp of this object holds (empty for an object that is not picked up)."""
        if self.grasp is None:
            return ()
        return tuple(self.grasp) if isinstance(self.grasp, (tuple, list)) else (self.grasp,)

    def distance(self, points: np.ndarray) -> float:
        """Distance (m) from a world point (3,), or the nearest of several (n, 3), to the nearest of this
        object's points."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return float(np.min(np.linalg.norm(self.points[:, None] - points[None], axis=-1)))

    def split(self, entity) -> tuple[np.ndarray, NamedObject | None]:
        """(the points of the part that `entity` is, what is left of the object without it).

        A group whose grasp entities pair up with its points (one point per member) loses only that
        member; any other object is wholly that entity (nothing is left)."""
        entities = self.grasp_entities
        index = next((i for i, e in enumerate(entities) if e is entity), None)
        if index is None:
            raise ValueError("the entity is not one of this object's grasp entities")
        if len(entities) < 2 or len(entities) != len(self.points):
            return self.points, None
        keep = [i for i in range(len(entities)) if i != index]
        rest = NamedObject(self.points[keep], self.role, tuple(entities[i] for i in keep))
        return self.points[index:index + 1], rest


def choices(points: Mapping[str, Any], referent: str | None, grasp: Mapping[str, Any] | None = None
            ) -> dict[str, NamedObject]:
    """The objects an instruction's instance word chooses among: `referent` gets the referent role, every
    other one the distractor role (`grasp`: the grasped entity by name, for objects that are picked up)."""
    if referent is not None and referent not in points:
        raise ValueError(f"referent '{referent}' is not among the choices {sorted(points)}")
    grasp = grasp or {}
    return {name: NamedObject(p, REFERENT if name == referent else DISTRACTOR, grasp.get(name))
            for name, p in points.items()}


def world_points(entity, local: Iterable = ((0.0, 0.0, 0.0),)) -> np.ndarray:
    """Points (k, 3) given in the frame of an actor or link, in world coordinates (its origin by default)."""
    raw = entity.pose.raw_pose[0].cpu().numpy().astype(np.float64)
    local = np.asarray(list(local), dtype=np.float64).reshape(-1, 3)
    return raw[:3][None] + local @ quat_to_matrix(raw[3:]).T


def along(start: Iterable[float], end: Iterable[float], n: int) -> np.ndarray:
    """`n` evenly spaced points (n, 3) from `start` to `end` (both included): a long object's points."""
    return np.linspace(np.asarray(start, dtype=np.float64), np.asarray(end, dtype=np.float64), n)


def referent_of(objects: Mapping[str, NamedObject]) -> str | None:
    """The name of a declaration's referent, or None; a ValueError if it names more than one."""
    names = [name for name, obj in objects.items() if obj.role == REFERENT]
    if len(names) > 1:
        raise ValueError(f"a declaration names one referent at most, got {names}")
    return names[0] if names else None
