"""The material VAE (Sec. 4.2): KL-regularised, 9 channels in and out, a 14-channel latent
downsampled 8 times. Built on diffusers' AutoencoderKL, configured by a preset.

``scaling_factor`` (stored in the config) scales latents to unit variance for diffusion, as
in latent diffusion; 1.0 until training measures it.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch
from diffusers import AutoencoderKL
from torch import nn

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


@contextmanager
def periodic(module: nn.Module) -> Iterator[nn.Module]:
    """Within the block every padded Conv2d of ``module`` pads circularly: a fully
    convolutional network with global normalisation and attention (the VAE's decoder) then
    maps its input as one period of an endless tiling, exactly, with no border at all. Not
    for use from two threads on one module at once."""
    convs = [m for m in module.modules() if isinstance(m, nn.Conv2d) and any(p > 0 for p in _pairs(m.padding))]
    old = [m.padding_mode for m in convs]
    try:
        for m in convs:
            m.padding_mode = "circular"
        yield module
    finally:
        for m, mode in zip(convs, old, strict=True):
            m.padding_mode = mode


def _pairs(padding) -> tuple[int, ...]:
    if isinstance(padding, str):
        raise ValueError(f"periodic(): a Conv2d with padding={padding!r} (want integers)")
    return tuple(padding) if isinstance(padding, tuple | list) else (padding,)


def decode_periodic(vae: AutoencoderKL, z: torch.Tensor) -> torch.Tensor:
    """:func:`decode` of ``z`` as one period of a tiling: its output tiles seamlessly
    (the decoder's convolutions pad circularly; see :func:`periodic`; post_quant_conv is
    1 x 1)."""
    with periodic(vae.decoder):
        return decode(vae, z)
