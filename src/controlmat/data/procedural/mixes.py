"""Data mixes: how a dataset draws its materials from the recipes.

Mix 1 (the default, and what every dataset before it holds) draws a category uniformly and
keeps each recipe's own levels. Those levels are darker, rougher, bumpier and more rarely
metallic than real materials (docs/benchmarks.md, "Training data"), and they come with the
category, so a network can guess them from the layout instead of reading them from the photo.

Mix 2 draws the metal category four times as often (17-20% metal pixels in bench/data.py's
draws, the real set's 17%), then redraws each sample's overall levels independently of its category, before the
photo is rendered from the result:

- basecolor: a gain that brings the mean luminance to a draw from U(0.15, 0.80) (gain kept
  within [0.5, 2.5]), and a chroma scale from U(0.5, 1.5) about the luminance;
- roughness: the mean moved to a draw from U(0.10, 0.90), the spread about it scaled by
  U(0.5, 1.25);
- relief: the normals' slopes scaled by U(0.35, 1.0), the same as a recipe depth scaled by
  that factor (the height map, normalised to [0, 1], is unchanged).

Mix 3 is mix 1 with the relief widened: each sample's normals' slopes are scaled by a
log-uniform draw from RELIEF_WIDE, (0.5, 4.0), the same as its recipe depth scaled by that
factor (the height map, normalised to [0, 1], is unchanged). The recipes' depths reach 0.04
(bark) and most are at or below 0.03, while rock walls and rough masonry have a relief of a
tenth of the texture's width and more (depth 0.10: the height range spans 51 px of a 512-px
texture); mix 3 covers 0.001 to 0.16, so that a network sees such strong shading. Category
and other levels are mix 1's, and the draw comes after the recipe's, so a mix-3 sample has
the same layout, colours and roughness as the mix-1 sample of the same seed and index.

Mix 4 is mix 3 with one more category, ``rock`` (recipes.rock): natural rock faces whose
relief is large and irregular (folds, flaking facets, layered ledges), as the real rock wall
of the evaluation set is. Mix 3's stronger relief was all the recipes' own shapes scaled
(bricks, paving, leather grain); the small VAE learnt from it to keep edges and kept
flattening the rock's irregular relief to a tenth of its slope, while the same VAE trained
on such relief keeps it (docs/benchmarks.md, "VAE reconstruction"). The
category is drawn uniformly from all 14, then the relief is widened as in mix 3.

The layouts, patterns and captions are the recipes' own. A mix is recorded in dataset.json;
mix 1 draws nothing more from a sample's generator, so its samples stay bit-identical.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import torch

from controlmat.data.procedural.recipes import ALL_CATEGORIES, CATEGORIES
from controlmat.material.maps import MaterialMaps
from controlmat.render.tonemap import luminance

METAL_WEIGHT = 4.0
ALBEDO_LUMINANCE = (0.15, 0.80)
ALBEDO_GAIN = (0.5, 2.5)
CHROMA = (0.5, 1.5)
ROUGHNESS_MEAN = (0.10, 0.90)
ROUGHNESS_SPREAD = (0.5, 1.25)
RELIEF = (0.35, 1.0)
RELIEF_WIDE = (0.5, 4.0)  # mix 3, log-uniform


def check_mix(mix: int) -> int:
    from controlmat.errors import InputError

    if mix not in MIXES:
        raise InputError(f"--mix must be one of {', '.join(map(str, MIXES))}, got {mix}")
    return mix


def recorded_mix(dataset_doc: dict) -> int:
    """The mix a dataset.json records; datasets made before mixes are mix 1."""
    return int(dataset_doc.get("mix", 1))


def mix_categories(mix: int) -> tuple[str, ...]:
    """The categories a mix draws from: the original 13, and the rock too for mix 4."""
    return MIX_SPECS[mix].categories


def mix_levels(m: MaterialMaps, g: torch.Generator, mix: int) -> tuple[MaterialMaps, dict | None]:
    """What a mix does to a recipe's material after the recipe's own draws: mix 2 redraws
    its levels, mixes 3 and 4 widen its relief, mix 1 draws nothing (its samples stay as
    they were). Returns the material and the draws (None for mix 1), for the metadata."""
    after = MIX_SPECS[mix].after
    return after(m, g) if after is not None else (m, None)


def draw_category(categories: tuple[str, ...], g: torch.Generator, mix: int = 1) -> str:
    """A sample's category: uniform for mixes 1, 3 and 4; for mix 2, metal METAL_WEIGHT times as likely."""
    metal_weight = MIX_SPECS[mix].metal_weight
    if metal_weight == 1.0:
        return categories[int(torch.randint(0, len(categories), (), generator=g))]
    weights = torch.tensor([metal_weight if c == "metal" else 1.0 for c in categories], dtype=torch.float64)
    return categories[int(torch.multinomial(weights, 1, generator=g))]


