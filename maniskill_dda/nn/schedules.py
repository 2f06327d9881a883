"""Diffusion noise schedules for end-effector poses, thin wrappers over ``diffusers`` schedulers.

3D Diffuser Actor denoises the position and the 6D rotation of a pose (or trajectory) with
two DDPM schedules that differ only in their beta schedule: ``scaled_linear`` for the
position, ``squaredcos_cap_v2`` for the rotation, beta 1e-4 .. 0.02, epsilon prediction,
predicted clean samples clipped to [-1, 1]. (``squaredcos_cap_v2`` is the cosine schedule;
diffusers ignores ``beta_start``/``beta_end`` for it and caps betas at 0.999.)

The position can instead use a schedule that reaches noise (``squaredcos_cap_v2``: the paper's
``scaled_linear`` ends at alpha-bar_T = 0.485, so its last training step is still half signal
while sampling starts from N(0, I)) and ``"sample"`` prediction (the denoiser outputs the clean
position; the 3D Diffuser Actor policy predicts it as a displacement from the noisy one).

Training uses :meth:`PoseDiffusion.add_noise` (``diffusers.DDPMScheduler.add_noise``).
Sampling runs either full DDPM ancestral sampling with every training step (the paper's
choice) or DDIM with K steps, chosen by :class:`DiffusionConfig`. No scheduler arithmetic
is written here: the betas, noising and update rules all come from ``diffusers``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import torch
from diffusers import DDIMScheduler, DDPMScheduler

__all__ = ["SamplerKind", "DiffusionConfig", "NoiseSchedule", "PoseDiffusion", "SampleResult", "resolve_sampler"]

SamplerKind = Literal["ddpm", "ddim"]


def resolve_sampler(sampler: str | None, steps: int | None, current: str, current_steps: int,
                    num_train_timesteps: int) -> tuple[str, int]:
    """A policy's ``set_sampler`` arguments, validated: ``(sampler, ddim_steps)``; None keeps the current value.

    Raises ValueError for an unknown sampler or DDIM steps outside ``1..num_train_timesteps``.
    """
    sampler = sampler if sampler is not None else current
    if sampler not in ("ddpm", "ddim"):
        raise ValueError(f"sampler must be 'ddpm' or 'ddim', got {sampler!r}")
    steps = int(steps if steps is not None else current_steps)
    if sampler == "ddim" and not 1 <= steps <= num_train_timesteps:
        raise ValueError(f"DDIM steps must be in [1, {num_train_timesteps}], got {steps}")
    return sampler, steps


@dataclass(frozen=True)
class DiffusionConfig:
    """Settings shared by the position and rotation schedules.

    Attributes:
        num_train_timesteps: diffusion steps (100 RLBench, 25 CALVIN in the paper).
        beta_start, beta_end: beta range of the linear-family schedules.
        position_beta_schedule, rotation_beta_schedule: diffusers ``beta_schedule`` names.
        position_prediction_type, rotation_prediction_type: diffusers ``prediction_type``
            (``"epsilon"``: the model predicts the noise; ``"sample"``: the clean value).
        clip_sample, clip_sample_range: clip the predicted clean sample to [-range, range].
        sampler: ``"ddpm"`` (ancestral) or ``"ddim"`` (deterministic for ``ddim_eta=0``).
        num_inference_steps: sampling steps; ``None`` means all ``num_train_timesteps``
            (required to be set below that for a faster DDIM).
        ddim_eta: DDIM noise factor (0 = deterministic).
        ddim_timestep_spacing: diffusers ``timestep_spacing`` for DDIM; ``"trailing"`` makes
            the first of K steps start at the last training step (pure noise).
    """

    num_train_timesteps: int = 100
    beta_start: float = 1e-4
    beta_end: float = 0.02
    position_beta_schedule: str = "scaled_linear"
    rotation_beta_schedule: str = "squaredcos_cap_v2"
    position_prediction_type: str = "epsilon"
    rotation_prediction_type: str = "epsilon"
    clip_sample: bool = True
    clip_sample_range: float = 1.0
    sampler: SamplerKind = "ddpm"
    num_inference_steps: int | None = None
    ddim_eta: float = 0.0
    ddim_timestep_spacing: str = "trailing"

    @property
    def inference_steps(self) -> int:
        """The number of denoising steps (model calls) one sampling run makes."""
        return self.num_inference_steps or self.num_train_timesteps


class NoiseSchedule:
    """One component's schedule: a DDPM scheduler for training and a DDPM/DDIM one for sampling."""

    def __init__(self, beta_schedule: str, config: DiffusionConfig, prediction_type: str = "epsilon") -> None:
        if prediction_type not in ("epsilon", "sample"):
            raise ValueError(f"prediction_type must be 'epsilon' or 'sample', got {prediction_type!r}")
        if config.sampler not in ("ddpm", "ddim"):
            raise ValueError(f"sampler must be 'ddpm' or 'ddim', got {config.sampler!r}")
        if not 0 < config.inference_steps <= config.num_train_timesteps:
            raise ValueError(f"num_inference_steps must be in 1..{config.num_train_timesteps}")
        self.config = config
        common: dict[str, Any] = dict(
            num_train_timesteps=config.num_train_timesteps,
            beta_start=config.beta_start,
            beta_end=config.beta_end,
            beta_schedule=beta_schedule,
            prediction_type=prediction_type,
            clip_sample=config.clip_sample,
            clip_sample_range=config.clip_sample_range,
        )
        self.train_scheduler = DDPMScheduler(**common)
        if config.sampler == "ddpm":
            self.sampler: DDPMScheduler | DDIMScheduler = DDPMScheduler(**common)
        else:
            self.sampler = DDIMScheduler(**common, timestep_spacing=config.ddim_timestep_spacing)

    @property
    def betas(self) -> torch.Tensor:
        """Training betas (T,)."""
        return self.train_scheduler.betas

    @property
    def alphas_cumprod(self) -> torch.Tensor:
        """Cumulative products of ``1 - beta`` (T,)."""
        return self.train_scheduler.alphas_cumprod

    def add_noise(self, x0: torch.Tensor, noise: torch.Tensor, timesteps: torch.Tensor) -> torch.Tensor:
        """Sample q(x_t | x_0): ``sqrt(abar_t) x0 + sqrt(1 - abar_t) noise`` for per-item ``timesteps`` (B,)."""
        return self.train_scheduler.add_noise(x0, noise, timesteps.to(x0.device))

    def inference_timesteps(self, device: torch.device | str | None = None) -> torch.Tensor:
        """Reset the sampler and return its descending timesteps for one sampling run."""
        self.sampler.set_timesteps(self.config.inference_steps, device=device)
        return self.sampler.timesteps

    def step(
        self, model_output: torch.Tensor, timestep: int, sample: torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """One denoising update x_t -> x_{t-1} from ``model_output`` (noise or clean sample, per prediction type)."""
        if isinstance(self.sampler, DDIMScheduler):
            out = self.sampler.step(model_output, timestep, sample, eta=self.config.ddim_eta, generator=generator)
        else:
            out = self.sampler.step(model_output, timestep, sample, generator=generator)
        return out.prev_sample


@dataclass
class SampleResult:
    """Output of :meth:`PoseDiffusion.sample`.

    Attributes:
        position: denoised positions, shape of the requested position sample.
        rotation: denoised 6D rotations.
        last_output: the denoiser's full return value at the last step (e.g. with gripper logits).
        num_model_calls: how many times the denoiser was called.
    """

    position: torch.Tensor
    rotation: torch.Tensor
    last_output: Any
    num_model_calls: int


#: Denoiser signature: (noisy_position, noisy_rotation, timesteps (B,)) -> (eps_position, eps_rotation, *extras).
Denoiser = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], tuple]


