"""The microfacet BRDF of the paper (Sec. 3; Cook-Torrance with GGX, as in Karis 2013 and
Deschaintre et al. 2018): pure tensor functions, differentiable, any float dtype.

Conventions: direction tensors are unit vectors with the vector in dimension ``dim``
(default -3, i.e. (..., 3, H, W)); cosines and scalar maps broadcast against (..., 1, H, W).
Colours are **linear** RGB. ``alpha`` is the GGX width, alpha = roughness² (roughness is
the perceptual value stored in the maps).

- D: GGX / Trowbridge-Reitz normal distribution (Walter et al. 2007).
- V: the height-correlated Smith visibility term for GGX (Heitz 2014),
  V = G2 / (4 n.l n.v), so that the specular BRDF is D * V * F.
- F: Schlick's Fresnel approximation.
- Diffuse: Lambert, albedo / pi, scaled by (1 - metallic).
- Metallic workflow: F0 = mix(0.04, basecolor, metallic).
"""

from __future__ import annotations

import math

import torch

#: Smallest GGX alpha used, so that a roughness of 0 stays finite (a near-mirror).
MIN_ALPHA = 1e-3
#: Reflectance at normal incidence of dielectrics in the metallic workflow.
DIELECTRIC_F0 = 0.04


def roughness_to_alpha(roughness: torch.Tensor) -> torch.Tensor:
    """Perceptual roughness in [0, 1] -> GGX alpha = roughness², clamped to MIN_ALPHA."""
    return (roughness * roughness).clamp_min(MIN_ALPHA)


def dot(a: torch.Tensor, b: torch.Tensor, dim: int = -3) -> torch.Tensor:
    """Dot product along ``dim`` (of size 3), keeping it (size 1).

    Written as three products: torch's reductions over a short non-innermost axis are
    several times slower on the CPU (measured: norm over dim -3 was 65% of a flash render).
    """
    ax, ay, az = a.unbind(dim)
    bx, by, bz = b.unbind(dim)
    return (ax * bx + ay * by + az * bz).unsqueeze(dim)


def normalize(v: torch.Tensor, dim: int = -3, eps: float = 1e-12) -> torch.Tensor:
    return v * torch.rsqrt(dot(v, v, dim).clamp_min(eps * eps))


def ggx_d(n_dot_h: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
    """GGX normal distribution D(h) (1/sr); ``n_dot_h`` in [0, 1].

    D integrates to 1 in the projected sense: the integral of D(h) (n.h) over the
    hemisphere is 1 (a test checks it).
    """
    a2 = alpha * alpha
    c = n_dot_h.clamp(0.0, 1.0)
    denom = c * c * (a2 - 1.0) + 1.0
    return a2 / (math.pi * denom * denom)


def smith_ggx_visibility(n_dot_v: torch.Tensor, n_dot_l: torch.Tensor,
                         alpha: torch.Tensor) -> torch.Tensor:
    """Height-correlated Smith visibility V = G2(v, l) / (4 n.v n.l) for GGX (Heitz 2014).

    Cosines are clamped to a small positive value; the result is finite for every input.
    """
    a2 = alpha * alpha
    nv = n_dot_v.clamp_min(1e-4)
    nl = n_dot_l.clamp_min(1e-4)
    gv = nl * torch.sqrt(nv * nv * (1.0 - a2) + a2)
    gl = nv * torch.sqrt(nl * nl * (1.0 - a2) + a2)
    return 0.5 / (gv + gl)


def schlick_fresnel(f0: torch.Tensor, v_dot_h: torch.Tensor) -> torch.Tensor:
    """Schlick's Fresnel: F0 + (1 - F0)(1 - v.h)^5; ``f0`` linear RGB (..., 3, H, W)."""
    w = (1.0 - v_dot_h.clamp(0.0, 1.0)) ** 5
    return f0 + (1.0 - f0) * w


def specular_f0(basecolor_linear: torch.Tensor, metallic: torch.Tensor) -> torch.Tensor:
    """Metallic workflow: F0 = mix(0.04, basecolor, metallic), linear RGB."""
    return DIELECTRIC_F0 * (1.0 - metallic) + basecolor_linear * metallic


def diffuse_albedo(basecolor_linear: torch.Tensor, metallic: torch.Tensor) -> torch.Tensor:
    """Lambert albedo of the metallic workflow: basecolor * (1 - metallic), linear RGB."""
    return basecolor_linear * (1.0 - metallic)


def lambert(albedo: torch.Tensor) -> torch.Tensor:
    """Lambertian BRDF albedo / pi (1/sr)."""
    return albedo / math.pi


def cook_torrance(
    n: torch.Tensor,
    v: torch.Tensor,
    l: torch.Tensor,  # noqa: E741 - the usual name of the light direction
    f0: torch.Tensor,
    albedo: torch.Tensor,
    roughness: torch.Tensor,
) -> torch.Tensor:
    """BRDF times cosine, f(v, l) (n.l) = (D V F + albedo / pi) (n.l), for unit vectors n,
    v (to the viewer) and l (to the light) of shape (..., 3, H, W), specular reflectance
    ``f0`` and diffuse ``albedo`` (linear RGB); returns linear RGB (..., 3, H, W) in 1/sr.

    Zero where the light or the viewer is below the shading normal's horizon.
    """
    h = normalize(v + l)
    n_dot_l = dot(n, l)
    n_dot_v = dot(n, v)
    alpha = roughness_to_alpha(roughness)
    spec = ggx_d(dot(n, h), alpha) * smith_ggx_visibility(n_dot_v, n_dot_l, alpha) * schlick_fresnel(
        f0, dot(v, h))
    lit = (n_dot_l > 0) & (n_dot_v > 0)
    return torch.where(lit, (spec + lambert(albedo)) * n_dot_l.clamp_min(0.0), torch.zeros_like(spec))


def metallic_roughness(
    n: torch.Tensor,
    v: torch.Tensor,
    l: torch.Tensor,  # noqa: E741
    basecolor_linear: torch.Tensor,
    roughness: torch.Tensor,
    metallic: torch.Tensor,
) -> torch.Tensor:
    """:func:`cook_torrance` in the metallic workflow (F0 and albedo from basecolor and
    metallic), the plain sum of diffuse and specular as in the paper's model."""
    return cook_torrance(n, v, l, specular_f0(basecolor_linear, metallic),
                         diffuse_albedo(basecolor_linear, metallic), roughness)