def _u(g: torch.Generator, lo_hi: tuple[float, float]) -> float:
    lo, hi = lo_hi
    return lo + (hi - lo) * float(torch.rand((), generator=g))


def redraw_levels(m: MaterialMaps, g: torch.Generator) -> tuple[MaterialMaps, dict]:
    """Mix 2's new overall levels for one material (see the module's docstring); returns the
    material and the draws, for the sample's metadata."""
    target, chroma = _u(g, ALBEDO_LUMINANCE), _u(g, CHROMA)
    r_mean, r_spread, relief = _u(g, ROUGHNESS_MEAN), _u(g, ROUGHNESS_SPREAD), _u(g, RELIEF)
    lum = luminance(m.basecolor)
    gain = min(max(target / max(float(lum.mean()), 1e-4), ALBEDO_GAIN[0]), ALBEDO_GAIN[1])
    base = ((lum + chroma * (m.basecolor - lum)) * gain).clamp(0, 1)
    rough = m.roughness
    rough = (r_mean + r_spread * (rough - rough.mean())).clamp(0.02, 1)
    normal = scale_relief(m.normal, relief)
    draws = {"albedo_luminance": round(target, 4), "chroma": round(chroma, 4), "roughness_mean": round(r_mean, 4),
             "roughness_spread": round(r_spread, 4), "relief": round(relief, 4), "albedo_gain": round(gain, 4)}
    return dataclasses.replace(m, basecolor=base, roughness=rough, normal=normal), draws


def scale_relief(normal: torch.Tensor, factor: float) -> torch.Tensor:
    """(..., 3, H, W) unit normals whose slopes are ``factor`` times as steep: the normals of
    the same height map at ``factor`` times its depth."""
    out = torch.cat([normal[..., :2, :, :] * factor, normal[..., 2:, :, :]], dim=-3)
    return out / out.norm(dim=-3, keepdim=True).clamp_min(1e-8)


def widen_relief(m: MaterialMaps, g: torch.Generator) -> tuple[MaterialMaps, dict]:
    """Mix 3's relief for one material (see the module's docstring); returns the material
    and the draw, for the sample's metadata."""
    lo, hi = RELIEF_WIDE
    factor = lo * (hi / lo) ** float(torch.rand((), generator=g))
    return dataclasses.replace(m, normal=scale_relief(m.normal, factor)), {"relief": round(factor, 4)}


@dataclasses.dataclass(frozen=True)
class MixSpec:
    """What makes a mix: the categories it draws from, how much likelier the metal is, and
    the draw after the recipe's (None: the recipe's material as it is)."""

    categories: tuple[str, ...]
    after: Callable[[MaterialMaps, torch.Generator], tuple[MaterialMaps, dict]] | None = None
    metal_weight: float = 1.0


MIX_SPECS: dict[int, MixSpec] = {
    1: MixSpec(CATEGORIES),
    2: MixSpec(CATEGORIES, redraw_levels, METAL_WEIGHT),
    3: MixSpec(CATEGORIES, widen_relief),
    4: MixSpec(ALL_CATEGORIES, widen_relief),
}
MIXES = tuple(MIX_SPECS)
