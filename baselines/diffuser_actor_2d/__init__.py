"""2D Diffuser Actor (``2dda``): 3D Diffuser Actor with the 3D scene encoding removed."""

from maniskill_dda.baselines.diffuser_actor_2d.config import DiffuserActor2DConfig
from maniskill_dda.baselines.diffuser_actor_2d.model import DiffuserActor2D

__all__ = ["DiffuserActor2D", "DiffuserActor2DConfig"]
