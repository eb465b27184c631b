"""Periodic layouts: brick bonds, tiles (square, hexagonal), herringbone, planks, weaves.

Each returns fields over the texture (all (H, W), periodic): ``edge`` the distance from the
element's border (in texture units, 0 on the joint), ``cell`` an integer id per element
(for per-element colour), and local coordinates ``u``, ``v`` in [0, 1) inside the element.
"""

from __future__ import annotations

import math

import torch

from controlmat.data.procedural.noise import grid


def bricks(h: int, w: int, rows: int, per_row: int, offset: float = 0.5, coords=None) -> dict:
    """A bond of ``rows`` courses with ``per_row`` bricks each; course k is shifted by
    ``offset`` x k of a brick (0.5 running bond, 0 stack bond, 1/3 raking)."""
    y, x = coords if coords is not None else grid(h, w)
    fy = y * rows
    row = torch.floor(fy)
    fx = x * per_row + offset * row
    col = torch.floor(fx)
    u, v = fx - col, fy - row
    ex = torch.minimum(u, 1 - u) / per_row  # texture units
    ey = torch.minimum(v, 1 - v) / rows
    rid = row.long() % rows
    # Number bricks from the course's own shift, so a brick keeps its id one period away
    # (course k + rows is shifted by offset x rows more: an integer when the bond tiles).
    cid = (col.long() - torch.floor(offset * row).long()) % per_row
    return {"edge": torch.minimum(ex, ey).float(), "cell": (rid * per_row + cid), "u": u.float(), "v": v.float(),
            "row": rid}


def square_tiles(h: int, w: int, n: int, coords=None) -> dict:
    y, x = coords if coords is not None else grid(h, w)
    fy, fx = y * n, x * n
    r, c = torch.floor(fy), torch.floor(fx)
    u, v = fx - c, fy - r
    edge = torch.minimum(torch.minimum(u, 1 - u), torch.minimum(v, 1 - v)) / n
    return {"edge": edge.float(), "cell": (r.long() % n) * n + (c.long() % n), "u": u.float(), "v": v.float()}


def hex_tiles(h: int, w: int, n: int, coords=None) -> dict:
    """Hexagons: the Voronoi cells of a hexagonal lattice of ``n`` columns and
    2 round(n / sqrt 3) rows (stretched by under 10% vertically so the pattern tiles).
    ``edge`` is half the gap between the nearest and second-nearest centre."""
    y, x = coords if coords is not None else grid(h, w)
    m = max(1, round(n / math.sqrt(3)))
    sx, sy = x * n, y * m * math.sqrt(3)
    r3 = math.sqrt(3)
    cands = []
    for oy, ox in ((0.0, 0.0), (r3 / 2, 0.5)):
        for dy in (0, 1):
            for dx in (0, 1):
                cy = torch.floor((sy - oy) / r3) * r3 + oy + dy * r3
                cx = torch.floor(sx - ox) + ox + dx
                dist = ((sy - cy) ** 2 + (sx - cx) ** 2).sqrt()
                ident = (torch.round((cy - oy) / r3).long() % m) * (2 * n) + (torch.round(cx - ox).long() % n) * 2 + int(ox > 0)
                cands.append((dist, ident, cx, cy))
    dists = torch.stack([c[0] for c in cands])
    order = dists.argsort(dim=0)
    d1 = dists.gather(0, order[:1])[0]
    d2 = dists.gather(0, order[1:2])[0]
    ids = torch.stack([c[1] for c in cands]).gather(0, order[:1])[0]
    cx = torch.stack([c[2] for c in cands]).gather(0, order[:1])[0]
    cy = torch.stack([c[3] for c in cands]).gather(0, order[:1])[0]
    edge = (d2 - d1) / 2 / n
    return {"edge": edge.float(), "cell": ids, "u": (sx - cx + 0.5).float(), "v": ((sy - cy) / r3 + 0.5).float()}


