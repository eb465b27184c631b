"""A user's inpainting region (the paper's mask, Sec. 3.2 and 5.2, given by hand rather than
for the tile border): checked against the photo, and resampled to each scale of the
multiscale ladder and to the latent grid."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from controlmat.errors import InputError
from controlmat.material.maps import resize_image, resize_wrapped


def region_at(region: torch.Tensor, w: int, h: int) -> torch.Tensor:
    """An (H, W) bool mask at (w, h): a pixel is in it where any of the source pixels it
    covers is (area resampling above 0), so a thin mark (a cable, a scratch) survives the
    multiscale ladder's small scales."""
    if tuple(region.shape) == (h, w):
        return region
    return F.interpolate(region[None, None].float(), size=(h, w), mode="area")[0, 0] > 0


#: The long side of the grid on which :func:`fill_from_around` solves (a smooth field).
FILL_PX = 64


def fill_from_around(image: torch.Tensor, known: torch.Tensor, periodic: bool) -> torch.Tensor:
    """(C, H, W) ``image`` where ``known`` ((H, W) bool) is set, carried smoothly into the
    rest: the membrane (harmonic) interpolant of its values around the rest, as Poisson image
    editing (Perez et al. 2003) fills a hole, solved on a grid of FILL_PX on the long side
    (Jacobi iterations, wrapping around where the image tiles) and upsampled; only the
    unknown pixels are to be taken from it (:func:`fill_region`). Zero if nothing is known."""
    h, w = image.shape[-2:]
    if not known.any():
        return torch.zeros_like(image)
    scale = min(1.0, FILL_PX / max(h, w))
    gh, gw = max(1, round(h * scale)), max(1, round(w * scale))
    k = F.adaptive_avg_pool2d(known[None, None].float(), (gh, gw))[0]
    v = F.adaptive_avg_pool2d((image.float() * known)[None], (gh, gw))[0] / k.clamp_min(1e-6)
    fixed = k >= 0.5
    if not fixed.any():
        fixed = k > 0
    x = torch.where(fixed, v, v[fixed.expand_as(v)].view(len(v), -1).mean(1).view(-1, 1, 1))
    for _ in range(4 * (gh + gw)):  # a hole's fill settles within a few times its width
        p = F.pad(x[None], (1, 1, 1, 1), mode="circular" if periodic else "replicate")[0]
        avg = (p[:, :-2, 1:-1] + p[:, 2:, 1:-1] + p[:, 1:-1, :-2] + p[:, 1:-1, 2:]) / 4
        x = torch.where(fixed, v, avg)
    return (resize_wrapped(x, h, w) if periodic else resize_image(x, w, h)).to(image.dtype)


def fill_region(photo: torch.Tensor, region: torch.Tensor | None, periodic: bool) -> torch.Tensor:
    """``photo`` as a capture reads it under a user's mask: the ``region`` ((H, W) bool)
    filled from around it (:func:`fill_from_around`), which does not read the region's own
    pixels; the photo itself without one. The estimator and the global condition see the
    whole photo, the first guess's encoder and the condition's resampling see past the
    region's edge: what the mask hides (a highlight, a stain) would otherwise bleed into the
    maps all around it, and into their levels (a masked highlight read as gloss
    everywhere)."""
    if region is None:
        return photo
    return torch.where(region, fill_from_around(photo, ~region, periodic), photo)


def check_region(mask: torch.Tensor, photo: torch.Tensor) -> torch.Tensor:
    """A user's inpainting mask ((H, W) or (1, H, W), white = regenerate, any size of the
    photo's aspect ratio) as an (H, W) bool mask at the photo's size; InputError when it
    is empty, covers everything, or has another shape."""
    if mask.dim() == 3 and mask.shape[0] == 1:
        mask = mask[0]
    if mask.dim() != 2:
        raise InputError(f"a mask must be (H, W) or (1, H, W), got {tuple(mask.shape)}")
    (H, W), (mh, mw) = photo.shape[-2:], mask.shape
    if abs(mw / mh - W / H) > 0.01 * W / H:
        raise InputError(f"the mask ({mw}x{mh}) and the photo ({W}x{H}) have other aspect ratios; draw the mask "
                         "over the photo itself")
    region = F.interpolate(mask[None, None].float(), size=(H, W), mode="bilinear", align_corners=False)[0, 0] > 0.5
    if not region.any():
        raise InputError("the mask is empty (no white pixel): white marks the region to regenerate")
    if region.all():
        raise InputError("the mask is white everywhere: nothing of the photo would be kept; mark only the region "
                         "to regenerate")
    return region
