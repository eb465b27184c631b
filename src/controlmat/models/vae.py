"""The material VAE (Sec. 4.2): KL-regularised, 9 channels in and out, a 14-channel latent
downsampled 8 times. Built on diffusers' AutoencoderKL, configured by a preset.

``scaling_factor`` (stored in the config) scales latents to unit variance for diffusion, as
in latent diffusion; 1.0 until training measures it.
"""

from __future__ import annotations

import torch
from diffusers import AutoencoderKL

from controlmat.models.presets import Preset


def build_vae(preset: Preset, scaling_factor: float = 1.0) -> AutoencoderKL:
    """A randomly initialised material VAE of the preset's size."""
    return AutoencoderKL(**preset.vae.diffusers_kwargs(), scaling_factor=scaling_factor)


def encode(vae: AutoencoderKL, x: torch.Tensor, *, generator: torch.Generator | None = None,
           sample: bool = True) -> torch.Tensor:
    """Material tensor (B, 9, H, W) in [-1, 1] -> scaled latent (B, 14, H/8, W/8).

    ``sample`` draws from the posterior (with ``generator``); otherwise its mean."""
    dist = vae.encode(x).latent_dist
    z = dist.sample(generator=generator) if sample else dist.mode()
    return z * vae.config.scaling_factor


def decode(vae: AutoencoderKL, z: torch.Tensor) -> torch.Tensor:
    """Scaled latent (B, 14, h, w) -> material tensor (B, 9, 8h, 8w) (not clamped)."""
    return vae.decode(z / vae.config.scaling_factor).sample
