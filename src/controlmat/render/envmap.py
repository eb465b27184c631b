"""Environment lighting two ways.

1. Split-sum (Karis 2013), fast: the radiance convolved with GGX lobes for a ladder of
   roughness levels (prefiltered with filtered importance sampling, Colbert & Krivanek
   2007), a BRDF lookup table of the scale and bias applied to F0, and a diffuse
   irradiance map (the exact cosine convolution of a downsampled map, by FFT along longitude).
2. Monte-Carlo reference, slow and unbiased: per pixel, directions drawn from a mixture of
   GGX (visible normals of the lobe), cosine and environment-luminance sampling, weighted
   by the mixture pdf (one-sample multiple importance sampling, balance heuristic).

Both use the BRDF of render/brdf.py, including the energy-conserving diffuse weight
(1 - E_spec(n.v)) of render/shading.py when it is on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import torch
import torch.nn.functional as F

from controlmat.render import brdf
from controlmat.render.lights import (
    EnvironmentLight,
    _grid,
    _pad_wrap,
    direction_to_uv,
    downsample_equirect,
    equirect_directions,
    equirect_solid_angles,
)

#: Roughness levels of the prefiltered ladder (perceptual roughness, evenly spaced).
NUM_LEVELS = 8
#: Resolution (height) at which each level is stored and sampled; sharp levels need more.
STORE_HEIGHT = 256
LEVEL_HEIGHTS = (256, 128, 64, 64, 32, 32, 32, 32)
PREFILTER_SAMPLES = (0, 64, 128, 128, 384, 384, 384, 384)  # per level: sharp levels have many directions
IRRADIANCE_HEIGHT = 32
LUT_SIZE = 64


def hammersley(n: int, dtype=torch.float64) -> tuple[torch.Tensor, torch.Tensor]:
    """The Hammersley point set in [0, 1)²: (i / n, radical inverse of i in base 2)."""
    i = torch.arange(n, dtype=torch.int64)
    bits = i.clone()
    rev = torch.zeros(n, dtype=torch.float64)
    scale = 0.5
    for _ in range(max(1, int(math.ceil(math.log2(max(n, 2)))))):
        rev += (bits & 1).double() * scale
        bits >>= 1
        scale *= 0.5
    return ((i.double() + 0.5) / n).to(dtype), rev.to(dtype)


def ggx_half_vectors(u1: torch.Tensor, u2: torch.Tensor, alpha: float | torch.Tensor) -> torch.Tensor:
    """Half vectors around +z distributed as D(h)(n.h) (shape (..., 3) from (...) inputs)."""
    a2 = torch.as_tensor(alpha, dtype=u1.dtype) ** 2
    cos_t = torch.sqrt((1 - u1) / (1 + (a2 - 1) * u1))
    sin_t = torch.sqrt((1 - cos_t * cos_t).clamp_min(0))
    phi = 2 * math.pi * u2
    return torch.stack([sin_t * phi.cos(), sin_t * phi.sin(), cos_t], dim=-1)


def _frame(n: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Orthonormal tangents (t, b) of unit vectors n (..., 3) (Duff et al. 2017)."""
    x, y, z = n.unbind(-1)
    sign = torch.where(z >= 0, torch.ones_like(z), -torch.ones_like(z))
    a = -1.0 / (sign + z)
    b = x * y * a
    t = torch.stack([1 + sign * x * x * a, sign * b, -sign * x], -1)
    bt = torch.stack([b, sign + y * y * a, -y], -1)
    return t, bt


