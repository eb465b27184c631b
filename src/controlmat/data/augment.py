"""Geometric augmentation of materials that keeps every map consistent: rotations by
multiples of 90 degrees and flips rotate or mirror the normal *vectors* too; crops and
scales wrap around (materials tile)."""

from __future__ import annotations

import torch

from controlmat.material.maps import MaterialMaps


def rot90(m: MaterialMaps, k: int) -> MaterialMaps:
    """Rotate the sample by k x 90 degrees counter-clockwise (pixels and normals)."""
    k %= 4
    if k == 0:
        return m

    def rot(t):
        return torch.rot90(t, k, dims=(-2, -1))

    def rot_normal(n):
        r = rot(n)
        x, y, z = r[..., 0:1, :, :], r[..., 1:2, :, :], r[..., 2:3, :, :]
        for _ in range(k):  # a vector rotated CCW by 90 degrees: (x, y) -> (-y, x)
            x, y = -y, x
        return torch.cat([x, y, z], dim=-3)

    return m.apply(rot, normal_fn=rot_normal)


def flip_horizontal(m: MaterialMaps) -> MaterialMaps:
    """Mirror left-right: pixels, and the normals' x component."""
    def flip(t):
        return torch.flip(t, dims=(-1,))

    def flip_normal(n):
        f = flip(n)
        return torch.cat([-f[..., 0:1, :, :], f[..., 1:, :, :]], dim=-3)

    return m.apply(flip, normal_fn=flip_normal)


def random_augment(m: MaterialMaps, generator: torch.Generator, *, size: int | None = None,
                   scale: tuple[float, float] = (1.0, 1.0)) -> MaterialMaps:
    """A random rotation (k x 90), flip, scale and wrap-around crop to ``size``."""
    k = int(torch.randint(0, 4, (), generator=generator))
    m = rot90(m, k)
    if bool(torch.randint(0, 2, (), generator=generator)):
        m = flip_horizontal(m)
    lo, hi = scale
    s = lo + (hi - lo) * float(torch.rand((), generator=generator))
    if abs(s - 1.0) > 1e-3:
        h, w = m.shape
        m = m.resize(max(8, round(h * s)), max(8, round(w * s)))
    if size is not None:
        h, w = m.shape
        top = int(torch.randint(0, h, (), generator=generator))
        left = int(torch.randint(0, w, (), generator=generator))
        m = m.crop(top, left, size, size)
    return m


def rotate_hue(rgb: torch.Tensor, angle: float | torch.Tensor) -> torch.Tensor:
    """Rotate colours ``rgb`` (..., 3, H, W) in [0, 1] by ``angle`` radians about the grey
    axis (1, 1, 1): greys stay, the channel sum stays, hues turn; clamped back to [0, 1].

    The training materials' palette is narrow (procedural wood, stone, metal: browns and
    greys). Turning a basecolor and its photo by the same angle shows the networks colours
    the generators never make; under a grey light the photo of the turned material is
    (before clamping) the turned photo, so the pair stays consistent.
    """
    a = torch.as_tensor(angle, dtype=rgb.dtype)
    c, s = torch.cos(a), torch.sin(a)
    k = torch.full((3,), 3 ** -0.5, dtype=rgb.dtype)
    cross = torch.tensor([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]], dtype=rgb.dtype)
    rot = c * torch.eye(3, dtype=rgb.dtype) + s * cross + (1 - c) * torch.outer(k, k)
    return torch.einsum("ij,...jhw->...ihw", rot, rgb).clamp(0.0, 1.0)
