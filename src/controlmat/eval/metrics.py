"""Metrics of the paper's evaluation (Sec. 6) and of DESIGN.md.

For now: the seam score (DESIGN.md, "Evaluation").
"""

from __future__ import annotations

import torch


def seam_score(image: torch.Tensor) -> float:
    """How visible the tiling seam of a (C, H, W) or (B, C, H, W) image is; 1.0 = none.

    The mean absolute difference between neighbouring pixels across the tile borders
    (last column against first, last row against first), over the same quantity between
    neighbours everywhere else. A periodic 256² noise scores about 1.04; one image's score
    is noisy, so judge a mean over many images and maps.
    """
    x = image.to(torch.float64)
    inner_x = (x[..., :, 1:] - x[..., :, :-1]).abs()
    inner_y = (x[..., 1:, :] - x[..., :-1, :]).abs()
    border_x = (x[..., :, 0] - x[..., :, -1]).abs()
    border_y = (x[..., 0, :] - x[..., -1, :]).abs()
    interior = (inner_x.sum() + inner_y.sum()) / (inner_x.numel() + inner_y.numel())
    border = (border_x.sum() + border_y.sum()) / (border_x.numel() + border_y.numel())
    if float(interior) < 1e-12:
        return 1.0 if float(border) < 1e-12 else float("inf")
    return float(border / interior)