class PoseDiffusion:
    """Position (``scaled_linear`` by default) and rotation (``squaredcos_cap_v2``) schedules used together."""

    def __init__(self, config: DiffusionConfig | None = None) -> None:
        self.config = config or DiffusionConfig()
        self.position = NoiseSchedule(self.config.position_beta_schedule, self.config,
                                      self.config.position_prediction_type)
        self.rotation = NoiseSchedule(self.config.rotation_beta_schedule, self.config,
                                      self.config.rotation_prediction_type)

    def sample_timesteps(
        self, batch_size: int, device: torch.device | str | None = None, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """Uniform training timesteps (B,) in [0, num_train_timesteps)."""
        t = torch.randint(0, self.config.num_train_timesteps, (batch_size,), generator=generator)
        return t.to(device) if device is not None else t

    def add_noise(
        self,
        position: torch.Tensor,
        rotation: torch.Tensor,
        timesteps: torch.Tensor,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Noise clean ``position``/``rotation`` at ``timesteps`` (B,).

        Returns ``(noisy_position, noisy_rotation, position_noise, rotation_noise)``; the noises
        are the epsilon-prediction targets.
        """
        eps_pos = torch.randn(position.shape, generator=generator, dtype=position.dtype).to(position.device)
        eps_rot = torch.randn(rotation.shape, generator=generator, dtype=rotation.dtype).to(rotation.device)
        return (
            self.position.add_noise(position, eps_pos, timesteps),
            self.rotation.add_noise(rotation, eps_rot, timesteps),
            eps_pos,
            eps_rot,
        )

    @torch.no_grad()
    def sample(
        self,
        denoiser: Denoiser,
        position_shape: tuple[int, ...],
        rotation_shape: tuple[int, ...],
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float32,
        generator: torch.Generator | None = None,
    ) -> SampleResult:
        """Run the reverse process from Gaussian noise with the configured sampler.

        ``denoiser(noisy_position, noisy_rotation, timesteps)`` is called once per step with
        ``timesteps`` a (B,) long tensor (B = ``position_shape[0]``) and must return a tuple
        whose first two items are the position and rotation model outputs (noise, or the clean
        sample for a ``"sample"`` prediction type). ``generator``
        (a CPU generator) makes the initial noise and the DDPM noise reproducible.
        """
        pos = torch.randn(position_shape, generator=generator, dtype=dtype).to(device)
        rot = torch.randn(rotation_shape, generator=generator, dtype=dtype).to(device)
        timesteps = self.position.inference_timesteps(device)
        rot_timesteps = self.rotation.inference_timesteps(device)
        if not torch.equal(timesteps, rot_timesteps):
            raise RuntimeError("position and rotation samplers disagree on the timesteps")
        out: Any = None
        calls = 0
        for t in timesteps:
            t_int = int(t)
            out = denoiser(pos, rot, torch.full((position_shape[0],), t_int, dtype=torch.long, device=device))
            calls += 1
            eps_pos, eps_rot = out[0], out[1]
            pos = self.position.step(eps_pos, t_int, pos, generator=generator)
            rot = self.rotation.step(eps_rot, t_int, rot, generator=generator)
        return SampleResult(position=pos, rotation=rot, last_output=out, num_model_calls=calls)
