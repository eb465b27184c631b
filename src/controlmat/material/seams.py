"""How well a map tiles: the step across its tile border (:func:`seam_score`), the steps
across a patch grid (:func:`patch_seam_score`), and whether the band along the border is as
sharp as the rest (:func:`band_sharpness`). Low in the package's layers, so that reading a
material (material.info), capturing one and evaluating one all score it the same way.
"""

from __future__ import annotations

import torch

#: The tileable capture regenerates a border band of this fraction of each side (Sec. 5.2).
BAND_FRACTION = 1 / 16
#: band_sharpness leaves this share of the busiest tiles out of each side (an object's edges)
BAND_TRIM = 0.1


def border_band(height: int, width: int, fraction: float = BAND_FRACTION) -> tuple[int, int]:
    """Rows and columns of the inpainting border band on each side (at least 1)."""
    return max(1, round(height * fraction)), max(1, round(width * fraction))


def seam_score(image: torch.Tensor, period: int = 1) -> float:
    """How visible the tiling seam of a (C, H, W) or (B, C, H, W) image is; 1.0 = none.

    The mean absolute difference between neighbouring pixels across the tile borders
    (last column against first, last row against first), over the same quantity between
    neighbours everywhere else. A periodic 256² noise scores about 1.04; one image's score
    is noisy, so judge a mean over many images and maps.

    ``period`` > 1 compares the border only with the interior lines at the same phase of a
    ``period``-pixel grid (lines between pixel c - 1 and c with c a multiple of ``period``):
    a decoder with an 8-pixel block structure (f = 8) draws a slightly larger step at every
    block boundary, and the tile border is always one; ``period=8`` asks whether the border
    is worse than the other block boundaries.
    """
    h, w = image.shape[-2:]
    cols = torch.arange(1, w) % period == 0 if period > 1 else slice(None)
    rows = torch.arange(1, h) % period == 0 if period > 1 else slice(None)
    inner, n_inner, border, n_border = 0.0, 0, 0.0, 0
    for x in image.reshape(-1, h, w):  # one channel at a time: at 4K a map in float64 is 400 MB
        x = x.to(torch.float64)
        inner_x = (x[:, 1:] - x[:, :-1]).abs()[:, cols]
        inner_y = (x[1:, :] - x[:-1, :]).abs()[rows, :]
        inner, n_inner = inner + float(inner_x.sum() + inner_y.sum()), n_inner + inner_x.numel() + inner_y.numel()
        border += float((x[:, 0] - x[:, -1]).abs().sum() + (x[0, :] - x[-1, :]).abs().sum())
        n_border += h + w
    if n_inner == 0:
        raise ValueError(f"an image of {(h, w)} has no interior lines at period {period}")
    interior, border = inner / n_inner, border / n_border
    if interior < 1e-12:
        return 1.0 if border < 1e-12 else float("inf")
    return border / interior


def patch_seam_score(image: torch.Tensor, patch: int) -> float:
    """The same ratio at the internal borders of a ``patch``-pixel grid (patched diffusion
    or decoding seams): differences across the grid lines over those elsewhere."""
    x = image.to(torch.float64)
    dx = (x[..., :, 1:] - x[..., :, :-1]).abs()
    dy = (x[..., 1:, :] - x[..., :-1, :]).abs()
    cols = torch.arange(1, x.shape[-1]) % patch == 0  # difference between col c-1 and c
    rows = torch.arange(1, x.shape[-2]) % patch == 0
    on = torch.cat([dx[..., :, cols].reshape(-1), dy[..., rows, :].reshape(-1)])
    off = torch.cat([dx[..., :, ~cols].reshape(-1), dy[..., ~rows, :].reshape(-1)])
    if on.numel() == 0:
        return 1.0
    return float(on.mean() / off.mean().clamp_min(1e-12))


