"""Relief geometry of tangent-space normal and height maps, in the conventions of
:mod:`controlmat.material.maps` (OpenGL normals, row 0 at the top, every derivative wrapping
around the edges): normals from slopes and from heights, heights integrated from normals,
how deep a relief is, and which way a normal map's green channel points."""

from __future__ import annotations

import math

import torch

#: Default relief for height <-> normal conversions: the height range [0, 1] spans this
#: fraction of the texture's width (2% of the width: about 2 cm on a 1 m tile).
DEFAULT_DEPTH = 0.02


def normal_z(xy: torch.Tensor) -> torch.Tensor:
    """z = sqrt(1 - x² - y²) for (..., 2, H, W) normal x, y; returns (..., 1, H, W)."""
    return (1.0 - (xy**2).sum(dim=-3, keepdim=True)).clamp_min(0.0).sqrt()


def normal_from_xy(xy: torch.Tensor, rows: int = 256) -> torch.Tensor:
    """Unit normals (..., 3, H, W) from the network's (..., 2, H, W) x, y: z reconstructed,
    then renormalised, by bands of ``rows`` rows (the same values as one pass, without
    five full-size temporaries: at 4K one pass needs 1 GB)."""
    h = xy.shape[-2]
    out = torch.empty(*xy.shape[:-3], 3, *xy.shape[-2:], dtype=xy.dtype, device=xy.device)
    for r in range(0, h, rows):
        band = xy[..., r : r + rows, :]
        out[..., r : r + rows, :] = renormalize(torch.cat([band, normal_z(band)], dim=-3))
    return out


def unit_normal_from_xy(xy: torch.Tensor) -> torch.Tensor:
    """:func:`normal_from_xy` for losses, (B, 2, H, W) -> (B, 3, H, W) in one pass, with z
    kept off 0 so that the square root has a gradient everywhere (also off the unit disc)."""
    return renormalize(torch.cat([xy, (1 - (xy * xy).sum(1, keepdim=True)).clamp_min(1e-6).sqrt()], 1))


