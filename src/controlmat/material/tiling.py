"""Making an image or a material tile: the offset fill (controlmat's, not the paper's).

A tileable capture regenerates a border band of the photo (Sec. 5.2). Where it starts from a
first guess read from the photo, the band's guess cannot be the photo's own border, which
does not tile. :func:`offset_fill` gives the band texture that does: the image rolled on each
axis (an artist's "offset" filter), so that what lands on the border is a line from its
middle, which continues across the wrap, cross-faded into the image over the band. The roll
puts on the border a line where the image has no edge and whose colour is typical of it
(:func:`quiet_cut`: at an edge, such as a grout line of tiles, the wrap would step as hard
as the edge; through an object on a plain ground, such as a sign on a plate, a strip of the
object would repeat at every tile border). The fade keeps the
detail's contrast: the mix of the two textures' deviations from their local means is scaled
back to the deviation they had (as histogram-preserving blending does for two unrelated
textures, whose mix at half weight each loses 1 - 1/sqrt(2) of it), so that the band is as
sharp as the rest, not a blur of two. The interior is the image itself.
:func:`offset_fill_maps` does the same to every map of a material, with one cut.

:func:`mend_seams` makes a finished material tile once more, for a tileable capture whose
decoded maps step across the tile border (the decoder draws its own edges there) or whose
band is softer than the rest: the material rolled to bring to the border a line across which
all of its maps step as ordinary neighbours do, and about which they hold a typical band's
detail and colour (:func:`quiet_cut_maps`), and its band taken from that copy up to the path along
which the two differ least (image quilting's minimum-error boundary cut, Efros and Freeman
2001), closed on itself across the wrap so that the other border sees the same mix on both
sides, and not cross-faded: two copies of a directional texture out of phase would cancel.
Every pixel but a line either side of the path is one of the material's own, so the band
is as sharp as the rest, and the tile border steps as the maps do across that line.
"""

from __future__ import annotations

import torch

from controlmat.material.relief import renormalize
from controlmat.material.seams import abs_laplacian, border_band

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


#: A cut's line must be typical of the image's colour where such lines exist: the mean
#: colour of the lines within a band of it among this share of all lines' nearest the
#: median. A strip through an object on a plain ground (a sign on a plate) is not, and
#: the cut would repeat it at every tile border.
TYPICAL_SHARE = 0.5
#: ... and no line within a band of it among the 1 - SPIKE_SHARE of lines farthest from the
#: median colour.
SPIKE_SHARE = 0.9


def _wrapped(x: torch.Tensor, band: int) -> torch.Tensor:
    """(..., n) -> (..., n + 2 band): the last ``band`` lines, the lines, the first ``band``."""
    return torch.cat([x[..., x.shape[-1] - band:], x, x[..., :band]], -1)


def _around(x: torch.Tensor, band: int) -> torch.Tensor:
    """(..., n) values of lines -> (..., n): each line c's mean over the lines c - band ..
    c + band - 1 (wrapping): what a cut at c brings to the border band."""
    n = x.shape[-1]
    pad = _wrapped(x, band)
    acc = torch.cat([torch.zeros_like(pad[..., :1]), pad.cumsum(-1)], -1)
    return (acc[..., 2 * band : 2 * band + n] - acc[..., :n]) / (2 * band)


def _robust_offsets(x: torch.Tensor) -> torch.Tensor:
    """(C, n) values of lines -> (n,): each line's distance from the median line, each
    channel's over its median absolute deviation, averaged over the channels."""
    off = (x - x.median(-1, keepdim=True).values).abs()
    return (off / off.median(-1, keepdim=True).values.clamp_min(1e-4)).mean(0)


