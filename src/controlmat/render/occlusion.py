"""Self-occlusion of the relief: ambient occlusion and sun shadows from the height map.

A relief drawn through its normals alone shades each pixel by its own slope, and that
cannot tell raised from sunk: the relief turned inside out (height 1 - h, slopes negated)
under the light turned 180 degrees about the plane's normal gives the very same image, to
the last bit (measured on the twelve real materials, docs/benchmarks.md). Photos drawn
under lights of any azimuth, as training's are, therefore hide which way the relief goes.
The paper's photos are ray traced (Sec. 6.1), and real ones are photographs: in both the
relief shadows itself, hollows are darker than crests whatever the light's azimuth, and
that breaks the symmetry.

Here the occlusion is horizon based, from the height map in the units its normals imply
(:func:`relief_px`, the paper's displacement factor): along eight azimuths, the steepest
rise seen within ``radius`` pixels (:func:`horizon_tangents`). The environment's light
(diffuse and specular) is scaled by the unoccluded share of the cosine-weighted hemisphere
(:func:`ambient_occlusion`), and each sun by whether it stands above the horizon in its
azimuth (:func:`sun_visibility`, softened over the sun's angular spread). Point lights and
the flash are left unshadowed: a light at the camera casts no visible shadow onto a plane
seen from above. The height is taken as periodic (materials tile).
"""

from __future__ import annotations

import math

import torch

from controlmat.material.maps import relief_depths

#: Eight azimuths, 45 degrees apart, counter-clockwise from +x (x right, y up).
AZIMUTHS = ((1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1))
#: The sharpest sun edge: a sun is faded in over at least this many radians of elevation.
MIN_SOFTNESS = 0.03


def default_radius(width: int) -> int:
    """The reach of the horizon search in pixels: a sixteenth of the width, at least 4."""
    return max(4, width // 16)


def relief_px(height: torch.Tensor, normal: torch.Tensor) -> torch.Tensor:
    """The height (..., 1, H, W) in pixels, scaled so that its slopes best match those of the
    normals (:func:`controlmat.material.maps.relief_depths`, per leading index); zero where
    the height is flat or its slopes run against the normals'."""
    depth = relief_depths(height, normal)
    return (height.to(torch.float64) * depth * height.shape[-1]).to(height.dtype)


def _distances(radius: int) -> list[int]:
    """Steps 1, 2, 3, 4, 6, 8, 11, 16, ... up to ``radius`` (about sqrt(2) apart past 4)."""
    out, r = [], 1.0
    while round(r) <= radius:
        if not out or round(r) != out[-1]:
            out.append(int(round(r)))
        r = r + 1 if r < 4 else r * math.sqrt(2)
    return out


def horizon_tangents(height_px: torch.Tensor, radius: int | None = None) -> torch.Tensor:
    """(..., 8, H, W): along each of :data:`AZIMUTHS`, the tangent of the horizon's elevation
    (the steepest rise (h(p + r d) - h(p)) / (r |d|) over the steps r within ``radius``
    pixels; 0 where nothing rises), from a (..., 1, H, W) height in pixels, wrapping."""
    radius = default_radius(height_px.shape[-1]) if radius is None else radius
    out = []
    for dx, dy in AZIMUTHS:
        length = math.hypot(dx, dy)
        best = torch.zeros_like(height_px)
        for r in _distances(radius):
            # The value at column + r dx, row - r dy (y goes up, rows go down).
            ahead = torch.roll(height_px, shifts=(r * dy, -r * dx), dims=(-2, -1))
            best = torch.maximum(best, (ahead - height_px) / (r * length))
        out.append(best)
    return torch.cat(out, dim=-3)


def ambient_occlusion(tangents: torch.Tensor) -> torch.Tensor:
    """(..., 1, H, W) in [0, 1]: the share of the cosine-weighted hemisphere above the
    horizons (1 - mean of sin^2 of their elevations; 1 on a flat plane)."""
    sin2 = tangents * tangents / (1.0 + tangents * tangents)
    return 1.0 - sin2.mean(dim=-3, keepdim=True)


def sun_visibility(tangents: torch.Tensor, direction: torch.Tensor, spread: float = 0.0) -> torch.Tensor:
    """(..., 1, H, W) in [0, 1]: how much of a sun in world ``direction`` (3,) stands above
    the horizon in its azimuth (interpolated between the two nearest of the eight), faded
    over its angular ``spread`` (at least :data:`MIN_SOFTNESS` radians)."""
    x, y, z = (float(v) for v in direction)
    if z <= 0:
        return torch.zeros_like(tangents[..., :1, :, :])
    elevation = math.atan2(z, math.hypot(x, y))
    sector = (math.atan2(y, x) % (2 * math.pi)) / (math.pi / 4)
    k = int(math.floor(sector)) % 8
    w = sector - math.floor(sector)
    t = (1 - w) * tangents[..., k:k + 1, :, :] + w * tangents[..., (k + 1) % 8:(k + 1) % 8 + 1, :, :]
    soft = max(float(spread), MIN_SOFTNESS)
    return ((elevation - torch.atan(t)) / soft + 0.5).clamp(0.0, 1.0)


__all__ = ["AZIMUTHS", "ambient_occlusion", "default_radius", "horizon_tangents", "relief_px", "sun_visibility"]
