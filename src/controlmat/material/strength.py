"""How strongly a material draws its relief and its roughness (controlmat's, not the paper's).

:func:`with_strength` scales a capture's relief and pulls its roughness towards a neutral
constant:

- relief ``a``: the height's spread about its mean and the normals' slopes both scaled by
  ``a`` (a normal (x, y, z) has slopes -(x, y) / z, so it becomes (a x, a y, z),
  renormalised): the material as if its relief were ``a`` times as deep, its normals still
  those of its height. 1 keeps it, 0 makes it flat.
- roughness ``b``: r -> c + b (r - c) with c = :data:`NEUTRAL_ROUGHNESS`, 0.5, the trivial
  baseline's constant. 1 keeps it, 0 is the constant.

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


def check_strength(name: str, value: float | None) -> None:
    """InputError unless ``value`` (a relief or roughness factor) is None or in [0, 1]."""
    if value is not None and not 0 <= value <= 1:
        raise InputError(f"{name} must be between 0 (flat / constant) and 1 (as drawn), got {value}")


def scale_relief(normal: torch.Tensor, height: torch.Tensor, factor: float) -> tuple[torch.Tensor, torch.Tensor]:
    """(normal, height) of a relief ``factor`` times as deep: the normals' slopes and the
    height's spread about its mean (per material of a batch) scaled by ``factor``."""
    mean = height.mean(dim=(-3, -2, -1), keepdim=True)
    height = (height - mean).mul_(factor).add_(mean)
    normal = normal.clone()
    normal[..., :2, :, :] *= factor
    return renormalize(normal), height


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