def typical_lines(image: torch.Tensor, band: int, dim: int) -> torch.Tensor:
    """(n,) bool over the lines of (..., H, W) ``image`` along ``dim`` (-2: rows, -1:
    columns): whether a cut there brings a strip of the image's typical colour. The mean
    colour of the lines within a band of the line must be among the TYPICAL_SHARE of all
    lines' nearest the median, and, where some such lines pass, none of the lines within
    the band may be among the 1 - SPIKE_SHARE farthest from it (a strip's mean dilutes one
    line: the dark outline of a sign along a row)."""
    x = image.reshape(-1, *image.shape[-2:])
    lines = torch.stack([c.to(torch.float32).mean(-1 if dim == -2 else -2) for c in x])  # (C, n)
    near = _robust_offsets(_around(lines, band))
    typical = near <= near.quantile(TYPICAL_SHARE)
    own = _robust_offsets(lines)
    worst = _wrapped(own, band).unfold(0, 2 * band, 1)[: own.shape[-1]].amax(-1)  # lines c - band .. c + band - 1
    clean = typical & (worst <= own.quantile(SPIKE_SHARE))
    return clean if clean.any() else typical


def quiet_cut(image: torch.Tensor, fraction: float = 1 / 16) -> tuple[int, int]:
    """(row, column) to roll onto the border: on each axis the line nearest the middle whose
    step from the line before (mean |difference| over the other axis and the channels, each
    channel's steps over their median) is at most the median step and whose neighbourhood's
    colour is typical of the image (:func:`typical_lines`; where no quiet line is, any
    quiet one), among those at least 2 bands from the edges. The wrap then steps as an
    ordinary line does, and an object in the middle stays off the border."""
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
        quiet = steps[lines - 1] <= steps.median()
        typical = quiet & typical_lines(x, band, dim)[lines]
        pick = lines[typical] if typical.any() else lines[quiet] if quiet.any() else lines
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


#: The maps whose steps choose a mend's cut: those that tiling shows.
CUT_MAPS = ("basecolor", "normal", "height")


def _line_means(t: torch.Tensor, image) -> tuple[torch.Tensor, torch.Tensor]:
    """((H,), (W,)): ``image`` ((H, W) -> (H, W)) of each channel of a (C, H, W) map, averaged
    over the channels and over each line's length, for the rows and for the columns; one
    channel at a time (at 4K a map's whole differences would be hundreds of megabytes)."""
    rows, cols, n = 0.0, 0.0, 0
    for c in t.reshape(-1, *t.shape[-2:]):
        x = image(c.to(torch.float32))
        rows, cols, n = rows + x.mean(-1), cols + x.mean(-2), n + 1
    return rows / n, cols / n


def _line_steps(t: torch.Tensor, dim: int) -> torch.Tensor:
    """(n,) mean |difference| between line k - 1 and line k (wrapping: line 0 against the
    last) of a (C, H, W) map along ``dim``, over the channels and the other axis."""
    rows, cols = _line_means(t, lambda c: (c - c.roll(1, dim)).abs_())
    return rows if dim == -2 else cols


#: A mend's cut is a line whose step is at most this many times the map's mean step, in
#: every map of CUT_MAPS (an ordinary step or a quieter one), where one exists.
MAX_CUT_STEP = 1.0