def abs_laplacian(c: torch.Tensor) -> torch.Tensor:
    """|4-neighbour Laplacian| of an (H, W) image, periodic (the tile's wrap counts)."""
    return (4 * c - c.roll(1, -1) - c.roll(-1, -1) - c.roll(1, -2) - c.roll(-1, -2)).abs_()


def band_sharpness(image: torch.Tensor, fraction: float = BAND_FRACTION) -> float:
    """How much detail the band along the tile border holds against the rest; 1.0 = as much.

    The absolute Laplacian (4-neighbour, periodic, so the tile's wrap counts) is averaged
    over square tiles of the band's width; the mean over the band's tiles (within
    ``fraction`` of each side) is set over the mean over the tiles inside, each side with
    its busiest :data:`BAND_TRIM` of tiles left out. A seam score only sees the step across
    the border, so a border band inpainted as a smooth blur scores as better than seamless
    there; this sees the blur. A real texture scores about 1, a blurred band well below
    (0.47-0.61 on early tileable captures).

    Why the busiest tiles are left out: an object in the middle of a plain ground (a sign on
    a plate) puts its edges inside, where the tileable capture keeps it (material.tiling),
    and a plain mean counts those edges as the texture's detail, so that a band of ground
    as sharp as the ground read as blurred (bench/studies/decal_cut.py --captures, the
    validation photos with a decal painted over their middle: a plain paper's bands 0.73 /
    0.79 / 0.80 by plain means, 0.90 / 0.91 / 1.01 trimmed). Trimmed, a texture's own maps
    and a band blurred all along read as by plain means (docs/experiments.md, 2026-12-25),
    and a median tile, which reads the object as well, is more at the mercy of where a
    periodic pattern's quiet phase falls.
    """
    x = image if image.dim() > 2 else image[None]
    h, w = x.shape[-2:]
    by, bx = border_band(h, w, fraction)
    if h <= 2 * by or w <= 2 * bx:
        raise ValueError(f"an image of {h}x{w} has no interior inside a border band of {by}x{bx}")
    lap = torch.zeros(h, w, dtype=torch.float64)
    channels = x.reshape(-1, h, w)
    for c in channels:  # one channel at a time: at 4K a map in float64 is 400 MB
        lap += abs_laplacian(c.to(torch.float64))
    # rolled so that the band is the first 2 by rows and 2 bx columns, then tiled; a tile
    # that the band's edge crosses (a side not a multiple of the band) counts as two parts
    lap = lap.roll((by, bx), (0, 1))
    iy, ix = torch.arange(h) // by, torch.arange(w) // bx
    ny, nx = int(iy[-1]) + 1, int(ix[-1]) + 1
    band = (torch.arange(h) < 2 * by)[:, None] | (torch.arange(w) < 2 * bx)[None, :]
    tile = ((band.long() * ny + iy[:, None]) * nx + ix[None, :]).flatten()
    sums = torch.bincount(tile, weights=lap.flatten(), minlength=2 * ny * nx)
    counts = torch.bincount(tile, minlength=2 * ny * nx)
    means = sums / counts.clamp_min(1)

    def trimmed(part: slice) -> float:
        v = means[part][counts[part] > 0].sort().values
        return float(v[: max(1, round((1 - BAND_TRIM) * v.numel()))].mean())

    inside, border = trimmed(slice(0, ny * nx)), trimmed(slice(ny * nx, None))
    if inside < 1e-12:
        return 1.0 if border < 1e-12 else float("inf")
    return border / inside


def tiling_scores(maps) -> dict[str, dict[str, float]]:
    """How a tileable result tiles, per map that tiling shows (basecolor, normal, height):
    the 2x2 tiling's seam score (1.0 = none) and the border band's sharpness (1.0 = as much
    detail as inside; material.seams); material.json and the capture line report them."""
    chosen = {"basecolor": maps.basecolor, "normal": maps.normal, "height": maps.height}
    return {"seam": {k: round(seam_score(v), 3) for k, v in chosen.items()},
            "band": {k: round(band_sharpness(v), 3) for k, v in chosen.items()}}
