"""What a capture from a first guess inpaints, and the direct estimate blended into it
(both controlmat's, not the paper's).

A capture that starts from a guess at a low start (``--init estimator --start 0.2``) keeps
the guess's layout, but the pixels the guess hides (the tile border band, the user's mask;
set to the latents' mean there) get too little noise to grow texture, and come out flat.
:func:`two_pass`: those are first drawn from ``--inpaint-start`` (higher up, as a capture
from noise draws them), the rest of the guess kept, and then the whole starts at ``--start``.

A diffusion sample draws one material the photo may show; the direct estimator
(models.estimator) gives the posterior mean, which scores lower on squared errors and has
less detail. ``--estimate-blend W`` makes the final maps W x the estimate + (1 - W) x the
diffusion's, per pixel, so that the diffusion keeps its detail and the estimate pulls what
it is unsure of towards the mean. What the model inpaints is the diffusion's alone: the
tile border band of a tileable capture (so that it still tiles: the estimate, read from a
photo that does not tile, would put the seam back) and the user's mask (where the estimate
would copy the highlight or the stain that the mask removes). Between them and the rest the
weight ramps over a few pixels, so the join leaves no step. ``--estimate-maps height=1,metallic=0``
gives some maps a share of their own (:data:`MAP_NAMES`): the estimate and the diffusion
are not the better one on every map alike (bench/studies/blend.py ``--maps``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from controlmat.material.maps import MaterialMaps, renormalize, resize_image, resize_wrapped

#: The maps that ``--estimate-maps`` may give a share of their own.
MAP_NAMES = ("basecolor", "normal", "height", "roughness", "metallic", "opacity")

#: The long side at which the estimator runs for the blend: at a larger output its estimate
#: is upsampled (the diffusion adds the detail; at 4K the estimator's activations would
#: need gigabytes).
MAX_ESTIMATE_PX = 1024


def two_pass(options, has_region: bool) -> bool:
    """Whether the base scale runs the inpainting pass first: a capture from a guess, with
    pixels it hides (a tileable capture, or ``has_region``: a user's mask), and an
    ``inpaint_start`` above ``start``."""
    from controlmat.diffusion.options import GUESS_INITS

    return (options.init in GUESS_INITS and options.inpaint_start is not None
            and options.inpaint_start > (options.start or 1.0) and (options.tileable or has_region))


def fills_border(options) -> bool:
    """Whether a tileable capture's guess and blended estimate are made to tile
    (``--border-fill offset`` or ``photo``, material.tiling): the band is then no hole in them."""
    return bool(options.tileable) and options.border_fill in ("offset", "photo")


def fills_photo(options) -> bool:
    """Whether the model sees the photo made to tile in the band, not a masked band
    (``--border-fill photo``)."""
    return bool(options.tileable) and options.border_fill == "photo"


#: The long side at which the photo's quiet lines are looked for (:func:`photo_cut`).
CUT_PX = 512


def photo_cut(photo: torch.Tensor, options) -> tuple[float, float]:
    """Where the offset fill cuts, as fractions of the height and width: the photo's quiet
    lines (material.tiling.quiet_cut), so that the guess, the estimate and the photo the
    model sees are all cut at the same place, at any size."""
    from controlmat.material.tiling import quiet_cut

    h, w = photo.shape[-2:]
    scale = min(1.0, CUT_PX / max(h, w))
    small = resize_image(photo, max(8, round(w * scale)), max(8, round(h * scale)))
    cy, cx = quiet_cut(small, options.border)
    return cy / small.shape[-2], cx / small.shape[-1]


def cut_at(cut: tuple[float, float], h: int, w: int) -> tuple[int, int]:
    """:func:`photo_cut`'s fractions as the lines of an (h, w) image."""
    return round(cut[0] * h), round(cut[1] * w)


def hides_band(options) -> bool:
    """Whether the guess and the blended estimate leave the tile border band as a hole (a
    tileable capture without a border fill): the means in the guess, no blend there."""
    return bool(options.tileable) and not fills_border(options)


def tiled_guess(maps: MaterialMaps, options, photo: torch.Tensor,
                cut: tuple[float, float] | None = None) -> MaterialMaps:
    """A guess (or the estimate to blend in) as a tileable capture from it starts: made to
    tile by the offset fill (material.tiling) at ``cut`` (:func:`photo_cut`, which a capture
    finds once; unset: found in ``photo``) when :func:`fills_border`; else itself."""
    from controlmat.material.tiling import offset_fill_maps

    if not fills_border(options):
        return maps
    return offset_fill_maps(maps, options.border, cut=cut_at(cut or photo_cut(photo, options), *maps.shape))


def hidden_latent(options, region: torch.Tensor | None, lh: int, lw: int) -> torch.Tensor:
    """(lh, lw) bool: the latent pixels that a capture inpaints (border band, ``region``)."""
    hidden = hidden_pixels(lw, lh, options.tileable, options.border, region)
    return hidden if hidden is not None else torch.zeros(lh, lw, dtype=torch.bool)


def blend_weight(w: int, h: int, weight: float, hidden: torch.Tensor | None, ramp: int) -> torch.Tensor:
    """(1, h, w): ``weight`` everywhere but where ``hidden`` ((h, w) bool: the inpainted
    pixels) is set, with 0 there and a linear ramp over ``ramp`` pixels around it."""
    out = torch.full((1, h, w), float(weight))
    if hidden is None or not hidden.any():
        return out
    # the (chessboard) distance d to the hidden pixels, up to ramp: a pixel at d is covered by
    # the mask and its dilations by d .. ramp pixels, ramp + 1 - d of them
    m = hidden[None, None].float()
    near = m.clone()
    for _ in range(ramp):
        m = F.max_pool2d(m, 3, stride=1, padding=1)
        near = near + m
    return out * ((ramp + 1 - near[0]) / ramp).clamp(0, 1)


def hidden_pixels(w: int, h: int, band: bool, border: float, region: torch.Tensor | None) -> torch.Tensor | None:
    """(h, w) bool: what the capture inpaints, the tile border band (``band``) and the user's region."""
    from controlmat.diffusion.decode import border_mask
    from controlmat.diffusion.regions import region_at

    hidden = border_mask(h, w, border)[0] > 0 if band else None
    if region is not None:
        r = region_at(region.cpu(), w, h)
        hidden = r if hidden is None else hidden | r
    return hidden


def estimate_at(estimator, photo: torch.Tensor, w: int, h: int, options=None, *, upsample: bool = True,
                cut: tuple[float, float] | None = None) -> MaterialMaps:
    """The estimator's maps for ``photo`` at (w, h), read at most MAX_ESTIMATE_PX on the
    long side and upsampled from there (``upsample=False``: left at that size, for
    :func:`blend_estimate` to upsample one map at a time); made to tile (at ``cut``) if
    ``options`` say so (:func:`tiled_guess`)."""
    from controlmat.models.estimator import estimate_maps

    scale = min(1.0, MAX_ESTIMATE_PX / max(w, h))
    ew, eh = max(1, round(w * scale)), max(1, round(h * scale))
    device = next(estimator.parameters()).device
    maps = estimate_maps(estimator, resize_image(photo, ew, eh).float().to(device))
    if options is not None:
        maps = tiled_guess(maps, options, photo, cut)
    if (ew, eh) == (w, h) or not upsample:
        return maps
    wrap = options is not None and fills_border(options)
    return maps.apply(lambda t: fit_to(t, w, h, wrap), renormalize_normal=True)


def fit_to(t: torch.Tensor, w: int, h: int, wrap: bool) -> torch.Tensor:
    """(C, h0, w0) at (w, h): itself, or bilinear, wrapping around the edges only where the
    estimate tiles (made to tile; the photo itself need not)."""
    if t.shape[-2:] == (h, w):
        return t
    return resize_wrapped(t, h, w) if wrap else resize_image(t, w, h)


def map_shares(weight: float, shares: dict[str, float] | None) -> dict[str, float]:
    """Each map's share of the estimate: ``shares`` (--estimate-maps) where it names the
    map, ``weight`` (--estimate-blend) elsewhere."""
    return {n: float((shares or {}).get(n, weight)) for n in MAP_NAMES}


def blend_maps(maps: MaterialMaps, estimate: MaterialMaps, weight: torch.Tensor, *, wrap: bool = False,
               inplace: bool = False, shares: dict[str, float] | None = None) -> MaterialMaps:
    """Per pixel ``weight`` ((1, H, W) in [0, 1]) x ``estimate`` + (1 - weight) x ``maps``,
    each map's weight scaled by its entry in ``shares`` (1 where it names none); the normals
    renormalised, the heights (each in [0, 1]) blended as they are. A map whose share is 0
    is ``maps``' own. An estimate of another size is upsampled one map at a time
    (:func:`fit_to`), and ``inplace`` mixes it into ``maps``' own tensors: at 4K a whole
    upsampled estimate and a second set of maps would be gigabytes."""
    import dataclasses

    h, w = maps.shape
    scale = map_shares(1.0, shares)

    def mix(a: torch.Tensor, b: torch.Tensor, share: float) -> torch.Tensor:
        b, wt = fit_to(b, w, h, wrap).to(a.dtype), (weight * share).to(a.dtype)
        return a.lerp_(b, wt) if inplace else torch.lerp(a, b, wt)

    out = {n: mix(getattr(maps, n), getattr(estimate, n), scale[n])
           for n in MAP_NAMES if n != "normal" and scale[n] > 0}
    if scale["normal"] > 0:
        normal = estimate.normal if estimate.shape == (h, w) else renormalize(fit_to(estimate.normal, w, h, wrap))
        out["normal"] = renormalize(mix(maps.normal, normal, scale["normal"]))
    top = float(weight.max())
    meta = {**maps.meta, "estimate_blend": round(top, 4)}
    if shares:
        meta["estimate_blend"] = {n: round(top * v, 4) for n, v in scale.items()}
    return dataclasses.replace(maps, **out, meta=meta)


def blend_estimate(maps: MaterialMaps, estimate: MaterialMaps | None, weight: float, *, hide_band: bool = False,
                   border: float = 1 / 16, region: torch.Tensor | None = None, wrap: bool = False,
                   inplace: bool = False, shares: dict[str, float] | None = None) -> MaterialMaps:
    """A capture's ``maps`` with ``estimate`` (:func:`estimate_at`, at the maps' size or read
    smaller) blended in at ``weight`` (or, per map, at its entry in ``shares``,
    :func:`map_shares`) outside what was inpainted (see the module: the tile border band when
    ``hide_band``, :func:`hides_band`; the ``region``), through :func:`blend_maps` (``wrap``,
    ``inplace``); ``maps`` itself where every share is 0. No ``shares`` (None or empty): every
    map at ``weight``."""
    per_map = map_shares(weight, shares)
    if max(per_map.values()) <= 0:
        return maps
    w, h = maps.shape[::-1]
    ramp = max(2, round(max(w, h) / 128))
    hidden = hidden_pixels(w, h, hide_band, border, region)
    if not shares:  # one share for every map: the weight itself
        return blend_maps(maps, estimate, blend_weight(w, h, weight, hidden, ramp), wrap=wrap, inplace=inplace)
    return blend_maps(maps, estimate, blend_weight(w, h, 1.0, hidden, ramp), wrap=wrap, inplace=inplace,
                      shares=per_map)
