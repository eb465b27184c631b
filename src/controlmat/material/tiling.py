"""Making an image or a material tile: the offset fill (controlmat's, not the paper's).

A tileable capture regenerates a border band of the photo (Sec. 5.2). Where it starts from a
first guess read from the photo, the band's guess cannot be the photo's own border, which
does not tile. :func:`offset_fill` gives the band texture that does: the image rolled on each
axis (an artist's "offset" filter), so that what lands on the border is a line from its
middle, which continues across the wrap, cross-faded into the image over the band. The roll
puts on the border a line where the image has no edge (:func:`quiet_cut`: at an edge, such
as a grout line of tiles, the wrap would step as hard as the edge). The fade keeps the
detail's contrast: the mix of the two textures' deviations from their local means is scaled
back to the deviation they had (as histogram-preserving blending does for two unrelated
textures, whose mix at half weight each loses 1 - 1/sqrt(2) of it), so that the band is as
sharp as the rest, not a blur of two. The interior is the image itself.
:func:`offset_fill_maps` does the same to every map of a material, with one cut.
"""

from __future__ import annotations

import torch

from controlmat.material.relief import renormalize
from controlmat.material.seams import border_band

#: The most the fill strengthens the mixed detail (where the local deviation is near 0).
MAX_GAIN = 2.0


def _local_mean(x: torch.Tensor, radius: int, dim: int) -> torch.Tensor:
    """A box blur of (..., H, W) ``x`` along ``dim`` (-1 or -2), wrapping around."""
    if radius < 1:
        return x
    k = 2 * radius + 1
    pad = torch.cat([x.narrow(dim, x.shape[dim] - radius, radius), x, x.narrow(dim, 0, radius)], dim=dim)
    c = pad.cumsum(dim)
    c = torch.cat([torch.zeros_like(c.narrow(dim, 0, 1)), c], dim=dim)
    n = x.shape[dim]
    return (c.narrow(dim, k, n) - c.narrow(dim, 0, n)) / k


def _fade_axis(x: torch.Tensor, band: int, dim: int, cut: int) -> torch.Tensor:
    """``x`` with its first and last ``band`` lines along ``dim`` cross-faded to the lines
    from ``cut`` on (line ``cut`` lands on the first line, ``cut - 1`` on the last: they meet
    across the wrap). Only a strip around the band is computed (at 4K the whole image's
    temporaries would be gigabytes): the band and, on each side, the reach of a box blur of
    a box blur (the local deviation is the blurred square of the deviation from the blur)."""
    n = x.shape[dim]
    radius = max(1, band // 2)
    m = min(band + 2 * radius, n // 2)
    lines = torch.cat([torch.arange(n - m, n), torch.arange(0, m)]).to(x.device)  # contiguous across the wrap
    xs = x.index_select(dim, lines)
    other = x.index_select(dim, (lines + cut) % n)
    # 0 on the first and last line (so both ends are the rolled image's), 1 from the band in
    w = (torch.minimum(lines, n - 1 - lines).to(x.dtype) / band).clamp(0, 1)
    w = w.view(-1, 1) if dim == -2 else w.view(1, -1)

    def local(t: torch.Tensor) -> torch.Tensor:  # the strip's ends are not neighbours: only its middle is kept
        return _local_mean(_local_mean(t, radius, -1), radius, -2)

    mx, mo = local(xs), local(other)
    dx, do = xs - mx, other - mo
    sx, so = local(dx * dx).clamp_min(0).sqrt(), local(do * do).clamp_min(0).sqrt()
    mixed = w * dx + (1 - w) * do
    # the mix's local deviation brought back to the weighted mean of the two (two unrelated
    # textures at half weight each would lose 1 - 1/sqrt(2) of it; one texture twice, none)
    got = (w**2 * sx**2 + (1 - w) ** 2 * so**2 + 2 * w * (1 - w) * local(dx * do)).clamp_min(0).sqrt()
    gain = ((w * sx + (1 - w) * so) / got.clamp_min(1e-6)).clamp(1.0, MAX_GAIN)
    faded = w * mx + (1 - w) * mo + mixed * gain
    keep = slice(m - band, m + band)  # the band's lines, n - band .. n - 1 and 0 .. band - 1
    out = x.clone()
    out.index_copy_(dim, lines[keep], faded.narrow(dim, keep.start, keep.stop - keep.start))
    return out


def quiet_cut(image: torch.Tensor, fraction: float = 1 / 16) -> tuple[int, int]:
    """(row, column) to roll onto the border: on each axis the line nearest the middle whose
    step from the line before (mean |difference| over the other axis and the channels, each
    channel's steps over their median) is at most the median step, among those at least
    2 bands from the edges. The wrap then steps as an ordinary line does."""
    x = image.to(torch.float32).reshape(-1, *image.shape[-2:])
    h, w = x.shape[-2:]
    by, bx = border_band(h, w, fraction)
    out = []
    for dim, band in ((-2, by), (-1, bx)):
        n = x.shape[dim]
        steps = (x.narrow(dim, 1, n - 1) - x.narrow(dim, 0, n - 1)).abs()  # step k: between k and k + 1
        steps = steps.mean(dim=-1 if dim == -2 else -2)  # (C, n - 1)
        steps = (steps / steps.median(dim=-1, keepdim=True).values.clamp_min(1e-8)).mean(0)
        lines = torch.arange(2 * band, n - 2 * band)  # candidates: line c, whose step is steps[c - 1]
        if lines.numel() == 0:
            out.append(n // 2)
            continue
        quiet = lines[steps[lines - 1] <= steps.median()]
        pick = quiet if quiet.numel() else lines
        out.append(int(pick[(pick - n // 2).abs().argmin()]))
    return out[0], out[1]


def offset_fill(image: torch.Tensor, fraction: float = 1 / 16, lo: float | None = 0.0,
                hi: float | None = 1.0, cut: tuple[int, int] | None = None) -> torch.Tensor:
    """(..., H, W) ``image`` made to tile: unchanged inside a band of ``fraction`` of each side,
    the band cross-faded to the image rolled to bring line ``cut`` (row, column; default
    :func:`quiet_cut`) to the border (see the module). Columns first, then rows: the first
    pass's result wraps left to right, and rolling it by rows keeps that. Clamped to
    [lo, hi] (None: not clamped)."""
    h, w = image.shape[-2:]
    by, bx = border_band(h, w, fraction)
    if h < 4 * by or w < 4 * bx:
        raise ValueError(f"an image of {w}x{h} is too small for a border band of {bx}x{by} pixels")
    cy, cx = cut if cut is not None else quiet_cut(image, fraction)
    x = image.to(torch.float32)
    x = _fade_axis(x, bx, -1, cx)
    x = _fade_axis(x, by, -2, cy)
    if lo is not None or hi is not None:
        x = x.clamp(lo, hi)
    return x.to(image.dtype)


def offset_fill_maps(maps, fraction: float = 1 / 16, cut: tuple[int, int] | None = None):
    """A material (MaterialMaps) made to tile map by map, with one cut for all (default: the
    quiet lines of its basecolor, normal and height together); the normal renormalised."""
    if cut is None:
        cut = quiet_cut(torch.cat([maps.basecolor, maps.normal, maps.height]), fraction)
    return maps.apply(lambda t: offset_fill(t, fraction, cut=cut),
                      normal_fn=lambda n: renormalize(offset_fill(n, fraction, lo=None, hi=None, cut=cut)))
