"""Act3D (``act3d``): keyposes as the best of coarse-to-fine 3D ghost points scored against the scene."""

from maniskill_dda.baselines.act3d.config import Act3DConfig
from maniskill_dda.baselines.act3d.model import Act3D

__all__ = ["Act3D", "Act3DConfig"]
