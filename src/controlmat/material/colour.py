"""Anchoring a capture's basecolor to the colours of its photo: an optional post-process of
controlmat's (not in the paper), for models that do not yet keep a photo's colour.

Under light of roughly even colour a photo's chromaticity (its colour with the brightness
divided out) is the basecolor's: a photo is basecolor times shading, and white-ish shading
scales the three channels alike. So the post-process keeps the estimate's brightness and
everything fine-grained it made (delighting, texture) and multiplies its linear basecolor by a
per-channel gain that gives it the photo's chromaticity:

- ``mean``: one gain per channel, from the mean colours of the whole photo and basecolor;
- ``local``: a smooth gain field, from the mean colours of a coarse grid of cells (``grid``
  cells on the longer side), interpolated bilinearly (periodically for tileable materials,
  so that a tileable basecolor stays tileable).

A photo under strongly coloured light (a sunset, a tungsten lamp) passes that light's colour
on: white-balance such photos first, or leave this off.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from controlmat.errors import InputError
from controlmat.material.maps import linear_to_srgb, srgb_to_linear

COLOUR_MODES = ("off", "mean", "local")
EPS = 1e-4


def _chromaticity(x: torch.Tensor) -> torch.Tensor:
    """(3, ...) linear colours divided by their mean over the channels."""
    return x / x.mean(0, keepdim=True).clamp_min(EPS)


def _cell_gains(bc: torch.Tensor, ph: torch.Tensor, cells: tuple[int, int], max_gain: float) -> torch.Tensor:
    """(3, *cells) gains from the mean linear colours of each cell of basecolor and photo."""
    cb = F.adaptive_avg_pool2d(bc[None], cells)[0] + EPS
    cp = F.adaptive_avg_pool2d(ph[None], cells)[0] + EPS
    return (_chromaticity(cp) / _chromaticity(cb)).clamp(1 / max_gain, max_gain)


def _gain(bc: torch.Tensor, ph: torch.Tensor, mode: str, grid: int, tileable: bool, max_gain: float) -> torch.Tensor:
    """The gain of linear basecolor ``bc`` towards linear photo ``ph`` ("mean" or "local")."""
    if mode == "mean":
        return _cell_gains(bc, ph, (1, 1), max_gain)
    h, w = bc.shape[-2:]
    cells = (max(1, round(grid * h / max(h, w))), max(1, round(grid * w / max(h, w))))
    g = _cell_gains(bc, ph, cells, max_gain)
    # one cell of padding (the opposite edge's cells when tileable), then bilinear
    # interpolation at the pixel centres: a smooth field, periodic when tileable
    g = F.pad(g[None], (1, 1, 1, 1), mode="circular" if tileable else "replicate")[0]
    # a pixel centre's index on the padded grid of cell centres, then grid_sample's [-1, 1]
    iy = (torch.arange(h, dtype=torch.float32) + 0.5) / h * cells[0] + 0.5
    ix = (torch.arange(w, dtype=torch.float32) + 0.5) / w * cells[1] + 0.5
    gy = (2 * iy + 1) / (cells[0] + 2) - 1
    gx = (2 * ix + 1) / (cells[1] + 2) - 1
    coords = torch.stack(torch.meshgrid(gx, gy, indexing="xy"), -1)[None]  # (1, H, W, 2) as (x, y)
    return F.grid_sample(g[None], coords.to(g), mode="bilinear", align_corners=False)[0]


def _check_mode(mode: str) -> None:
    if mode not in COLOUR_MODES:
        raise InputError(f"colour mode must be one of {', '.join(COLOUR_MODES)}, got {mode!r}")


def colour_gain(basecolor: torch.Tensor, photo: torch.Tensor, mode: str = "mean", *, grid: int = 8,
                tileable: bool = False, max_gain: float = 4.0) -> torch.Tensor:
    """The per-channel linear gain (3, 1, 1) or gain field (3, H, W) of :func:`match_photo_colour`."""
    _check_mode(mode)
    if mode == "off":
        return torch.ones(3, 1, 1, dtype=basecolor.dtype, device=basecolor.device)
    bc, ph = srgb_to_linear(basecolor.float()), srgb_to_linear(photo.float())
    return _gain(bc, ph, mode, grid, tileable, max_gain).to(basecolor.dtype)


def match_photo_colour(basecolor: torch.Tensor, photo: torch.Tensor, mode: str = "mean", *, grid: int = 8,
                       tileable: bool = False, max_gain: float = 4.0) -> torch.Tensor:
    """(3, H, W) sRGB basecolor -> the same with the chromaticity of ``photo`` ((3, h, w) sRGB,
    any size of the same aspect): see the module. ``mode`` "off" returns ``basecolor``."""
    if mode == "off":
        return basecolor
    _check_mode(mode)
    if photo.dim() != 3 or photo.shape[0] != 3:
        raise InputError(f"a photo must be (3, H, W), got {tuple(photo.shape)}")
    bc = srgb_to_linear(basecolor.float())  # once, for the gain and for its product
    gain = _gain(bc, srgb_to_linear(photo.float()), mode, grid, tileable, max_gain)
    return linear_to_srgb(bc * gain).to(basecolor.dtype)


__all__ = ["COLOUR_MODES", "colour_gain", "match_photo_colour"]
