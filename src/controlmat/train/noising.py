"""How the diffusion stages noise a training batch (train.stages): the seeded draws, the
ordinary q(x_t | x_0) with offset noise, and controlmat's two departures from it, samples
moved to the levels sampling starts from (``level_swap``) and samples noised from the
estimator's maps as captures start (``estimate_start``).
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from controlmat.diffusion.schedule import NoiseSchedule
from controlmat.material.maps import MaterialMaps
from controlmat.models.vae import encode as vae_encode
from controlmat.train.config import TrainConfig


def rand(g: torch.Generator, *shape: int, device=None) -> torch.Tensor:
    return torch.rand(shape, generator=g).to(device)


def randn_like(x: torch.Tensor, g: torch.Generator) -> torch.Tensor:
    return torch.randn(x.shape, generator=g, dtype=torch.float32).to(device=x.device, dtype=x.dtype)


def stage_schedule(cfg: TrainConfig) -> NoiseSchedule:
    """The noise schedule and prediction a MatGen or ControlNet run trains with (settled by
    ``runs.resolve_diffusion``; unset: the paper's)."""
    return NoiseSchedule.of({k: v for k, v in (("schedule", cfg.schedule), ("prediction", cfg.prediction)) if v})


class Noised(NamedTuple):
    """A training batch noised: x_t = sqrt(a_t) z0 + sqrt(1 - a_t) noise."""

    xt: torch.Tensor
    t: torch.Tensor
    noise: torch.Tensor
    z0: torch.Tensor


def diffusion_inputs(vae, x: torch.Tensor, g: torch.Generator, schedule: NoiseSchedule,
                     offset: float = 0.0) -> Noised:
    """(x_t, t, eps, z0) of a batch of materials. ``offset`` > 0: eps gets a constant of std
    ``offset`` per sample and channel on top of its white noise ("offset noise"). With white
    noise alone, x_t's mean over a 16 x 16 latent keeps x_0's even at large t (its noise
    averages out), so the networks learn to read a material's overall colour and levels off
    x_t and never from the photo or condition (measured: the shipped model's x_0 prediction at
    t = 800 from a neutral start carries no trace of each photo's latent means)."""
    with torch.no_grad():
        dist = vae.encode(x).latent_dist
        z0 = (dist.mean + dist.std * randn_like(dist.mean, g)) * vae.config.scaling_factor
    t = torch.randint(0, schedule.num_train_timesteps, (x.shape[0],), generator=g).to(x.device)
    noise = randn_like(z0, g)
    if offset > 0:
        noise = noise + offset * randn_like(z0[:, :, :1, :1], g)
    return Noised(schedule.add_noise(z0, noise, t), t, noise, z0)


def swap_levels(zt: torch.Tensor, t: torch.Tensor, noise: torch.Tensor, z0: torch.Tensor, schedule: NoiseSchedule,
                mean: torch.Tensor, t_from: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(x_t, eps target) with the samples at t >= ``t_from`` moved to the levels sampling
    starts from: x_t + sqrt(a) (mean - z0's channel means), where ``mean`` (C,) is the
    latents' training means (pipeline.initial_latent, ``--init mean``). The target is the
    noise that makes the x_0 estimate the sample's own z0, channel means and all:
    eps + sqrt(a / (1 - a)) (mean - z0's channel means). Others are returned unchanged.

    Why (bench/studies/conditioning.py, fourth table): with the sample's own levels in x_t, even at
    t = T where they are 7% of it, the networks read a material's overall colour, roughness
    and metalness from x_t and not from the photo; a capture starts around the training
    means and so gets the training levels back."""
    a = schedule.alpha_at(t, zt)
    shift = (mean.to(zt).view(1, -1, 1, 1) - z0.mean(dim=(2, 3), keepdim=True)) * (t >= t_from).to(zt).view(-1, 1, 1, 1)
    return zt + a.sqrt() * shift, noise + (a / (1 - a)).sqrt() * shift


#: min-SNR weighting (Hang et al. 2023) of estimate-noised samples (their targets grow as sqrt(SNR))
MIN_SNR_GAMMA = 5.0


def estimate_noised(estimator, vae, photo: torch.Tensor, noised: Noised, g: torch.Generator, schedule: NoiseSchedule,
                    share: float, t_max: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """(x_t, t, noise target, per-sample loss weight) with a ``share`` of the samples noised as
    a capture with ``--init estimator`` starts (pipeline.guess_latent): from the latent (the
    posterior mean) of the estimator's maps for the sample's photo, at t drawn in
    [0, ``t_max`` T]: half from the estimate itself, half from a point between it and the
    truth, as a capture's later steps see it. The target is the noise that makes the x_0
    estimate the truth's z0: the networks learn to mend the estimate, not to denoise it. Such
    a sample's loss is weighted min(SNR, gamma) / SNR (/ (SNR + 1) for v); the others' 1."""
    zt, t, noise, z0 = noised
    weight = torch.ones(len(z0), device=z0.device)
    pick = (rand(g, len(z0)) < share).to(z0.device)
    k = int(pick.sum())
    if k == 0:
        return zt, t, noise, weight
    with torch.no_grad():  # as the pipeline reads it: clamped, the normals renormalised, then encoded
        est = MaterialMaps.from_tensor(estimator(photo[pick].to(z0.dtype)).float()).to_tensor()
        z_est = vae_encode(vae, est.to(z0.dtype), sample=False)
    lam = torch.where(rand(g, k, 1, 1, 1) < 0.5, 1.0, rand(g, k, 1, 1, 1)).to(z0)  # 1: the estimate itself
    src = z0[pick] + lam * (z_est - z0[pick])
    tk = torch.randint(0, round(t_max * (schedule.num_train_timesteps - 1)) + 1, (k,), generator=g).to(t.device)
    x = schedule.add_noise(src, randn_like(src, g), tk)
    a = schedule.alpha_at(tk, src)
    target_noise = (x - a.sqrt() * z0[pick]) / (1 - a).sqrt()
    snr = (a / (1 - a)).flatten()
    w = snr.clamp(max=MIN_SNR_GAMMA) / (snr if schedule.prediction == "epsilon" else snr + 1)
    zt, t, noise = zt.clone(), t.clone(), noise.clone()
    zt[pick], t[pick], noise[pick], weight[pick] = x, tk, target_noise, w
    return zt, t, noise, weight