# --------------------------------------------------------------------------- BRDF LUT
@lru_cache(maxsize=4)
def brdf_lut(size: int = LUT_SIZE, samples: int = 512) -> torch.Tensor:
    """Split-sum scale and bias (2, size, size): E_spec = F0 * A + B for the GGX lobe with
    height-correlated Smith visibility and Schlick Fresnel. Rows index roughness (0 to 1),
    columns n.v (0 to 1), at texel centres. Deterministic (Hammersley points)."""
    nv = (torch.arange(size, dtype=torch.float64) + 0.5) / size
    rough = (torch.arange(size, dtype=torch.float64) + 0.5) / size
    alpha = brdf.roughness_to_alpha(rough)[:, None, None]  # (R, 1, 1)
    v = torch.stack([torch.sqrt(1 - nv * nv), torch.zeros_like(nv), nv], -1)[None, :, None]  # (1,V,1,3)
    u1, u2 = hammersley(samples)
    a2 = alpha * alpha
    cos_t = torch.sqrt((1 - u1) / (1 + (a2 - 1) * u1))  # (R, 1, S)
    sin_t = torch.sqrt((1 - cos_t**2).clamp_min(0))
    phi = 2 * math.pi * u2
    h = torch.stack([sin_t * phi.cos(), sin_t * phi.sin(), cos_t.expand_as(sin_t * phi.cos())], -1)
    v_dot_h = (v * h).sum(-1)  # (R, V, S)
    l = 2 * v_dot_h[..., None] * h - v  # noqa: E741
    n_dot_l = l[..., 2]
    n_dot_h = h[..., 2].expand_as(n_dot_l)
    nvb = nv[None, :, None].expand_as(n_dot_l)
    vis = brdf.smith_ggx_visibility(nvb, n_dot_l, alpha)
    # weight = f * n.l / pdf with pdf = D (n.h) / (4 v.h)  ->  4 V n.l v.h / n.h
    w = torch.where(n_dot_l > 0, 4 * vis * n_dot_l * v_dot_h.clamp_min(0) / n_dot_h.clamp_min(1e-8), 0)
    fc = (1 - v_dot_h.clamp(0, 1)) ** 5
    a = (w * (1 - fc)).mean(-1)
    b = (w * fc).mean(-1)
    return torch.stack([a, b]).float()


def lookup_lut(lut: torch.Tensor, n_dot_v: torch.Tensor, roughness: torch.Tensor) -> torch.Tensor:
    """(A, B) of the LUT at (..., 1, H, W) cosines and roughness -> (..., 2, H, W)."""
    lead, (h, w) = n_dot_v.shape[:-3], n_dot_v.shape[-2:]
    x = n_dot_v.reshape(-1, h, w).clamp(0, 1) * 2 - 1
    y = roughness.expand_as(n_dot_v).reshape(-1, h, w).clamp(0, 1) * 2 - 1
    grid = torch.stack([x, y], -1)
    src = lut.to(n_dot_v.dtype)[None].expand(grid.shape[0], -1, -1, -1)
    out = F.grid_sample(src, grid, mode="bilinear", padding_mode="border", align_corners=False)
    return out.reshape(*lead, 2, h, w)


def specular_albedo(lut_ab: torch.Tensor, f0: torch.Tensor) -> torch.Tensor:
    """Directional albedo of the specular lobe E_spec = F0 A + B (linear RGB)."""
    return f0 * lut_ab[..., 0:1, :, :] + lut_ab[..., 1:2, :, :]


# --------------------------------------------------------------------------- prefiltering
@dataclass
class Prefiltered:
    """Split-sum data of one environment map (without its rotation and intensity)."""

    levels: torch.Tensor  # (3, NUM_LEVELS, Hs, 2 Hs + 2), wrapped, for 3-D grid_sample
    irradiance: torch.Tensor  # (3, Hi, 2 Hi + 2), wrapped, E(n) for unit radiance scale
    store_width: int
    irradiance_width: int
    #: Suns taken out of the map and shaded exactly as directional lights: (direction in
    #: the unrotated env frame (3,), irradiance RGB (3,), angular spread in radians).
    suns: list = field(default_factory=list)


