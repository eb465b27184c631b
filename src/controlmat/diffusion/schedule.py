"""The DDPM noise schedule, what the networks predict, and DDIM timesteps (knows nothing of
the U-Net).

Two conventions (bundle.json "diffusion"; a training run's ``schedule`` / ``prediction``):

- ``scaled_linear`` + ``epsilon``: latent diffusion's (the paper's); the networks predict the
  noise. Its last step keeps sqrt(a_T) = 0.068 of the data in x_T.
- ``zero_snr`` + ``v``: the same betas rescaled so that a_T = 0 (x_T is pure noise, "zero
  terminal SNR"), with the networks predicting v = sqrt(a) eps - sqrt(1 - a) x_0
  (Lin et al. 2024, "Common diffusion noise schedules and sample steps are flawed"). At
  a_T = 0 a noise prediction says nothing of x_0, so zero_snr needs v.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from controlmat.choices import PREDICTIONS, SCHEDULES  # noqa: F401 (re-exported)

#: Training timesteps and the "scaled linear" betas of latent diffusion / Stable Diffusion.
NUM_TRAIN_TIMESTEPS = 1000
BETA_START = 0.00085
BETA_END = 0.012
#: The convention of every model and run made before it was recorded (the paper's).
PAPER_DIFFUSION = {"schedule": "scaled_linear", "prediction": "epsilon"}


@dataclass(frozen=True)
class NoiseSchedule:
    """alpha_bar(t) of a discrete DDPM schedule, t = 0 .. T - 1, and what the networks
    predict (``prediction``: "epsilon" or "v")."""

    alphas_cumprod: torch.Tensor  # (T,) float64
    prediction: str = "epsilon"

    def __post_init__(self):
        if self.prediction not in PREDICTIONS:
            raise ValueError(f"prediction must be one of {', '.join(PREDICTIONS)}, got {self.prediction!r}")
        if self.prediction == "epsilon" and float(self.alphas_cumprod[-1]) <= 0:
            raise ValueError("a schedule with zero terminal SNR needs v-prediction: a noise prediction "
                             "gives no x_0 where a_T = 0")

    @classmethod
    def scaled_linear(cls, steps: int = NUM_TRAIN_TIMESTEPS, beta_start: float = BETA_START,
                      beta_end: float = BETA_END, prediction: str = "epsilon") -> NoiseSchedule:
        betas = torch.linspace(beta_start**0.5, beta_end**0.5, steps, dtype=torch.float64) ** 2
        return cls(torch.cumprod(1.0 - betas, dim=0), prediction)

    @classmethod
    def zero_snr(cls, steps: int = NUM_TRAIN_TIMESTEPS, prediction: str = "v") -> NoiseSchedule:
        """The scaled-linear schedule with its sqrt(alpha_bar) shifted to end at 0 and scaled
        to keep its first value (Lin et al. 2024, Sec. 3.1): x_T is pure noise, and every
        other step keeps a little less of the data than before."""
        root = cls.scaled_linear(steps).alphas_cumprod.sqrt()
        first, last = float(root[0]), float(root[-1])
        root = (root - last) * first / (first - last)
        return cls(root**2, prediction)

    @classmethod
    def named(cls, schedule: str = "scaled_linear", prediction: str = "epsilon") -> NoiseSchedule:
        """A schedule by its bundle.json / training-config name."""
        if schedule not in SCHEDULES:
            raise ValueError(f"schedule must be one of {', '.join(SCHEDULES)}, got {schedule!r}")
        return cls.zero_snr(prediction=prediction) if schedule == "zero_snr" else cls.scaled_linear(prediction=prediction)

    @classmethod
    def of(cls, diffusion: dict | None) -> NoiseSchedule:
        """The schedule of a bundle.json / run "diffusion" record; none: the paper's
        (scaled_linear, epsilon), as every model made before the record existed."""
        d = {**PAPER_DIFFUSION, **(diffusion or {})}
        return cls.named(d["schedule"], d["prediction"])

    @property
    def num_train_timesteps(self) -> int:
        return int(self.alphas_cumprod.shape[0])

    def alpha_bar(self, t: int) -> float:
        """alpha_bar at timestep t; t < 0 means the clean signal (1.0)."""
        return 1.0 if t < 0 else float(self.alphas_cumprod[t])

    def add_noise(self, x0: torch.Tensor, noise: torch.Tensor, t: int | torch.Tensor) -> torch.Tensor:
        """q(x_t | x_0) = sqrt(a) x0 + sqrt(1 - a) noise, at one timestep or one per sample (B,)."""
        a = self.alpha_at(t, x0)
        return (a**0.5) * x0 + ((1 - a) ** 0.5) * noise

    def alpha_at(self, t: int | torch.Tensor, like: torch.Tensor) -> float | torch.Tensor:
        """alpha_bar at one timestep (a float), or per sample at the timesteps ``t`` (B,),
        shaped to broadcast over ``like`` (B, ...)."""
        if isinstance(t, torch.Tensor):
            a = self.alphas_cumprod.to(like.device)[t.to(like.device)]
            return a.to(like.dtype).view(-1, *([1] * (like.dim() - 1)))
        return self.alpha_bar(t)

    def split(self, xt: torch.Tensor, out: torch.Tensor, t: int | torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(x_0, eps) estimates from a network output ``out`` at x_t: for epsilon,
        ((x_t - sqrt(1 - a) eps) / sqrt(a), eps); for v, (sqrt(a) x_t - sqrt(1 - a) v,
        sqrt(1 - a) x_t + sqrt(a) v), defined at a = 0 too. ``t``: one timestep, or one per
        sample (B,) (training batches)."""
        a = self.alpha_at(t, xt)
        if self.prediction == "v":
            return a**0.5 * xt - (1 - a) ** 0.5 * out, (1 - a) ** 0.5 * xt + a**0.5 * out
        return (xt - (1 - a) ** 0.5 * out) / a**0.5, out

    def predict_x0(self, xt: torch.Tensor, out: torch.Tensor, t: int | torch.Tensor) -> torch.Tensor:
        """The x_0 estimate of a network output (a noise or a v) at x_t."""
        return self.split(xt, out, t)[0]

    def target(self, x0: torch.Tensor, noise: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """What the networks learn to output for x_t = q(x_t | x_0, noise) at the timesteps
        ``t`` (B,): the noise, or v = sqrt(a) noise - sqrt(1 - a) x_0."""
        if self.prediction == "epsilon":
            return noise
        a = self.alpha_at(t, x0)
        return a.sqrt() * noise - (1 - a).sqrt() * x0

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
