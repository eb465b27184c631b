"""Periodic noise and cellular patterns: every function tiles by construction.

Coordinates are in [0, 1) over the texture and every lattice has an integer period, so
the value at x = 1 equals the value at x = 0. Functions take (H, W) sizes and a
``torch.Generator`` and return float32 (H, W) tensors (values in [0, 1] unless stated).
"""

from __future__ import annotations

import math

import torch


def _g(generator: torch.Generator | None) -> torch.Generator:
    return generator if generator is not None else torch.Generator().manual_seed(torch.seed())


def grid(h: int, w: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixel-centre coordinates (y, x) in [0, 1), each (H, W)."""
    y = (torch.arange(h, dtype=torch.float64) + 0.5) / h
    x = (torch.arange(w, dtype=torch.float64) + 0.5) / w
    return torch.meshgrid(y, x, indexing="ij")


def _fade(t: torch.Tensor) -> torch.Tensor:
    return t * t * t * (t * (t * 6 - 15) + 10)


def value_noise(size: int | tuple[int, int], period: int, generator: torch.Generator | None = None,
                coords: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
    """Periodic value noise in [0, 1] on a ``period`` x ``period`` lattice (quintic fade).

    ``coords`` (y, x) in texture units may replace the regular grid (domain warping); they
    are wrapped, so warped noise still tiles when the warp does."""
    h, w = (size, size) if isinstance(size, int) else size
    g = _g(generator)
    lattice = torch.rand(period, period, generator=g, dtype=torch.float64)
    y, x = coords if coords is not None else grid(h, w)
    fy, fx = (y * period) % period, (x * period) % period
    iy, ix = fy.floor().long(), fx.floor().long()
    ty, tx = _fade(fy - iy), _fade(fx - ix)
    iy1, ix1 = (iy + 1) % period, (ix + 1) % period
    iy, ix = iy % period, ix % period
    a, b = lattice[iy, ix], lattice[iy, ix1]
    c, d = lattice[iy1, ix], lattice[iy1, ix1]
    top = a + (b - a) * tx
    return (top + (c + (d - c) * tx - top) * ty).float()


def perlin(size: int | tuple[int, int], period: int, generator: torch.Generator | None = None,
           coords: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
    """Periodic gradient (Perlin) noise, roughly in [-1, 1] scaled to [0, 1]."""
    h, w = (size, size) if isinstance(size, int) else size
    g = _g(generator)
    angles = torch.rand(period, period, generator=g, dtype=torch.float64) * 2 * math.pi
    gx, gy = angles.cos(), angles.sin()
    y, x = coords if coords is not None else grid(h, w)
    fy, fx = (y * period) % period, (x * period) % period
    iy, ix = fy.floor().long(), fx.floor().long()
    dy, dx = fy - iy, fx - ix

    def corner(oy: int, ox: int) -> torch.Tensor:
        cy, cx = (iy + oy) % period, (ix + ox) % period
        return gx[cy, cx] * (dx - ox) + gy[cy, cx] * (dy - oy)

    ty, tx = _fade(dy), _fade(dx)
    top = corner(0, 0) + (corner(0, 1) - corner(0, 0)) * tx
    bottom = corner(1, 0) + (corner(1, 1) - corner(1, 0)) * tx
    n = top + (bottom - top) * ty
    return (n * 0.7071 + 0.5).clamp(0, 1).float()


def fbm(size: int | tuple[int, int], base_period: int = 4, octaves: int = 5, gain: float = 0.5,
        generator: torch.Generator | None = None, kind: str = "perlin",
        coords: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
    """Periodic fractal noise in [0, 1]: octaves double the lattice period."""
    h, w = (size, size) if isinstance(size, int) else size
    g = _g(generator)
    fn = perlin if kind == "perlin" else value_noise
    total = torch.zeros(h, w)
    amp, norm = 1.0, 0.0
    for k in range(octaves):
        period = base_period * 2**k
        if period > max(h, w):
            break
        total += amp * fn((h, w), period, g, coords)
        norm += amp
        amp *= gain
    out = total / norm
    lo, hi = out.min(), out.max()
    return (out - lo) / (hi - lo).clamp_min(1e-8)


def warp(size: int | tuple[int, int], strength: float, period: int = 4,
         generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Domain-warped coordinates (y, x): the grid displaced by periodic noise of
    ``strength`` texture units (still periodic, so warped patterns tile)."""
    h, w = (size, size) if isinstance(size, int) else size
    g = _g(generator)
    y, x = grid(h, w)
    dy = (fbm((h, w), period, 3, generator=g).double() - 0.5) * strength
    dx = (fbm((h, w), period, 3, generator=g).double() - 0.5) * strength
    return y + dy, x + dx


def worley(size: int | tuple[int, int], cells: int, generator: torch.Generator | None = None,
           jitter: float = 1.0, coords: tuple[torch.Tensor, torch.Tensor] | None = None,
           ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Periodic Worley (cellular) noise on a ``cells`` x ``cells`` grid of jittered points.

    Returns (F1, F2, cell id): distances to the nearest and second-nearest point in units of
    a cell, and the index (0 .. cells² - 1) of the nearest point's cell."""
    h, w = (size, size) if isinstance(size, int) else size
    g = _g(generator)
    pts = 0.5 + (torch.rand(cells, cells, 2, generator=g, dtype=torch.float64) - 0.5) * jitter
    y, x = coords if coords is not None else grid(h, w)
    fy, fx = (y * cells) % cells, (x * cells) % cells
    iy, ix = fy.floor().long(), fx.floor().long()
    best = torch.full((2, h, w), float("inf"), dtype=torch.float64)
    best_id = torch.zeros(h, w, dtype=torch.long)
    for oy in (-1, 0, 1):
        for ox in (-1, 0, 1):
            cy, cx = iy + oy, ix + ox
            wy, wx = cy % cells, cx % cells
            py = cy + pts[wy, wx, 0]
            px = cx + pts[wy, wx, 1]
            d = ((fy - py) ** 2 + (fx - px) ** 2).sqrt()
            closer = d < best[0]
            best[1] = torch.where(closer, best[0], torch.minimum(best[1], d))
            best_id = torch.where(closer, wy * cells + wx, best_id)
            best[0] = torch.where(closer, d, best[0])
    return best[0].float(), best[1].float(), best_id


def ridged(noise: torch.Tensor) -> torch.Tensor:
    """1 - |2n - 1|: sharp ridges where the noise crosses its middle (cracks, veins)."""
    return 1 - (2 * noise - 1).abs()


def remap(x: torch.Tensor, lo: float, hi: float) -> torch.Tensor:
    """Smoothstep from lo to hi."""
    t = ((x - lo) / max(hi - lo, 1e-8)).clamp(0, 1)
    return t * t * (3 - 2 * t)