def _mip_stack(env: torch.Tensor) -> tuple[torch.Tensor, int]:
    """Area-filtered mip levels of an equirect map, all resized back to the base size and
    stacked for trilinear lookups: (3, L, H, W + 2) wrapped; returns it and the base height."""
    base_h = min(env.shape[-2], 512)
    base = downsample_equirect(env, base_h)
    mips, h = [base], base_h
    while h > 4:
        h //= 2
        small = downsample_equirect(base, h)
        mips.append(F.interpolate(small[None], size=base.shape[-2:], mode="bilinear",
                                  align_corners=False)[0])
    stack = torch.stack([_pad_wrap(m) for m in mips], dim=1)
    return stack, base_h


def _trilinear(stack: torch.Tensor, u: torch.Tensor, v: torch.Tensor, z: torch.Tensor,
               width: int) -> torch.Tensor:
    """Look up a (C, L, H, W + 2) wrapped stack at (u, v) in [0, 1) and level coordinate z in
    [0, L - 1]; inputs of any equal shape S -> (C, *S)."""
    shape = u.shape
    depth = stack.shape[1]
    gx = _grid(u.reshape(-1), v.reshape(-1), width)
    gz = (z.reshape(-1) + 0.5) / depth * 2 - 1
    grid = torch.cat([gx, gz[:, None]], -1).view(1, 1, 1, -1, 3).to(stack.dtype)
    out = F.grid_sample(stack[None], grid, mode="bilinear", padding_mode="border",
                        align_corners=False)
    return out.view(stack.shape[0], *shape)


def prefilter(env: torch.Tensor, samples: tuple[int, ...] = PREFILTER_SAMPLES) -> Prefiltered:
    """Split-sum prefiltering of a (3, H, 2H) radiance map (env frame).

    Each level holds the radiance around a reflection direction r weighted by Karis's
    kernel D(h) (n.l) with v = n = r, by filtered importance sampling of the mip pyramid
    (a brute-force convolution of the broad levels was measured slower and no better).
    """
    env = env.float()
    stack, base_h = _mip_stack(env)
    base_w = 2 * base_h
    texel = 4 * math.pi / (base_h * base_w)
    levels = []
    for k in range(NUM_LEVELS):
        rough = k / (NUM_LEVELS - 1)
        alpha = float(brdf.roughness_to_alpha(torch.tensor(rough)))
        lh = LEVEL_HEIGHTS[k]
        if k == 0:
            out = downsample_equirect(env, lh)
        else:
            u1, u2 = hammersley(samples[k], torch.float32)
            n = equirect_directions(lh, 2 * lh).reshape(3, -1).T  # (P, 3)
            h_local = ggx_half_vectors(u1, u2, alpha)  # (S, 3) around +z
            t, b = _frame(n)
            h = (h_local[None, :, 0:1] * t[:, None] + h_local[None, :, 1:2] * b[:, None]
                 + h_local[None, :, 2:3] * n[:, None])  # (P, S, 3)
            n_dot_h = h_local[:, 2][None].expand(h.shape[:2])
            l = 2 * n_dot_h[..., None] * h - n[:, None]  # noqa: E741 - v = n
            n_dot_l = (l * n[:, None]).sum(-1)
            pdf = brdf.ggx_d(n_dot_h, torch.tensor(alpha)) / 4  # D (n.h) / (4 v.h), v = n
            lod = (0.5 * torch.log2((1.0 / (samples[k] * pdf)) / texel)).clamp(0, stack.shape[1] - 1)
            lu, lv = direction_to_uv(l.permute(2, 0, 1))
            rad = _trilinear(stack, lu, lv, lod, base_w)  # (3, P, S)
            wgt = n_dot_l.clamp_min(0)[None]  # Karis's n.l weighting
            out = ((rad * wgt).sum(-1) / wgt.sum(-1).clamp_min(1e-8)).reshape(3, lh, 2 * lh)
        levels.append(F.interpolate(out[None], size=(STORE_HEIGHT, 2 * STORE_HEIGHT),
                                    mode="bilinear", align_corners=False)[0])
    level_stack = torch.stack([_pad_wrap(lv) for lv in levels], dim=1)
    return Prefiltered(level_stack, _pad_wrap(irradiance_map(env)), 2 * STORE_HEIGHT,
                       2 * IRRADIANCE_HEIGHT)


