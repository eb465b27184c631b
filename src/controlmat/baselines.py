"""Baselines a capture method must beat (DESIGN.md, "Evaluation").

- :func:`trivial`: basecolor = the photo, flat normal, roughness 0.5, metallic 0, height 0.5.
- :func:`heuristic`: the classical image-to-material recipe of Materialize-style tools:
  delight by dividing out a large blur, height from luminance by multi-scale high-pass,
  normals from the height, roughness from local contrast, no metal. Its parameters were
  chosen by a grid search on procedural data only (bench/studies/tune_heuristic.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from controlmat.material.maps import (
    MaterialMaps,
    linear_to_srgb,
    normal_from_height,
    srgb_to_linear,
)


def trivial(photo: torch.Tensor) -> MaterialMaps:
    """(3, H, W) sRGB photo -> the trivial material."""
    _, h, w = photo.shape
    return MaterialMaps.from_maps(photo.clamp(0, 1), height=torch.full((1, h, w), 0.5),
                                  roughness=torch.full((1, h, w), 0.5), metallic=torch.zeros(1, h, w),
                                  meta={"method": "trivial"})


def _blur(x: torch.Tensor, sigma: float) -> torch.Tensor:
    """Separable Gaussian blur of (C, H, W) with reflect padding."""
    radius = max(1, int(3 * sigma))
    t = torch.arange(-radius, radius + 1, dtype=x.dtype)
    k = torch.exp(-(t**2) / (2 * sigma**2))
    k = k / k.sum()
    c = x.shape[0]
    y = F.pad(x[None], (radius, radius, 0, 0), mode="reflect")
    y = F.conv2d(y, k.view(1, 1, 1, -1).expand(c, 1, 1, -1), groups=c)
    y = F.pad(y, (0, 0, radius, radius), mode="reflect")
    return F.conv2d(y, k.view(1, 1, -1, 1).expand(c, 1, -1, 1), groups=c)[0]


@dataclass(frozen=True)
class HeuristicParams:
    # defaults from bench/studies/tune_heuristic.py (procedural data only)
    delight_sigma: float = 0.16  # fraction of the image size
    height_sigmas: tuple[float, ...] = (0.004, 0.012, 0.04)  # high-pass scales (fractions)
    height_weights: tuple[float, ...] = (0.5, 0.3, 0.2)
    depth: float = 0.002
    roughness_base: float = 0.65
    roughness_contrast: float = 1.5
    contrast_sigma: float = 0.01


def heuristic(photo: torch.Tensor, params: HeuristicParams | None = None) -> MaterialMaps:
    """(3, H, W) sRGB photo -> a classical-heuristic material."""
    p = params or HeuristicParams()
    _, h, w = photo.shape
    s = max(h, w)
    lin = srgb_to_linear(photo.clamp(0, 1)).double()
    # 1. delight: divide out the low-frequency shading, keep the mean colour
    lum = (0.2126 * lin[0] + 0.7152 * lin[1] + 0.0722 * lin[2])[None]
    shading = _blur(lum, p.delight_sigma * s).clamp_min(1e-4)
    albedo = (lin / shading * lum.mean()).clamp(0, 1)
    # 2. height: multi-scale high-pass of the delit luminance
    l2 = (0.2126 * albedo[0] + 0.7152 * albedo[1] + 0.0722 * albedo[2])[None]
    height = torch.zeros_like(l2)
    for sigma, weight in zip(p.height_sigmas, p.height_weights, strict=True):
        height += weight * (l2 - _blur(l2, max(0.5, sigma * s)))
    height = (height - height.min()) / (height.max() - height.min()).clamp_min(1e-8)
    # 3. roughness: rougher where local contrast is high
    local = (_blur((l2 - _blur(l2, p.contrast_sigma * s)) ** 2, p.contrast_sigma * s)).sqrt()
    rough = (p.roughness_base + p.roughness_contrast * (local - local.mean())).clamp(0.05, 1)
    normal = normal_from_height(height.float(), p.depth)
    return MaterialMaps.from_maps(linear_to_srgb(albedo).float(), normal=normal, height=height.float(),
                                  roughness=rough.float(), metallic=torch.zeros(1, h, w),
                                  meta={"method": "heuristic"})
