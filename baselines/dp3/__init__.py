"""DP3 (``dp3``): 3D Diffusion Policy on a cropped, farthest-point-sampled point cloud, with language."""

from maniskill_dda.baselines.dp3.config import DP3Config
from maniskill_dda.baselines.dp3.model import DP3

__all__ = ["DP3", "DP3Config"]