def herringbone(h: int, w: int, periods: int, ratio: int = 2, coords=None) -> dict:
    """Herringbone of 1 x ``ratio`` bricks, ``periods`` repeats across the texture.

    On a grid of square cells (one brick width each) with d = row - column, a "staircase"
    of horizontal bricks (d in [1 - ratio, 0]) and vertical ones (d in [1, ratio]) covers
    a band of 2 ratio diagonals; staircases repeat every 2 ratio diagonals. The pattern
    repeats every 2 ratio cells in x and y, so ``2 ratio periods`` cells tile the texture.
    ``horizontal`` is 1 on horizontal bricks; ``u`` runs along each brick.
    """
    y, x = coords if coords is not None else grid(h, w)
    k = ratio
    n = 2 * k * periods  # cells per side
    px, py = x * n, y * n
    cx, cy = torch.floor(px), torch.floor(py)
    d = cy - cx
    j = torch.floor((d + k - 1) / (2 * k))  # staircase
    dd = d - 2 * k * j  # in [1 - k, k]
    horiz = dd <= 0
    # horizontal brick: row cy, x in [x0, x0 + k) with x0 = cy - 2kj; vertical: column cx,
    # y in [y0, y0 + k) with y0 = cx + 1 + 2kj
    x0 = cy - 2 * k * j
    y0 = cx + 1 + 2 * k * j
    along = torch.where(horiz, px - x0, py - y0)  # [0, k)
    across = torch.where(horiz, py - cy, px - cx)  # [0, 1)
    edge = torch.minimum(torch.minimum(along, k - along), torch.minimum(across, 1 - across)) / n
    start = torch.where(horiz, x0, cx).long() % n  # the brick's own cell index along its staircase
    cell = ((j.long() % periods) * n + start) * 2 + horiz.long()
    return {"edge": edge.float(), "cell": cell, "u": (along / k).float(), "v": across.float(),
            "horizontal": horiz.float()}


def planks(h: int, w: int, rows: int, lengths: int, stagger: torch.Tensor, coords=None) -> dict:
    """Floor planks: ``rows`` boards across (horizontal), each cut into ``lengths`` pieces,
    board k's joints shifted by ``stagger[k]`` (in piece lengths)."""
    y, x = coords if coords is not None else grid(h, w)
    fy = y * rows
    row = torch.floor(fy).long() % rows
    fx = x * lengths + stagger.to(x.dtype)[row]
    col = torch.floor(fx)
    u, v = fx - col, fy - torch.floor(fy)
    edge = torch.minimum(torch.minimum(u, 1 - u) / lengths, torch.minimum(v, 1 - v) / rows)
    return {"edge": edge.float(), "cell": row * lengths + (col.long() % lengths), "u": u.float(), "v": v.float(),
            "row": row}


def weave(h: int, w: int, threads: int, coords=None, twill: int = 1) -> dict:
    """A plain (twill=1) or twill weave of ``threads`` warp and weft threads per side.

    ``height`` is the thread surface (higher where a thread passes over), ``warp`` marks
    pixels where the warp (vertical) thread is on top."""
    y, x = coords if coords is not None else grid(h, w)
    fx, fy = x * threads, y * threads
    i, j = torch.floor(fx).long(), torch.floor(fy).long()
    u, v = fx - torch.floor(fx), fy - torch.floor(fy)
    warp_on_top = ((i + j * twill) // max(twill, 1)) % 2 == 0 if twill > 1 else (i + j) % 2 == 0
    across_warp = torch.sin(math.pi * u)  # round thread profile
    across_weft = torch.sin(math.pi * v)
    along_warp = 0.6 + 0.4 * torch.sin(math.pi * v)  # dips where it goes under
    along_weft = 0.6 + 0.4 * torch.sin(math.pi * u)
    height = torch.where(warp_on_top, across_warp * along_warp, across_weft * along_weft)
    return {"height": height.float(), "warp": warp_on_top, "u": u.float(), "v": v.float(),
            "cell": (j % threads) * threads + (i % threads)}