def irradiance_map(env: torch.Tensor, height: int = IRRADIANCE_HEIGHT) -> torch.Tensor:
    """Irradiance E(n) = integral of L(l) max(n.l, 0) dl (3, height, 2 height), summed exactly
    over every texel of a solid-angle-weighted copy of the map of at least 128 rows (fine
    enough for low suns, whose cosine changes fast), a multiple of ``height``.

    The cosine between an output direction and a source texel depends on their rows and on
    the difference of their longitudes only, and the output longitudes fall on the source
    grid every ``ratio`` texels (at a fixed half-texel offset). So each output row is a
    circular cross-correlation along longitude, summed over the source rows, and the FFT
    gives the same sums as the brute-force double loop (:func:`irradiance_brute_force`) about
    20 times faster (bench/render.py).
    """
    ratio = -(-128 // height)
    sh, sw = ratio * height, 2 * ratio * height
    src = downsample_equirect(env.double(), sh) * equirect_solid_angles(sh, sw, torch.float64)
    theta_s = (torch.arange(sh, dtype=torch.float64) + 0.5) * (math.pi / sh)
    theta_o = (torch.arange(height, dtype=torch.float64) + 0.5) * (math.pi / height)
    # longitude of source texel k minus that of output texel b, at k - ratio b = m (mod sw)
    dphi = (torch.arange(sw, dtype=torch.float64) - (ratio - 1) / 2) * (2 * math.pi / sw)
    cos = (theta_o.sin()[:, None, None] * theta_s.sin()[None, :, None] * dphi.cos()
           + theta_o.cos()[:, None, None] * theta_s.cos()[None, :, None])  # (height, sh, sw)
    spectrum = torch.fft.rfft(src, dim=-1)[:, None] * torch.fft.rfft(cos.clamp_min(0), dim=-1).conj()
    corr = torch.fft.irfft(spectrum.sum(-2), n=sw, dim=-1)  # (3, height, sw): shifts 0..sw-1
    return corr[..., ::ratio].float().contiguous()


def irradiance_brute_force(env: torch.Tensor, height: int = IRRADIANCE_HEIGHT) -> torch.Tensor:
    """:func:`irradiance_map` as the plain double loop over output and source texels (the
    reference the tests hold the fast one to)."""
    ratio = -(-128 // height)
    sh = ratio * height
    src = downsample_equirect(env.double(), sh)
    dirs = equirect_directions(sh, 2 * sh, torch.float64).reshape(3, -1)
    rad = (src.reshape(3, -1) * equirect_solid_angles(sh, 2 * sh, torch.float64).reshape(1, -1)).T
    out = equirect_directions(height, 2 * height, torch.float64).reshape(3, -1).T
    rows = [(block @ dirs).clamp_min(0) @ rad for block in out.split(256)]  # 256 x P_src at a time
    return torch.cat(rows).T.reshape(3, height, 2 * height).float()


#: A sun is the compact region (within SUN_RADIUS_DEG of the brightest texel) brighter than
#: SUN_THRESHOLD x the peak (and 30x the mean), if it holds at least SUN_MIN_ENERGY of the
#: map's energy above that level.
SUN_RADIUS_DEG = 6.0
SUN_THRESHOLD = 0.01
SUN_MIN_ENERGY = 0.05
#: Only compact sources (energy-weighted RMS radius at most this) are taken out.
SUN_MAX_SPREAD_DEG = 1.5


def extract_sun(env: torch.Tensor) -> tuple[torch.Tensor, list]:
    """Split a (3, H, 2H) map into a residual map and at most one sun.

    Split-sum shading is accurate for smooth lighting but not for a compact, very bright
    source seen through a wide lobe (measured: up to 35% error for rough metals under a
    clear-sky HDR). The part of the sun above a threshold is removed (the texels are
    clipped to the threshold, keeping their colour) and returned as a directional light of
    the same irradiance, which :func:`shade` evaluates with the exact BRDF.
    """
    h, w = env.shape[-2:]
    lum = 0.2126 * env[0] + 0.7152 * env[1] + 0.0722 * env[2]
    sa = equirect_solid_angles(h, w, env.dtype)[0]
    peak = lum.max()
    total = (lum * sa).sum()
    mean = total / (4 * math.pi)
    thresh = torch.maximum(peak * SUN_THRESHOLD, 30 * mean)
    dirs = equirect_directions(h, w, env.dtype)
    idx = int(torch.argmax(lum))
    centre = dirs.reshape(3, -1)[:, idx]
    near = (dirs * centre[:, None, None]).sum(0) > math.cos(math.radians(SUN_RADIUS_DEG))
    mask = near & (lum > thresh)
    excess = torch.where(mask, lum - thresh, torch.zeros_like(lum))
    if float((excess * sa).sum()) < SUN_MIN_ENERGY * float(total):
        return env, []
    scale = torch.where(mask, thresh / lum.clamp_min(1e-30), torch.ones_like(lum))
    residual = env * scale
    taken = (env - residual) * sa  # (3, H, W) radiance x solid angle
    irradiance = taken.sum((1, 2))
    weight = (0.2126 * taken[0] + 0.7152 * taken[1] + 0.0722 * taken[2])
    direction = (dirs * weight).sum((1, 2))
    direction = direction / direction.norm().clamp_min(1e-12)
    cos = (dirs * direction[:, None, None]).sum(0).clamp(-1, 1)
    spread = float(torch.sqrt((weight * torch.acos(cos) ** 2).sum() / weight.sum().clamp_min(1e-30)))
    if spread > math.radians(SUN_MAX_SPREAD_DEG):
        # An extended source (a softbox, a bright sky patch): as a point it makes sharp
        # highlights far too bright (measured), so it stays in the map.
        return env, []
    return residual, [(direction, irradiance, spread)]


def get_prefiltered(env: EnvironmentLight) -> Prefiltered:
    """The split-sum data of ``env`` (its sun taken out, :func:`extract_sun`), computed on
    first use and cached on the object."""
    if "prefiltered" not in env._cache:
        residual, suns = extract_sun(env.radiance.float())
        pre = prefilter(residual)
        pre.suns = suns
        env._cache["prefiltered"] = pre
    return env._cache["prefiltered"]


def sun_lights(env: EnvironmentLight) -> list:
    """The suns of ``env`` as (direction in the rotated env frame, irradiance, angular
    spread) triples, irradiance scaled by the map's intensity."""
    out = []
    c, s_ = math.cos(env.rotation_rad), math.sin(env.rotation_rad)
    for d, e, spread in get_prefiltered(env).suns:
        rotated = torch.stack([c * d[0] - s_ * d[1], s_ * d[0] + c * d[1], d[2]])
        out.append((rotated, e * env.intensity, spread))
    return out


def shade_split_sum(
    env: EnvironmentLight,
    n_env: torch.Tensor,
    r_env: torch.Tensor,
    roughness: torch.Tensor,
    spec_scale: torch.Tensor,
    diffuse: torch.Tensor,
) -> torch.Tensor:
    """Split-sum radiance (..., 3, H, W): prefiltered(r, roughness) * spec_scale + diffuse /
    pi * E(n). ``n_env``, ``r_env`` are shading normals and reflected view directions in
    the env frame; ``spec_scale`` = F0 A + B; ``diffuse`` is the (weighted) diffuse albedo."""
    pre = get_prefiltered(env)
    lead, (h, w) = n_env.shape[:-3], n_env.shape[-2:]
    rot = env.rotation_rad
    ru, rv = direction_to_uv(r_env, rot)
    z = roughness.expand(*lead, 1, h, w)[..., 0, :, :].clamp(0, 1) * (NUM_LEVELS - 1)
    spec = _trilinear(pre.levels.to(n_env.dtype), ru, rv, z, pre.store_width)
    nu, nv = direction_to_uv(n_env, rot)
    grid = _grid(nu.reshape(1, -1), nv.reshape(1, -1), pre.irradiance_width)[None].to(n_env.dtype)
    irr = F.grid_sample(pre.irradiance.to(n_env.dtype)[None], grid.reshape(1, 1, -1, 2),
                        mode="bilinear", padding_mode="border", align_corners=False)
    irr = irr.reshape(3, *lead, h, w)
    spec = spec.movedim(0, -3) if lead else spec
    irr = irr.movedim(0, -3) if lead else irr
    return env.intensity * (spec * spec_scale + diffuse / math.pi * irr)


# --------------------------------------------------------------------------- Monte Carlo
class EnvSampler:
    """Importance sampling of an environment map by luminance x solid angle."""

    def __init__(self, env: EnvironmentLight):
        rad = env.radiance.double()
        self.env = env
        self.h, self.w = rad.shape[-2:]
        lum = (0.2126 * rad[0] + 0.7152 * rad[1] + 0.0722 * rad[2])
        sa = equirect_solid_angles(self.h, self.w, torch.float64)[0]
        weight = lum * sa + 1e-12
        self.pmf = (weight / weight.sum()).reshape(-1)
        self.cdf = torch.cumsum(self.pmf, 0)
        self.sa = sa.reshape(-1)

    def sample(self, u1: torch.Tensor, u2: torch.Tensor, u3: torch.Tensor) -> torch.Tensor:
        """Directions (..., 3) in the (rotated) env frame, from uniforms of shape (...)."""
        idx = torch.searchsorted(self.cdf, u1.reshape(-1) * self.cdf[-1]).clamp(max=self.pmf.numel() - 1)
        row, col = idx // self.w, idx % self.w
        t0 = row.double() * math.pi / self.h
        t1 = (row.double() + 1) * math.pi / self.h
        cos_t = t0.cos() - u2.reshape(-1) * (t0.cos() - t1.cos())  # uniform in solid angle
        sin_t = (1 - cos_t**2).clamp_min(0).sqrt()
        phi = (col.double() + u3.reshape(-1)) * 2 * math.pi / self.w + self.env.rotation_rad
        d = torch.stack([sin_t * phi.cos(), sin_t * phi.sin(), cos_t], -1)
        return d.reshape(*u1.shape, 3)

    def pdf(self, d: torch.Tensor) -> torch.Tensor:
        """Solid-angle pdf of directions (..., 3) (rotated env frame)."""
        x, y, z = d.unbind(-1)
        phi = torch.remainder(torch.atan2(y, x) - self.env.rotation_rad, 2 * math.pi)
        theta = torch.acos(z.clamp(-1, 1))
        row = (theta / math.pi * self.h).long().clamp(0, self.h - 1)
        col = (phi / (2 * math.pi) * self.w).long().clamp(0, self.w - 1)
        idx = row * self.w + col
        return self.pmf[idx] / self.sa[idx]

    def radiance(self, d: torch.Tensor) -> torch.Tensor:
        """Nearest-texel radiance (..., 3) (the distribution sampled above is piecewise
        constant, so the estimator matches the map exactly)."""
        x, y, z = d.unbind(-1)
        phi = torch.remainder(torch.atan2(y, x) - self.env.rotation_rad, 2 * math.pi)
        theta = torch.acos(z.clamp(-1, 1))
        row = (theta / math.pi * self.h).long().clamp(0, self.h - 1)
        col = (phi / (2 * math.pi) * self.w).long().clamp(0, self.w - 1)
        rad = self.env.radiance.double().reshape(3, -1)[:, row * self.w + col]
        return rad.movedim(0, -1) * self.env.intensity
