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
weight ramps over a few pixels, so the join leaves no step.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from controlmat.material.maps import MaterialMaps, renormalize, resize_image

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


def hidden_pixels(w: int, h: int, tileable: bool, border: float, region: torch.Tensor | None) -> torch.Tensor | None:
    """(h, w) bool: what the capture inpaints, the tile border band and the user's region."""
    from controlmat.diffusion.decode import border_mask
    from controlmat.diffusion.regions import region_at

    hidden = border_mask(h, w, border)[0] > 0 if tileable else None
    if region is not None:
        r = region_at(region.cpu(), w, h)
        hidden = r if hidden is None else hidden | r
    return hidden


def estimate_at(estimator, photo: torch.Tensor, w: int, h: int) -> MaterialMaps:
    """The estimator's maps for ``photo`` at (w, h), read at most MAX_ESTIMATE_PX on the
    long side and upsampled from there."""
    from controlmat.models.estimator import estimate_maps

    scale = min(1.0, MAX_ESTIMATE_PX / max(w, h))
    ew, eh = max(1, round(w * scale)), max(1, round(h * scale))
    device = next(estimator.parameters()).device
    maps = estimate_maps(estimator, resize_image(photo, ew, eh).float().to(device))
    if (ew, eh) == (w, h):
        return maps
    # upsampled without wrapping around: the photo, and so the estimate, need not tile
    return maps.apply(lambda t: resize_image(t, w, h), renormalize_normal=True)


def blend_maps(maps: MaterialMaps, estimate: MaterialMaps, weight: torch.Tensor) -> MaterialMaps:
    """Per pixel ``weight`` ((1, H, W) in [0, 1]) x ``estimate`` + (1 - weight) x ``maps``;
    the normals renormalised, the heights (each in [0, 1]) blended as they are."""
    import dataclasses

    def mix(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        return b.to(a.dtype) * weight.to(a.dtype) + a * (1 - weight.to(a.dtype))

    names = ("basecolor", "height", "roughness", "metallic", "opacity")
    out = {n: mix(getattr(maps, n), getattr(estimate, n)) for n in names}
    out["normal"] = renormalize(mix(maps.normal, estimate.normal))
    meta = {**maps.meta, "estimate_blend": round(float(weight.max()), 4)}
    return dataclasses.replace(maps, **out, meta=meta)


def blend_estimate(maps: MaterialMaps, estimate: MaterialMaps | None, weight: float, *, tileable: bool = False,
                   border: float = 1 / 16, region: torch.Tensor | None = None) -> MaterialMaps:
    """A capture's ``maps`` with ``estimate`` (:func:`estimate_at` at the maps' size) blended
    in at ``weight`` outside what was inpainted (see the module); ``maps`` itself at weight 0."""
    if weight <= 0:
        return maps
    w, h = maps.shape[::-1]
    ramp = max(2, round(max(w, h) / 128))
    return blend_maps(maps, estimate, blend_weight(w, h, weight, hidden_pixels(w, h, tileable, border, region), ramp))