def quiet_cut_maps(maps, fraction: float = 1 / 16) -> tuple[int, int]:
    """(row, column) that a mend rolls onto the border (:func:`mend_seams`), on each axis
    among the lines at least 2 bands from the edges. The border should look like the rest:
    its step ordinary (at most MAX_CUT_STEP x each map's mean step across a line of that
    axis), the colour it brings typical of the basecolor (:func:`typical_lines`), and the
    band it brings there as detailed as a typical band (the mean |Laplacian| of the lines
    within a band of it over the median of that over all lines, in each map, as near 1 as
    can be: on a photo whose middle holds an object and whose edges are plain, the
    quietest line would bring a plain strip to a border that the rest outdoes, and the
    lines of the whole's mean detail run through the object's edges, which would then
    repeat at every tile border). Of the lines with an ordinary step and a typical colour
    (or, where none, an ordinary step), the one whose detail is nearest a typical band's;
    if none, the one with the smallest step; of equals, the nearest the middle."""
    h, w = maps.shape
    by, bx = border_band(h, w, fraction)
    details = {name: _line_means(getattr(maps, name), abs_laplacian) for name in CUT_MAPS}  # (rows, columns)
    out = []
    for dim, band, n in ((-2, by, h), (-1, bx, w)):
        lines = torch.arange(2 * band, n - 2 * band)
        if lines.numel() == 0:
            out.append(n // 2)
            continue
        step, detail = None, None
        for name in CUT_MAPS:
            steps = _line_steps(getattr(maps, name), dim)
            ratio = steps / steps.mean().clamp_min(1e-12)
            step = ratio if step is None else torch.maximum(step, ratio)
            near = _around(details[name][0 if dim == -2 else 1], band)  # lines c - band .. c + band - 1
            off = (near.clamp_min(1e-12) / near.median().clamp_min(1e-12)).log().abs()
            detail = off if detail is None else torch.maximum(detail, off)
        middle = 1e-6 * (lines - n // 2).abs()  # ties: the nearest the middle
        ordinary = step[lines] <= MAX_CUT_STEP
        typical = ordinary & typical_lines(maps.basecolor, band, dim)[lines]
        ordinary = typical if typical.any() else ordinary
        if ordinary.any():
            score = torch.where(ordinary, detail[lines], torch.full_like(detail[lines], float("inf"))) + middle
        else:
            score = step[lines] + middle
        out.append(int(lines[score.argmin()]))
    return out[0], out[1]


#: A closed cut (:func:`_min_cut` with ``cyclic``) tries at most this many switch columns as
#: its start and end: every allowed one up to a 1K material's band (64 lines), evenly spaced
#: ones beyond (the back-pointers take rows x starts x columns bytes).
MAX_CUT_STARTS = 64


def _min_cut(cost: torch.Tensor, cyclic: bool = False) -> torch.Tensor:
    """(H, B) cost of switching at each column of each row -> (H,) the switch column per row
    on the path of least total cost whose column moves by at most 1 from row to row
    (dynamic programming, as image quilting's minimum-error boundary cut). ``cyclic``: the
    path ends in the column it starts in, so that it closes across the wrap of the rows (a
    tile's band is a ring: a path that ended elsewhere would mix the band differently on
    the two sides of the other axis's border, and step there); starts among the columns
    whose first-row cost is finite, at most MAX_CUT_STARTS of them."""
    h, b = cost.shape
    inf = torch.full((1,), float("inf"), dtype=cost.dtype)
    if cyclic:
        starts = torch.isfinite(cost[0]).nonzero().flatten()
        if starts.numel() == 0:
            raise ValueError("no finite column to start a closed cut in")
        if starts.numel() > MAX_CUT_STARTS:
            starts = starts[torch.linspace(0, starts.numel() - 1, MAX_CUT_STARTS).round().long()]
        acc = torch.full((starts.numel(), b), float("inf"), dtype=cost.dtype)
        acc[torch.arange(starts.numel()), starts] = cost[0, starts]
    else:
        acc = cost[:1].clone()
    came = torch.zeros(h, *acc.shape, dtype=torch.int8)  # 0, 1, 2: from column j - 1, j, j + 1
    for r in range(1, h):
        left = torch.cat([inf.expand(acc.shape[0], 1), acc[:, :-1]], 1)
        right = torch.cat([acc[:, 1:], inf.expand(acc.shape[0], 1)], 1)
        acc, which = torch.stack([left, acc, right]).min(0)
        acc += cost[r]
        came[r] = which
    if cyclic:
        i = int(acc[torch.arange(starts.numel()), starts].argmin())
        end = int(starts[i])
    else:
        i, end = 0, int(acc[0].argmin())
    path = torch.empty(h, dtype=torch.long)
    path[-1] = end
    for r in range(h - 1, 0, -1):
        path[r - 1] = path[r] + int(came[r, i, path[r]]) - 1
    return path


#: Lines over which a mend's cut is feathered on each side of the path (a hard switch draws
#: a jagged line where two textures do not match).
FEATHER = 1


def _feather(take: torch.Tensor, radius: int) -> torch.Tensor:
    """(other, band) bool -> float: ``radius`` passes of a 3-line box blur along the band,
    the outer line's value held beyond it (1: rolled) and the inner line's (0)."""
    x = take.to(torch.float32)
    for _ in range(radius):
        pad = torch.cat([x[:, :1], x, x[:, -1:]], 1)
        x = (pad[:, :-2] + pad[:, 1:-1] + pad[:, 2:]) / 3
    return x


def _cut_weights(maps, band: int, dim: int, cut: int) -> torch.Tensor:
    """How much of a material's band on ``dim`` (-1: columns, -2: rows) is taken from the
    material rolled by ``cut``: (n_other, 2 band) in [0, 1] for the first and the last
    ``band`` lines (1: rolled), each switching once per line across, along the path on
    which the two differ least (:func:`_min_cut`), feathered over FEATHER lines each side;
    the outermost lines wholly rolled, the innermost not at all."""
    n = maps.shape[0 if dim == -2 else 1]
    radius = FEATHER if band >= 2 * FEATHER + 2 else 0
    sides_lines = ((torch.arange(0, band), True), (torch.arange(n - band, n).flip(0), False))
    costs = [None, None]  # per side, (other, band): lines ordered from the border inwards
    for name in CUT_MAPS:
        t = getattr(maps, name).to(torch.float32)
        t = t.reshape(-1, *t.shape[-2:])
        scale = _line_steps(t, dim).mean().clamp_min(1e-6) ** 2
        for i, (lines, _) in enumerate(sides_lines):
            d = ((t.index_select(dim, lines) - t.index_select(dim, (lines + cut) % n)) ** 2).mean(0) / scale
            d = d if dim == -1 else d.T
            costs[i] = d if costs[i] is None else costs[i] + d
    sides = []
    for cost, (_, outer_first) in zip(costs, sides_lines, strict=True):
        if band < 2:
            take = torch.ones(cost.shape, dtype=torch.bool)
        else:
            switch = cost + torch.cat([cost[:, :1], cost[:, :-1]], 1)  # a switch at k: lines k - 1 and k
            allowed = torch.zeros(band, dtype=torch.bool)
            allowed[1 + radius : band - radius] = True
            switch[:, ~allowed] = float("inf")
            k = _min_cut(switch, cyclic=True)  # closed: the same mix at both ends of the other axis
            take = torch.arange(band)[None, :] < k[:, None]  # lines before the switch: rolled
        weight = _feather(take, radius)
        sides.append(weight if outer_first else weight.flip(1))
    return torch.cat(sides, 1)


def _cut_axis(maps, band: int, dim: int, cut: int, inplace: bool):
    """``maps`` with the bands on ``dim`` taken from the material rolled by ``cut`` on the
    border's side of the least-difference path (:func:`_cut_weights`): but for the
    feathered lines, every pixel is one of the material's own, so the band is as sharp as
    the rest. The rolled lines lie inside (``cut`` is at least 2 bands from the edges), so
    ``inplace`` may write the band into the maps' own tensors (at 4K a copy of a material is
    gigabytes). The normal renormalised in the band."""
    n = maps.shape[0 if dim == -2 else 1]
    weight = _cut_weights(maps, band, dim, cut)
    weight = weight if dim == -1 else weight.T
    lines = torch.cat([torch.arange(0, band), torch.arange(n - band, n)])

    def cut_map(t: torch.Tensor, unit: bool = False) -> torch.Tensor:
        idx = lines.to(t.device)
        strip = torch.lerp(t.index_select(dim, idx), t.index_select(dim, (idx + cut) % n), weight.to(t.device, t.dtype))
        out = t if inplace else t.clone()
        return out.index_copy_(dim, idx, renormalize(strip) if unit else strip)

    return maps.apply(cut_map, normal_fn=lambda v: cut_map(v, unit=True))


def mend_seams(maps, fraction: float = 1 / 16, *, inplace: bool = False):
    """A finished material made to tile at the lines :func:`quiet_cut_maps` picks: on each
    axis (columns, then rows), the band of ``fraction`` of each side taken from the
    material rolled to bring that line to the border, up to the path along which the two
    differ least (image quilting's minimum-error boundary cut), and from the material
    itself beyond it. Every pixel stays one of the material's, so the band keeps its detail;
    the tile border steps as the material does across that line. ``inplace`` writes into
    the maps' own tensors."""
    h, w = maps.shape
    by, bx = border_band(h, w, fraction)
    if h < 4 * by or w < 4 * bx:
        raise ValueError(f"a material of {w}x{h} is too small for a border band of {bx}x{by} pixels")
    cy, cx = quiet_cut_maps(maps, fraction)
    maps = _cut_axis(maps, bx, -1, cx, inplace)
    return _cut_axis(maps, by, -2, cy, inplace)
