"""Exposure, tonemapping and sRGB encoding of linear renders."""

from __future__ import annotations

import torch

from controlmat.choices import TONEMAPS  # noqa: F401 (re-exported)
from controlmat.material.maps import linear_to_srgb

#: Mean linear luminance automatic exposure aims for (18% grey).
TARGET_MEAN = 0.18


def luminance(rgb: torch.Tensor) -> torch.Tensor:
    """Rec. 709 luminance (..., 1, H, W) of linear RGB (..., 3, H, W)."""
    w = torch.tensor([0.2126, 0.7152, 0.0722], dtype=rgb.dtype, device=rgb.device).view(3, 1, 1)
    return (rgb * w).sum(dim=-3, keepdim=True)


def exposure_scale(rgb: torch.Tensor, *, ev: float | None = None, target: float = TARGET_MEAN) -> torch.Tensor:
    """The factor applied by :func:`expose`: 2^ev, or (ev None) the one that brings the
    mean luminance of each image to ``target``. Detached: exposure is a camera setting."""
    if ev is not None:
        return torch.tensor(2.0**ev, dtype=rgb.dtype, device=rgb.device)
    mean = luminance(rgb.detach()).mean(dim=(-3, -2, -1), keepdim=True)
    return target / mean.clamp_min(1e-8)


def expose(rgb: torch.Tensor, *, ev: float | None = None, target: float = TARGET_MEAN) -> torch.Tensor:
    """Scale linear radiance by a fixed EV or automatically to a target mean."""
    return rgb * exposure_scale(rgb, ev=ev, target=target)


def tonemap(rgb: torch.Tensor, method: str = "aces") -> torch.Tensor:
    """Linear HDR -> linear [0, 1]: ``clip``, ``reinhard`` (x / (1 + x) on luminance) or
    ``aces`` (Narkowicz's fit of the ACES filmic curve)."""
    if method == "clip":
        return rgb.clamp(0, 1)
    if method == "reinhard":
        lum = luminance(rgb).clamp_min(1e-8)
        return (rgb * (1 / (1 + lum))).clamp(0, 1)
    if method == "aces":
        x = rgb.clamp_min(0) * 0.6
        return ((x * (2.51 * x + 0.03)) / (x * (2.43 * x + 0.59) + 0.14)).clamp(0, 1)
    raise ValueError(f"unknown tonemap {method!r}; choose from {', '.join(TONEMAPS)}")


def to_display(rgb: torch.Tensor, *, ev: float | None = None, method: str = "aces",
               target: float = TARGET_MEAN) -> torch.Tensor:
    """Exposure, tonemapping and sRGB encoding: a linear render -> sRGB [0, 1]."""
    return linear_to_srgb(tonemap(expose(rgb, ev=ev, target=target), method))