def renormalize(normal: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Unit-length normals with z >= 0 from (..., 3, H, W) vectors.

    A vector of zero length (a black pixel in a normal map) becomes the flat normal (0, 0, 1).
    """
    z = normal[..., 2:3, :, :].clamp_min(0.0)
    if torch.is_grad_enabled() and normal.requires_grad:  # training: differentiable
        normal = torch.cat([normal[..., :2, :, :], z], dim=-3)
        length = (normal * normal).sum(dim=-3, keepdim=True).sqrt()  # norm(dim=-3) is slow on CPU
        flat = torch.zeros_like(normal)
        flat[..., 2, :, :] = 1.0
        return torch.where(length > eps, normal / length.clamp_min(eps), flat)
    # the same values written into one new tensor, with one-channel temporaries: at 4K a
    # normal map is 200 MB
    length = (normal[..., :2, :, :].square().sum(dim=-3, keepdim=True) + z.square()).sqrt_()
    flat = length <= eps
    length.clamp_min_(eps)
    out = torch.empty_like(normal)
    torch.div(normal[..., :2, :, :], length, out=out[..., :2, :, :])
    torch.div(z, length, out=out[..., 2:3, :, :])
    out[..., :2, :, :].masked_fill_(flat, 0.0)
    out[..., 2:3, :, :].masked_fill_(flat, 1.0)
    return out


def flip_green(normal: torch.Tensor) -> torch.Tensor:
    """OpenGL <-> DirectX: negate the y component of (..., 3, H, W) normals (an involution)."""
    return torch.cat([normal[..., :1, :, :], -normal[..., 1:2, :, :], normal[..., 2:, :, :]], dim=-3)


def _periodic_gradients(height: torch.Tensor, depth: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Slopes dh/dx and dh/dy (x right, y up) of (..., 1, H, W) height, central differences
    with wrap, with the height range [0, 1] spanning ``depth`` times the width in pixels."""
    scale = depth * height.shape[-1] / 2.0
    dh_dcol = (torch.roll(height, -1, dims=-1) - torch.roll(height, 1, dims=-1)) * scale
    dh_drow = (torch.roll(height, -1, dims=-2) - torch.roll(height, 1, dims=-2)) * scale
    return dh_dcol, -dh_drow  # rows go down, y goes up


def normal_from_height(height: torch.Tensor, depth: float = DEFAULT_DEPTH) -> torch.Tensor:
    """Tangent-space OpenGL normals (..., 3, H, W) of a tileable (..., 1, H, W) height map.

    ``depth`` is the relief of the height range [0, 1] as a fraction of the texture width.
    The normal of the surface z = h(x, y) is (-dh/dx, -dh/dy, 1), normalised.
    """
    dx, dy = _periodic_gradients(height, depth)
    return renormalize(torch.cat([-dx, -dy, torch.ones_like(dx)], dim=-3))


MAX_SLOPE = 5.0  # the steepest slope height_from_normal integrates (tan 78.7 degrees)


def _normal_slopes(normal: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The surface slopes dh/dx, dh/dy (y up) that (..., 3, H, W) normals stand for, capped
    at MAX_SLOPE."""
    n = renormalize(normal.to(torch.float64))
    nz = n[..., 2:3, :, :].clamp_min(1e-3)
    p = -n[..., 0:1, :, :] / nz
    q = -n[..., 1:2, :, :] / nz
    steep = (p * p + q * q).sqrt().clamp_min(MAX_SLOPE) / MAX_SLOPE
    return p / steep, q / steep


#: A given height whose slopes anti-correlate this much with its normal map's is a depth map.
DEPTH_AGREEMENT = -0.5


def height_normal_agreement(height: torch.Tensor, normal: torch.Tensor) -> float:
    """Correlation between the slopes of a (1, H, W) height map and those that (3, H, W)
    normals stand for (the slopes :func:`relief_from_normals` fits): near +1 for a height
    the normals were made from, near -1 for a depth map (dark = high) or a height read
    upside down, near 0 for unrelated maps."""
    gx, gy = _periodic_gradients(height.to(torch.float64), 1.0)
    p, q = _normal_slopes(normal)
    a, b = torch.cat([gx, gy], dim=-3), torch.cat([p, q], dim=-3)
    a, b = a - a.mean(dim=(-2, -1), keepdim=True), b - b.mean(dim=(-2, -1), keepdim=True)
    den = float((a * a).sum().sqrt() * (b * b).sum().sqrt())
    return float((a * b).sum()) / den if den > 1e-20 else 0.0


def relief_depths(height: torch.Tensor, normal: torch.Tensor) -> torch.Tensor:
    """The displacement scale (..., 1, 1, 1), float64, of (..., 1, H, W) height maps that
    their (..., 3, H, W) normals imply, per leading index: the ``depth`` (relief of the
    height range [0, 1] as a fraction of the width) whose :func:`normal_from_height` slopes
    best match the normals' in least squares, as the paper sets its renders' displacement
    factor (Sec. 6). 0 where the height is flat or its slopes run against the normals'."""
    gx, gy = _periodic_gradients(height.to(torch.float64), 1.0)
    p, q = _normal_slopes(normal)
    num = (gx * p + gy * q).sum(dim=(-3, -2, -1), keepdim=True)
    den = (gx * gx + gy * gy).sum(dim=(-3, -2, -1), keepdim=True)
    return torch.where(den >= 1e-20, num / den.clamp_min(1e-20), torch.zeros_like(den)).clamp_min(0.0)


def relief_from_normals(height: torch.Tensor, normal: torch.Tensor) -> float | None:
    """:func:`relief_depths` of one (1, H, W) height map and its (3, H, W) normals, or None
    when the height is flat or its slopes run against the normals'."""
    depth = float(relief_depths(height, normal))
    return depth if depth > 0 else None


def height_from_normal(normal: torch.Tensor, depth: float = DEFAULT_DEPTH) -> torch.Tensor:
    """Integrate tileable OpenGL normals (..., 3, H, W) into a height map (..., 1, H, W).

    Periodic Frankot-Chellappa: the least-squares height whose central-difference slopes
    (the same operator as :func:`normal_from_height`) best match the slopes of the normals,
    solved exactly in the Fourier domain. The result is in the units of ``depth`` (height 1
    spans ``depth`` times the width) with zero mean; normalise it with
    :meth:`MaterialMaps.normalized_height`. Frequencies that central differences cannot
    see (Nyquist in both axes) are set to zero.

    Slopes are capped at MAX_SLOPE (79 degrees): a normal near the horizontal (painted and
    generated normal maps have a few) has a near-infinite slope, and without the cap those
    few pixels make a spike that fills the whole height range, leaving the rest flat once
    normalised.
    """
    p, q = _normal_slopes(normal)  # dh/dx, dh/dy (y up)
    h, w = normal.shape[-2:]
    scale = depth * w
    # Central difference along columns: (h[c+1] - h[c-1]) / 2 -> i sin(wx) in Fourier.
    wx = 2 * math.pi * torch.fft.fftfreq(w, dtype=torch.float64, device=normal.device)
    wy = 2 * math.pi * torch.fft.fftfreq(h, dtype=torch.float64, device=normal.device)
    sx = torch.sin(wx)[None, :]
    sy = torch.sin(wy)[:, None]
    dcol = 1j * sx  # operator on height along +column
    drow = 1j * sy  # operator on height along +row (down)
    # p = scale * Dcol h, q = -scale * Drow h
    p_hat = torch.fft.fft2(p / scale)
    q_hat = torch.fft.fft2(-q / scale)
    denom = sx**2 + sy**2
    num = torch.conj(dcol) * p_hat + torch.conj(drow) * q_hat
    safe = denom > 1e-12
    z_hat = torch.where(safe, num / torch.where(safe, denom, torch.ones_like(denom)), 0.0)
    z = torch.fft.ifft2(z_hat).real
    return z.to(normal.dtype)


def measure_normal_convention(normal: torch.Tensor, max_size: int = 512) -> dict:
    """Guess whether (3, H, W) normals *as read* are OpenGL or DirectX from integrability.

    A normal map of a real surface is the gradient field of a height, so its curl is small;
    read with the wrong green sign it is not. Returns the mean |curl| under each reading
    (relative to the mean slope), their ratio and a verdict ('gl', 'dx' or 'unsure' when
    they are within 25% of each other, as for isotropic, noise-like surfaces). Large maps
    are measured on their top-left ``max_size`` square.
    """
    n = renormalize(normal[..., :max_size, :max_size].to(torch.float64))  # curl is local
    nz = n[2].clamp_min(0.05)
    p, q = -n[0] / nz, -n[1] / nz  # slopes along x (right) and y (up) under the GL reading

    def d(t: torch.Tensor, dim: int) -> torch.Tensor:
        return (torch.roll(t, -1, dims=dim) - torch.roll(t, 1, dims=dim)) / 2

    # curl = dq/dx - dp/dy, with y = -row
    dq_dx, dp_dy = d(q, 1), -d(p, 0)
    slope = (p.abs().mean() + q.abs().mean()).clamp_min(1e-12)
    curl_gl = float((dq_dx - dp_dy).abs().mean() / slope)
    curl_dx = float((-dq_dx - dp_dy).abs().mean() / slope)
    ratio = curl_gl / max(curl_dx, 1e-12)
    verdict = "gl" if ratio < 0.8 else "dx" if ratio > 1.25 else "unsure"
    return {"curl_gl": curl_gl, "curl_dx": curl_dx, "ratio_gl_over_dx": ratio, "verdict": verdict}
