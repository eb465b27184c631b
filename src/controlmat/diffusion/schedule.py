"""The DDPM noise schedule and DDIM timesteps (knows nothing of the U-Net)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

#: Training timesteps and the "scaled linear" betas of latent diffusion / Stable Diffusion.
NUM_TRAIN_TIMESTEPS = 1000
BETA_START = 0.00085
BETA_END = 0.012


@dataclass(frozen=True)
class NoiseSchedule:
    """alpha_bar(t) of a discrete DDPM schedule, t = 0 .. T - 1."""

    alphas_cumprod: torch.Tensor  # (T,) float64

    @classmethod
    def scaled_linear(cls, steps: int = NUM_TRAIN_TIMESTEPS, beta_start: float = BETA_START,
                      beta_end: float = BETA_END) -> NoiseSchedule:
        betas = torch.linspace(beta_start**0.5, beta_end**0.5, steps, dtype=torch.float64) ** 2
        return cls(torch.cumprod(1.0 - betas, dim=0))

    @property
    def num_train_timesteps(self) -> int:
        return int(self.alphas_cumprod.shape[0])

    def alpha_bar(self, t: int) -> float:
        """alpha_bar at timestep t; t < 0 means the clean signal (1.0)."""
        return 1.0 if t < 0 else float(self.alphas_cumprod[t])

    def add_noise(self, x0: torch.Tensor, noise: torch.Tensor, t: int) -> torch.Tensor:
        """q(x_t | x_0) = sqrt(a) x0 + sqrt(1 - a) noise."""
        a = self.alpha_bar(t)
        return (a**0.5) * x0 + ((1 - a) ** 0.5) * noise

    def predict_x0(self, xt: torch.Tensor, eps: torch.Tensor, t: int) -> torch.Tensor:
        """The x_0 estimate of a predicted noise: (x_t - sqrt(1 - a) eps) / sqrt(a)."""
        a = self.alpha_bar(t)
        return (xt - (1 - a) ** 0.5 * eps) / a**0.5

    def timesteps(self, steps: int, strength: float = 1.0) -> list[int]:
        """DDIM timesteps, descending: ``steps`` evenly spaced from T - 1 down to 0 for
        ``strength`` 1; for strength s < 1 (img2img, multiscale re-noising) the last
        round(steps * s) of the steps from t = round(s (T - 1)) down."""
        if steps < 1:
            raise ValueError(f"steps must be >= 1, got {steps}")
        if not 0.0 < strength <= 1.0:
            raise ValueError(f"strength must be in (0, 1], got {strength}")
        t_max = self.num_train_timesteps - 1
        n = max(1, round(steps * strength))
        start = round(strength * t_max)
        ts = torch.linspace(start, 0, n, dtype=torch.float64).round().long().tolist()
        return list(dict.fromkeys(ts))  # unique, order kept
