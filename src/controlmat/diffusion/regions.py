"""A user's inpainting region (the paper's mask, Sec. 3.2 and 5.2, given by hand rather than
for the tile border): checked against the photo, and resampled to each scale of the
multiscale ladder and to the latent grid."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from controlmat.errors import InputError


def region_at(region: torch.Tensor, w: int, h: int) -> torch.Tensor:
    """An (H, W) bool mask at (w, h): a pixel is in it where any of the source pixels it
    covers is (area resampling above 0), so a thin mark (a cable, a scratch) survives the
    multiscale ladder's small scales."""
    if tuple(region.shape) == (h, w):
        return region
    return F.interpolate(region[None, None].float(), size=(h, w), mode="area")[0, 0] > 0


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
