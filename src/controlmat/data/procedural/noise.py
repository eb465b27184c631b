"""Periodic noise: every function tiles by construction (integer lattice periods)."""

from __future__ import annotations

import torch


def value_noise(size: int, period: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """(size, size) periodic value noise in [0, 1] with ``period`` lattice cells per side,
    smooth (quintic) interpolation; ``period`` must divide nothing in particular: the
    lattice wraps, so the result tiles exactly."""
    g = generator if generator is not None else torch.Generator().manual_seed(torch.seed())
    lattice = torch.rand(period, period, generator=g, dtype=torch.float64)
    coords = torch.arange(size, dtype=torch.float64) * period / size
    i0 = coords.floor().long()
    f = coords - i0
    f = f * f * f * (f * (f * 6 - 15) + 10)
    i1 = (i0 + 1) % period
    i0 = i0 % period
    a = lattice[i0][:, i0]
    b = lattice[i0][:, i1]
    c = lattice[i1][:, i0]
    d = lattice[i1][:, i1]
    fy, fx = f[:, None], f[None, :]
    top = a + (b - a) * fx
    bottom = c + (d - c) * fx
    return (top + (bottom - top) * fy).float()


def fbm(size: int, base_period: int = 4, octaves: int = 5, gain: float = 0.5,
        generator: torch.Generator | None = None) -> torch.Tensor:
    """Periodic fractal (fBm) value noise in [0, 1]: octaves double the lattice period."""
    g = generator if generator is not None else torch.Generator().manual_seed(torch.seed())
    total = torch.zeros(size, size)
    amp, norm = 1.0, 0.0
    for k in range(octaves):
        period = base_period * 2**k
        if period > size:
            break
        total += amp * value_noise(size, period, g)
        norm += amp
        amp *= gain
    return total / norm
