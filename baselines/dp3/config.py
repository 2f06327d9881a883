"""Config and presets of DP3 (Ze et al., RSS 2024) with the language conditioning the 3DDA paper added.

The observation is one point cloud: every camera's world xyz pixels (every ``point_stride``-th
row and column), cropped to the workspace box, then ``num_points`` farthest points (xyz only,
as DP3). A per-point MLP (3 -> 64 -> 128 -> 256, LayerNorm + ReLU) is max-pooled and
projected to ``encoder_dim`` (+ LayerNorm). The pooled feature cross-attends to the
instruction's tokens (``num_lang_layers`` = 3 layers); a state MLP encodes the proprioception
history. Their concatenation conditions a 1D U-Net (FiLM) that denoises the action sequence:
``traj_len`` poses (1 in keypose mode, for the RLBench-mirror tasks) of [normalised xyz, 6D
rotation], with a gripper-open logit as an extra output channel. Diffusion: 100 training
steps, DDIM with 10 steps, clean-sample prediction, MSE (DP3's choices).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from maniskill_dda.policies.base import PolicyConfig

SAMPLERS = ("ddim", "ddpm")


@dataclass
class DP3Config(PolicyConfig):
    """DP3's fields (see the module docstring); observation fields and the optimiser from PolicyConfig.

    ``state_dim``: width of the state MLP that encodes the proprioception history
    (``nhist`` x 8 -> ``state_dim`` -> ``state_dim``), concatenated to the pooled point feature as
    the U-Net's conditioning.
    ``num_heads``: attention heads of the point feature -> language cross-attention (must divide
    ``encoder_dim``).
    ``text_max_length``: padded and truncated instruction length in tokens, CLS and SEP included.
    ``down_dims``: U-Net widths (DP3 512, 1024, 2048; "simple DP3" 128, 256, 384).
    ``diffusion_steps``: timesteps of the training noise schedule (squared-cosine); DDPM sampling
    denoises through every one of them.
    ``sampler``: ``"ddim"`` (DP3's, ``ddim_steps`` denoising steps) or ``"ddpm"`` (all
    ``diffusion_steps`` steps); ``mdda eval --sampler`` overrides it.
    ``ddim_steps``: denoising steps of the DDIM sampler, 1 to ``diffusion_steps``;
    ``mdda eval --sampler-steps`` overrides it.
    ``loss_weight_gripper``: weight of the gripper BCE next to the action MSE.
    Training default: ``augment`` is off (``train_defaults``), as DP3 trains without 3D
    augmentation; ``--set augment=true`` turns on the dataset's random rescale-and-crop that
    3DDA trains with.
    """

    name: ClassVar[str] = "dp3"
    cameras: tuple[str, ...] = ("front", "wrist")
    num_points: int = 1024
    point_stride: int = 2
    encoder_dim: int = 64
    state_dim: int = 64
    num_lang_layers: int = 3
    num_heads: int = 4
    text_max_length: int = 53
    down_dims: tuple[int, ...] = (128, 256, 384)
    diffusion_steps: int = 100
    sampler: str = "ddim"
    ddim_steps: int = 10
    loss_weight_gripper: float = 1.0
    train_defaults: ClassVar[dict[str, Any]] = {"augment": False}

    def __post_init__(self) -> None:
        self.down_dims = tuple(int(d) for d in self.down_dims)
        super().__post_init__()

    def validate(self) -> None:
        """Raise ValueError naming the first bad field."""
        super().validate()
        for key in ("num_points", "point_stride", "encoder_dim", "state_dim", "num_lang_layers", "num_heads",
                    "text_max_length", "diffusion_steps"):
            if getattr(self, key) < 1:
                raise ValueError(f"config.{key} must be >= 1, got {getattr(self, key)}")
        if self.encoder_dim % self.num_heads:
            raise ValueError(f"config.num_heads ({self.num_heads}) must divide encoder_dim ({self.encoder_dim})")
        if not self.down_dims or any(d < 64 or d % 8 for d in self.down_dims):
            raise ValueError(f"config.down_dims must be multiples of 8 and >= 64 (GroupNorm keeps >= 8 channels "
                             f"per group, needed at horizon 1), got {list(self.down_dims)}")
        if self.sampler not in SAMPLERS:
            raise ValueError(f"config.sampler must be one of {list(SAMPLERS)}, got {self.sampler!r}")
        if self.sampler == "ddim" and not 1 <= self.ddim_steps <= self.diffusion_steps:
            raise ValueError(f"config.ddim_steps must be in 1..diffusion_steps ({self.diffusion_steps}), "
                             f"got {self.ddim_steps}")
        if self.loss_weight_gripper < 0:
            raise ValueError(f"config.loss_weight_gripper must be >= 0, got {self.loss_weight_gripper}")


#: DP3's sizes (full U-Net), 4 cameras at 256 px as the other paper presets.
PAPER_PRESET: dict[str, Any] = {
    "cameras": ["front", "left_shoulder", "right_shoulder", "wrist"],
    "image_size": 256,
    "point_stride": 4,
    "num_points": 1024,
    "down_dims": [512, 1024, 2048],
    "lr": 1e-4,
    "batch_size": 128,
    "train_steps": 100_000,
    "val_every": 4000,
}

#: "Simple DP3" sizes, front + wrist at 128 px.
CPU_PRESET: dict[str, Any] = {
    "cameras": ["front", "wrist"],
    "image_size": 128,
    "point_stride": 2,
    "num_points": 1024,
    "down_dims": [128, 256, 384],
    "lr": 3e-4,
    "lr_schedule": "cosine",
    "batch_size": 8,
    "train_steps": 5000,
    "val_every": 1000,
}

#: CALVIN on 2 CPU cores: the cpu sizes on the mirror's static and gripper cameras at 84 px, in trajectory
#: mode with DP3's CALVIN horizon (4 poses) and 2 observed proprio steps, as the 3DDA paper retrained it.
CALVIN_CPU_PRESET: dict[str, Any] = {
    **CPU_PRESET,
    "cameras": ["static", "gripper"],
    "image_size": 84,
    "nhist": 2,
    "mode": "trajectory",
    "traj_len": 4,
}

PRESETS: dict[str, dict[str, Any]] = {"paper": PAPER_PRESET, "cpu": CPU_PRESET, "calvin_cpu": CALVIN_CPU_PRESET}
