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

``detail`` and ``photo`` go the other way: the basecolor is the photo, brought to the
estimate's levels. The photo's linear colour is multiplied by a smooth field (as ``local``'s)
of the ratio of the estimate's cell means to the photo's: per channel for ``detail`` (the
estimate's colour and brightness), or one ratio of the channel means for ``photo`` (the
estimate's brightness, the photo's colour). Below the cell size every pixel's layout is the
photo's, which an estimate made through an 8-px latent blurs or redraws; above it the
brightness (and for ``detail`` the colour) is the estimate's, its delighting. Shading finer
than a cell (a relief's shadows, a highlight) stays in the basecolor, as it is in the photo.
They take the photo's pixels, which do not tile, so a tileable capture refuses them.

A photo under strongly coloured light (a sunset, a tungsten lamp) passes that light's colour
on: white-balance such photos first, or leave this off.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from controlmat.choices import COLOUR_MODES  # noqa: F401 (re-exported)
from controlmat.errors import InputError
from controlmat.material.maps import linear_to_srgb, resize_image, srgb_to_linear

PHOTO_MODES = ("detail", "photo")  # the modes that take the photo's pixels
EPS = 1e-4


def _chromaticity(x: torch.Tensor) -> torch.Tensor:
    """(3, ...) linear colours divided by their mean over the channels."""
    return x / x.mean(0, keepdim=True).clamp_min(EPS)


def _cell_gains(bc: torch.Tensor, ph: torch.Tensor, cells: tuple[int, int], max_gain: float,
                mode: str) -> torch.Tensor:
    """(3, *cells) gains from the mean linear colours of each cell of basecolor and photo: of the
    basecolor towards the photo's chromaticity ("mean", "local"), or of the photo towards the
    basecolor's colour ("detail") or brightness ("photo")."""
    cb = F.adaptive_avg_pool2d(bc[None], cells)[0] + EPS
    cp = F.adaptive_avg_pool2d(ph[None], cells)[0] + EPS
    if mode == "detail":
        gain = cb / cp
    elif mode == "photo":
        gain = (cb.mean(0, keepdim=True) / cp.mean(0, keepdim=True)).expand(3, -1, -1)
    else:
        gain = _chromaticity(cp) / _chromaticity(cb)
    return gain.clamp(1 / max_gain, max_gain)


def _gain(bc: torch.Tensor, ph: torch.Tensor, mode: str, grid: int, tileable: bool, max_gain: float) -> torch.Tensor:
    """The gain of linear basecolor ``bc`` towards linear photo ``ph`` ("mean" or "local"), or of
    the photo towards the basecolor ("detail", "photo")."""
    if mode == "mean":
        return _cell_gains(bc, ph, (1, 1), max_gain, mode)
    h, w = bc.shape[-2:]
    cells = (max(1, round(grid * h / max(h, w))), max(1, round(grid * w / max(h, w))))
    g = _cell_gains(bc, ph, cells, max_gain, mode)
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


def check_tileable(mode: str | None, tileable: bool) -> None:
    """Refuse a mode that takes the photo's pixels (PHOTO_MODES) for a tileable material."""
    if tileable and mode in PHOTO_MODES:
        raise InputError(f"colour mode {mode!r} takes the photo's pixels, which do not tile: "
                         "use 'local' or 'mean' for a tileable material")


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
    any size of the same aspect; "mean", "local"), or ``photo`` resampled to (H, W) and brought
    to the basecolor's colour ("detail") or brightness ("photo"): see the module. ``mode``
    "off" returns ``basecolor``."""
    if mode == "off":
        return basecolor
    _check_mode(mode)
    if photo.dim() != 3 or photo.shape[0] != 3:
        raise InputError(f"a photo must be (3, H, W), got {tuple(photo.shape)}")
    bc = srgb_to_linear(basecolor.float())  # once, for the gain and for its product
    ph = srgb_to_linear(photo.float())
    check_tileable(mode, tileable)
    if mode in PHOTO_MODES:  # the photo's pixels, at the basecolor's size
        ph = resize_image(ph, bc.shape[-1], bc.shape[-2])
    gain = _gain(bc, ph, mode, grid, tileable, max_gain)
    out = ph * gain if mode in PHOTO_MODES else bc * gain
    return linear_to_srgb(out).to(basecolor.dtype)


__all__ = ["COLOUR_MODES", "PHOTO_MODES", "check_tileable", "colour_gain", "match_photo_colour"]
