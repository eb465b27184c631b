"""Evening a photo's broad lighting before a capture (controlmat's, not in the paper).

A phone's flash lights the middle of a flat material more than its corners and leaves a
broad highlight there; a window lights one side more than the other. A model trained on
evenly lit photos reads that brightness as the material's: a dark or grey spot where the
highlight was, corners darker than the middle, a tileable border band duller than the
inside. :func:`even_lighting` divides the photo's linear colour by its broad brightness:
the luminance's logarithm blurred by a Gaussian of ``sigma`` (a fraction of the shorter
side) on a small copy of the photo, brought back to the photo's mean. What varies over
less than about the blur's width, the material's own texture, is kept; so is its overall
brightness; what varies more slowly is taken for light, so a material whose own colour
changes over a whole photo (a large stain, a gradient in the stone) loses that change
too: hence ``auto``, which evens only a photo whose broad brightness varies by more than
an even light gives (:func:`light_unevenness`). The colour of the light is not touched.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from controlmat.choices import EVEN_LIGHT_MODES
from controlmat.material.maps import linear_to_srgb, srgb_to_linear

#: The Gaussian's standard deviation, as a fraction of the photo's shorter side.
SIGMA = 1 / 8
#: The small copy the broad brightness is measured on (its longer side, pixels).
SMALL = 64
#: The most the evening brightens or darkens a pixel.
MAX_GAIN = 8.0
#: ``auto`` evens a photo whose broad log-luminance has at least this standard deviation.
#: Chosen on the 24 validation materials' photos (bench/studies/even_light.py,
#: bench/studies/blend.py): under the evaluation's environment light they measure
#: 0.005-0.136 (evening them all cost 2% on renderings), under a flash at a 50-degree
#: camera 0.095-0.850 (median 0.158); evening the flash photos at or above 0.25 gave
#: 0.980 / 0.962 / 1.002 / 0.974 / 0.979 of the unevened capture's RMSE (renderings,
#: basecolor, normal, height, roughness), at 0.2 0.980 / 0.966 / 1.001 / 0.979 / 0.990,
#: and all of them 0.975 / 0.915 / 1.003 / 0.962 / 1.031 (roughness, which a flash's
#: highlight shows, lost).
AUTO_UNEVENNESS = 0.25
_LUMA = (0.2126, 0.7152, 0.0722)


def _blur_reflect(x: torch.Tensor, sigma: float) -> torch.Tensor:
    """(1, 1, H, W) blurred by a separable Gaussian of ``sigma`` pixels, the borders mirrored
    (a photo does not tile)."""
    r = max(1, math.ceil(3 * sigma))
    k = torch.arange(-r, r + 1, dtype=x.dtype, device=x.device)
    k = torch.exp(-0.5 * (k / sigma) ** 2)
    k = k / k.sum()
    for dim in (-1, -2):
        pad = (r, r, 0, 0) if dim == -1 else (0, 0, r, r)
        n = x.shape[dim]
        if r >= n:  # reflect padding needs the image to be longer than the pad
            x = F.pad(x, pad, mode="replicate")
        else:
            x = F.pad(x, pad, mode="reflect")
        w = k.view(1, 1, 1, -1) if dim == -1 else k.view(1, 1, -1, 1)
        x = F.conv2d(x, w)
    return x


def broad_log_luminance(photo: torch.Tensor) -> torch.Tensor:
    """(1, 1, h, w) the photo's (3, H, W, sRGB) log luminance on a copy of at most SMALL
    pixels a side, blurred by SIGMA of its shorter side: the light, as this module takes it."""
    lin = srgb_to_linear(photo.to(torch.float32).clamp(0, 1))
    y = torch.einsum("c,chw->hw", torch.tensor(_LUMA, device=lin.device), lin)[None, None]
    h, w = y.shape[-2:]
    scale = min(1.0, SMALL / max(h, w))
    small = (max(1, round(h * scale)), max(1, round(w * scale)))
    y = F.adaptive_avg_pool2d(y, small)
    return _blur_reflect(torch.log(y + 1e-3), SIGMA * min(small))


def light_unevenness(photo: torch.Tensor) -> float:
    """The standard deviation of the photo's broad log luminance (:func:`broad_log_luminance`):
    at most about 0.15 for a flat material under an environment light, 0.1-0.9 under a
    flash at the camera (AUTO_UNEVENNESS)."""
    return float(broad_log_luminance(photo).std(unbiased=False))


def even_lighting(photo: torch.Tensor, broad: torch.Tensor | None = None) -> torch.Tensor:
    """(3, H, W) sRGB photo -> the same with its broad brightness divided out, in linear light:
    each pixel times exp(mean - broad log luminance), at most MAX_GAIN either way, so that
    the mean brightness is kept and the material's own detail with it. ``broad``: the
    photo's :func:`broad_log_luminance`, where the caller has it already."""
    if photo.dim() != 3 or photo.shape[0] != 3:
        raise ValueError(f"a photo must be (3, H, W), got {tuple(photo.shape)}")
    broad = broad_log_luminance(photo) if broad is None else broad
    gain = torch.exp(broad.mean() - broad).clamp(1 / MAX_GAIN, MAX_GAIN)
    gain = F.interpolate(gain, size=photo.shape[-2:], mode="bilinear", align_corners=False)[0]
    lin = srgb_to_linear(photo.to(torch.float32).clamp(0, 1))
    return linear_to_srgb((lin * gain).clamp(0, 1)).to(photo.dtype)


def even_light(photo: torch.Tensor, mode: str) -> tuple[torch.Tensor, dict]:
    """``--even-light mode`` on a (3, H, W) sRGB photo: (the photo, evened or not; what was
    measured and done, for the result's record). The broad brightness is read once, for the
    measure and the evening both."""
    if mode not in EVEN_LIGHT_MODES:
        raise ValueError(f"even-light mode must be one of {', '.join(EVEN_LIGHT_MODES)}, not {mode!r}")
    broad = broad_log_luminance(photo)
    unevenness = float(broad.std(unbiased=False))  # light_unevenness's
    evened = mode == "on" or (mode == "auto" and unevenness >= AUTO_UNEVENNESS)
    info = {"mode": mode, "unevenness": round(unevenness, 3), "evened": evened}
    return (even_lighting(photo, broad) if evened else photo), info
