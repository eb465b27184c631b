"""How strongly a material draws its relief and its roughness, and how much of its height
it reads from the photo's brightness (controlmat's, not the paper's).

:func:`photo_height` adds the photo's luminance to a capture's height (a capture that does
not tile; see its docstring). :func:`with_strength` scales a capture's relief and pulls its
roughness towards a neutral constant:

- relief ``a``: the height's spread about its mean and the normals' slopes both scaled by
  ``a`` (a normal (x, y, z) has slopes -(x, y) / z, so it becomes (a x, a y, z),
  renormalised): the material as if its relief were ``a`` times as deep, its normals still
  those of its height. 1 keeps it, 0 makes it flat.
- roughness ``b``: r -> c + b (r - c) with c = :data:`NEUTRAL_ROUGHNESS`, 0.5, the trivial
  baseline's constant. 1 keeps it, 0 is the constant.

:func:`floor_metallic` draws no faint metal: a capture's or a generation's metalness below
a floor is taken for noise and made 0 (a network decodes a non-metal at a few hundredths
here and there, and a metal is 1: PBR metalness is rarely in between).

Why a capture may want less than 1: a guess that is only weakly correlated with the truth
has a lower error drawn fainter (the least-squares factor of a guess g about a constant c is
cov(g - c, t - c) / var(g - c), which is below 1 when the correlation is weak), so a model
that reads little relief or roughness from a photo does better, on average, to draw less of
it. The factors a model recommends are chosen on the validation materials
(bench/studies/strength.py); a user who wants the model's full relief gives 1.
"""

from __future__ import annotations

import dataclasses

import torch

from controlmat.errors import InputError
from controlmat.material.maps import MaterialMaps
from controlmat.material.relief import renormalize

#: The roughness that :func:`with_strength` pulls towards (the trivial baseline's constant).
NEUTRAL_ROUGHNESS = 0.5


#: Metalness below the first value is noise and becomes 0; above the second it is kept;
#: between, m -> m s(m) with s the smoothstep from 0 to 1 over the two, which is continuous
#: and monotone, so no contour is drawn where it crosses them. On the 24 validation
#: materials v0.7's captures hold up to 0.18 on non-metals (metallic RMSE 1.038x trivial's,
#: 1.000x floored; the renderings unchanged).
METAL_FLOOR = (0.1, 0.3)


def check_strength(name: str, value: float | None) -> None:
    """InputError unless ``value`` (a relief or roughness factor, a photo height weight) is None or in [0, 1]."""
    if value is not None and not 0 <= value <= 1:
        raise InputError(f"{name} must be between 0 and 1, got {value}")


def scale_relief(normal: torch.Tensor, height: torch.Tensor, factor: float) -> tuple[torch.Tensor, torch.Tensor]:
    """(normal, height) of a relief ``factor`` times as deep: the normals' slopes and the
    height's spread about its mean (per material of a batch) scaled by ``factor``."""
    mean = height.mean(dim=(-3, -2, -1), keepdim=True)
    height = (height - mean).mul_(factor).add_(mean)
    normal = normal.clone()
    normal[..., :2, :, :] *= factor
    return renormalize(normal), height


def photo_height(height: torch.Tensor, photo: torch.Tensor, weight: float) -> torch.Tensor:
    """``height`` (1, H, W) with the photo's linear luminance added at ``weight`` of the
    height's own spread: h + weight x std(h) / std(L) x (L - mean L), moved back into [0, 1]
    (the lowest to 0, the highest to 1) where it leaves it. The photo (3, h, w) sRGB is
    resized to the height's size. On real materials a photo's brightness follows the relief
    (cavities are darker, and so, more often than not, are the grooves' colours: the
    training materials' albedo and height correlate at a median of 0.16), more than a weak
    model's height does: bench/studies/strength.py measures it."""
    from controlmat.material.maps import resize_image, srgb_to_linear

    if weight == 0:
        return height
    ph = resize_image(photo.to(height.dtype), height.shape[-1], height.shape[-2])
    lum = srgb_to_linear(ph.clamp(0, 1))
    lum = (0.2126 * lum[0] + 0.7152 * lum[1] + 0.0722 * lum[2])[None]
    lum = lum - lum.mean()
    sl, sh = float(lum.std()), float(height.std())
    if sl < 1e-8 or sh < 1e-8:  # a flat photo or a flat height: nothing to scale by
        return height
    out = height + (weight * sh / sl) * lum
    lo, hi = float(out.min()), float(out.max())
    if lo < 0 or hi > 1:
        out = (out - lo) / max(hi - lo, 1e-8)
    return out


def with_strength(maps: MaterialMaps, *, relief: float = 1.0, roughness: float = 1.0) -> MaterialMaps:
    """``maps`` with its relief scaled by ``relief`` and its roughness pulled towards
    :data:`NEUTRAL_ROUGHNESS` by ``1 - roughness`` (module docstring); the same object when
    both are 1. The meta records the factors under "strength"."""
    check_strength("the relief strength", relief)
    check_strength("the roughness strength", roughness)
    if relief == 1 and roughness == 1:
        return maps
    new = {}
    if relief != 1:
        new["normal"], new["height"] = scale_relief(maps.normal, maps.height, relief)
    if roughness != 1:
        new["roughness"] = (maps.roughness - NEUTRAL_ROUGHNESS).mul_(roughness).add_(NEUTRAL_ROUGHNESS)
    meta = {**maps.meta, "strength": {"relief": relief, "roughness": roughness}}
    return dataclasses.replace(maps, **new, meta=meta)


def floor_metallic(maps: MaterialMaps, floor: tuple[float, float] = METAL_FLOOR) -> MaterialMaps:
    """``maps`` with its faint metalness made 0 (:data:`METAL_FLOOR`: below ``floor[0]``
    0, above ``floor[1]`` kept, a smooth monotone ramp between)."""
    lo, hi = floor
    s = ((maps.metallic - lo) / (hi - lo)).clamp_(0, 1)
    ramp = (3 - 2 * s).mul_(s).mul_(s)  # the smoothstep, in place: at 4K each map-sized temporary is 64 MB
    return dataclasses.replace(maps, metallic=ramp.mul_(maps.metallic))


def finish_maps(maps: MaterialMaps, options) -> MaterialMaps:
    """A capture's or a generation's last step, by its resolved sampling options (their
    ``relief``, ``roughness_strength`` and ``metal_floor``): :func:`with_strength`, then
    :func:`floor_metallic` unless ``metal_floor`` is False (``--no-metal-floor``)."""
    maps = with_strength(maps, relief=options.relief, roughness=options.roughness_strength)
    return floor_metallic(maps) if options.metal_floor else maps
