"""Making an image tile: the offset fill (controlmat's, not the paper's).

A tileable capture regenerates a border band of the photo (Sec. 5.2). Where it starts from a
first guess read from the photo, the band's guess cannot be the photo's own border, which
does not tile. :func:`offset_fill` gives the band texture that does: the image rolled by half
its size on each axis (an artist's "offset" filter: what lands on the border then is the
middle, which continues across the wrap), cross-faded into the image over the band. The fade
keeps the detail's contrast: the mix of the two textures' deviations from their local means
is scaled back to the deviation they had (as histogram-preserving blending does for two
unrelated textures, whose mix at half weight each loses 1 - 1/sqrt(2) of it), so that the
band is as sharp as the rest, not a blur of two. The interior is the image itself.
"""

from __future__ import annotations

import torch


def _local_mean(x: torch.Tensor, radius: int, dim: int) -> torch.Tensor:
    """A box blur of (..., H, W) ``x`` along ``dim`` (-1 or -2), wrapping around."""
    if radius < 1:
        return x
    k = 2 * radius + 1
    pad = torch.cat([x.narrow(dim, x.shape[dim] - radius, radius), x, x.narrow(dim, 0, radius)], dim=dim)
    c = pad.cumsum(dim)
    zero = torch.zeros_like(c.narrow(dim, 0, 1))
    c = torch.cat([zero, c], dim=dim)
    n = x.shape[dim]
    return (c.narrow(dim, k, n) - c.narrow(dim, 0, n)) / k


def _fade_axis(x: torch.Tensor, band: int, dim: int) -> torch.Tensor:
    n = x.shape[dim]
    other = x.roll(n // 2, dims=dim)
    i = torch.arange(n, device=x.device)
    # 0 on the first and last line (so both ends are the rolled image's, which meet), 1 from the band in
    w = (torch.minimum(i, n - 1 - i).to(x.dtype) / band).clamp(0, 1)
    w = w.view(-1, 1) if dim == -2 else w.view(1, -1)
    radius = max(1, band // 2)

    def local(t: torch.Tensor) -> torch.Tensor:
        return _local_mean(_local_mean(t, radius, -1), radius, -2)

    mx, mo = local(x), local(other)
    dx, do = x - mx, other - mo
    sx, so = local(dx * dx).clamp_min(0).sqrt(), local(do * do).clamp_min(0).sqrt()
    mixed = w * dx + (1 - w) * do
    # the mix's local deviation brought back to the weighted mean of the two (two unrelated
    # textures at half weight each would lose 1 - 1/sqrt(2) of it; one texture twice, none)
    got = (w**2 * sx**2 + (1 - w) ** 2 * so**2 + 2 * w * (1 - w) * local(dx * do)).clamp_min(0).sqrt()
    gain = ((w * sx + (1 - w) * so) / got.clamp_min(1e-6)).clamp(1.0, MAX_GAIN)
    return w * mx + (1 - w) * mo + mixed * gain


#: The most the fill strengthens the mixed detail (where the local deviation is near 0).
MAX_GAIN = 2.0


def offset_fill(image: torch.Tensor, fraction: float = 1 / 16, lo: float | None = 0.0,
                hi: float | None = 1.0) -> torch.Tensor:
    """(..., H, W) ``image`` made to tile: unchanged inside a band of ``fraction`` of each side,
    the band cross-faded to the image rolled by half (see the module). Columns first, then
    rows: the first pass's result wraps left to right, and rolling it by rows keeps that.
    Clamped to [lo, hi] (None: not clamped)."""
    from controlmat.diffusion.decode import border_band

    h, w = image.shape[-2:]
    by, bx = border_band(h, w, fraction)
    if h < 4 * by or w < 4 * bx:
        raise ValueError(f"an image of {w}x{h} is too small for a border band of {bx}x{by} pixels")
    x = image.to(torch.float32)
    x = _fade_axis(x, bx, -1)
    x = _fade_axis(x, by, -2)
    if lo is not None or hi is not None:
        x = x.clamp(lo, hi)
    return x.to(image.dtype)
