"""3D Diffuser Actor (policy name ``3dda``): config, presets and model; importing registers it."""

from maniskill_dda.policies.diffuser_actor.config import CPU_PRESET, PAPER_PRESET, PRESETS, DiffuserActorConfig
from maniskill_dda.policies.diffuser_actor.model import DiffuserActor, SceneContext

__all__ = ["DiffuserActorConfig", "DiffuserActor", "SceneContext", "PRESETS", "PAPER_PRESET", "CPU_PRESET"]
