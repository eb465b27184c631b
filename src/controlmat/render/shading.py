"""Rendering a planar material sample (and any surface given per pixel) under lights.

Scene (DESIGN.md, "Rendering"): the sample is a 1-unit-wide rectangle in the plane z = 0,
centred at the origin, +x right and +y up in the image, its geometric normal +z. The
camera looks down -z from above the centre: orthographic (every view ray along -z), or
perspective with a field of view, placed so the sample fills the frame. Tangent space of
the normal map is the world frame (tangent +x, bitangent +y).

Everything is linear RGB radiance; exposure, tonemapping and sRGB encoding are separate
(render/tonemap.py). All functions are differentiable with respect to the maps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from controlmat.errors import InputError
from controlmat.material.maps import MaterialMaps
from controlmat.render import brdf, occlusion
from controlmat.render.envmap import (
    EnvSampler,
    brdf_lut,
    ggx_half_vectors,
    lookup_lut,
    shade_split_sum,
    specular_albedo,
    sun_lights,
)
from controlmat.render.lights import DirectionalLight, EnvironmentLight, FlashLight, PointLight

#: Rows rendered at once when no gradient is needed (bounds peak memory at large sizes).
CHUNK_PIXELS = 1 << 19


@dataclass
class Camera:
    """Orthographic (``fov`` None) or perspective camera above the sample's centre.

    ``distance`` is the camera height over the sample; by default the perspective camera
    sits where the sample's width fills the field of view, and the orthographic one at 1.0
    (it matters only for a flash). ``fov`` is the horizontal field of view in degrees.
    """

    fov: float | None = None
    distance: float | None = None
    #: Tilt of the camera away from the sample's normal (degrees) and its direction
    #: (azimuth, degrees): the camera moves on a sphere around the centre, still looking at
    #: it. Images stay aligned with the maps (a rectified photo): tilt changes the shading
    #: (view directions, flash position), not the pixel layout.
    tilt: float = 0.0
    tilt_azimuth: float = 0.0

    @property
    def height(self) -> float:
        if self.distance is not None:
            return float(self.distance)
        if self.fov is None:
            return 1.0
        return 0.5 / math.tan(math.radians(self.fov) / 2)

    @property
    def position(self) -> torch.Tensor:
        d = self.height
        t, a = math.radians(self.tilt), math.radians(self.tilt_azimuth)
        return torch.tensor([d * math.sin(t) * math.cos(a), d * math.sin(t) * math.sin(a), d * math.cos(t)])


def plane_points(height: int, width: int, row0: int = 0, rows: int | None = None,
                 dtype=torch.float32, device=None) -> torch.Tensor:
    """World positions (3, rows, W) of pixel centres of an H x W sample 1 unit wide."""
    rows = height - row0 if rows is None else rows
    aspect = height / width
    x = (torch.arange(width, dtype=dtype, device=device) + 0.5) / width - 0.5
    y = aspect * (0.5 - (torch.arange(row0, row0 + rows, dtype=dtype, device=device) + 0.5) / height)
    yy, xx = torch.meshgrid(y, x, indexing="ij")
    return torch.stack([xx, yy, torch.zeros_like(xx)])


def view_directions(points: torch.Tensor, camera: Camera) -> torch.Tensor:
    """Unit directions (..., 3, H, W) from the surface to the camera."""
    if camera.fov is None:
        t, a = math.radians(camera.tilt), math.radians(camera.tilt_azimuth)
        v = torch.zeros_like(points)
        v[..., 0, :, :] = math.sin(t) * math.cos(a)
        v[..., 1, :, :] = math.sin(t) * math.sin(a)
        v[..., 2, :, :] = math.cos(t)
        return v
    cam = camera.position.to(points)[:, None, None]
    return brdf.normalize(cam - points)


@dataclass
class ShadingInputs:
    """Per-pixel inputs of :func:`shade`: everything (..., C, H, W), world frame."""

    points: torch.Tensor  # (3,) positions
    normals: torch.Tensor  # unit shading normals
    views: torch.Tensor  # unit directions to the camera
    basecolor: torch.Tensor  # linear RGB
    roughness: torch.Tensor
    metallic: torch.Tensor
    horizons: torch.Tensor | None = None  # (..., 8, H, W) horizon tangents: self-occlusion


def _vec(value, like: torch.Tensor) -> torch.Tensor:
    return torch.as_tensor(value, dtype=like.dtype, device=like.device).reshape(3, 1, 1)


def shade(s: ShadingInputs, lights: list, camera: Camera, *, energy_conserving: bool = True,
          to_env: torch.Tensor | None = None) -> torch.Tensor:
    """Outgoing radiance (..., 3, H, W) towards the camera, summed over ``lights``.

    ``energy_conserving`` (default) weights the diffuse term by 1 - E_spec(n.v), the
    directional albedo of the specular lobe, so that no material reflects more than it
    receives (white furnace); ``False`` is the plain sum of the paper's model (Deschaintre
    et al. 2018), which exceeds 1 by up to ~5% for white dielectrics. ``to_env`` (3, 3)
    rotates world directions into the environment frame (identity for the plane).
    """
    n, v = s.normals, s.views
    f0 = brdf.specular_f0(s.basecolor, s.metallic)
    albedo = brdf.diffuse_albedo(s.basecolor, s.metallic)
    n_dot_v = brdf.dot(n, v).clamp_min(0.0)
    lut_ab = lookup_lut(brdf_lut().to(n.device), n_dot_v, s.roughness)
    spec_albedo = specular_albedo(lut_ab, f0)
    if energy_conserving:
        albedo = albedo * (1.0 - spec_albedo.mean(dim=-3, keepdim=True).clamp(0, 1))
    out = torch.zeros_like(s.basecolor)
    ao = None if s.horizons is None else occlusion.ambient_occlusion(s.horizons)
    for light in lights:
        if isinstance(light, EnvironmentLight):
            r = 2 * n_dot_v * n - v
            n_env, r_env = _rotate(n, to_env), _rotate(r, to_env)
            env_light = shade_split_sum(light, n_env, r_env, s.roughness, spec_albedo, albedo)
            out = out + (env_light if ao is None else env_light * ao)
            for d_env, irradiance, spread in sun_lights(light):
                d_world = d_env if to_env is None else to_env.to(d_env).T @ d_env
                l = brdf.normalize(d_world.to(n).reshape(3, 1, 1).expand_as(n))  # noqa: E741
                # An extended source seen through a sharp lobe: widen the lobe by the
                # source's angular spread (alpha'² = alpha² + spread²).
                rough = (s.roughness**4 + spread**2) ** 0.25 if spread > 0 else s.roughness
                f = brdf.cook_torrance(n, v, l, f0, albedo, rough)
                if s.horizons is not None:
                    f = f * occlusion.sun_visibility(s.horizons, d_world, spread)
                out = out + f * irradiance.to(n).reshape(3, 1, 1)
            continue
        if isinstance(light, DirectionalLight):
            l = brdf.normalize(_vec(light.direction, n).expand_as(n))  # noqa: E741
            e = _vec(light.irradiance, n)
            if s.horizons is not None:
                e = e * occlusion.sun_visibility(s.horizons, torch.as_tensor(light.direction))
        elif isinstance(light, PointLight | FlashLight):
            pos = camera.position if isinstance(light, FlashLight) else light.position
            delta = _vec(pos, n) - s.points
            dist2 = (delta * delta).sum(dim=-3, keepdim=True).clamp_min(1e-8)
            l = delta / dist2.sqrt()  # noqa: E741
            e = _vec(light.intensity, n) / dist2
        else:
            raise TypeError(f"not a light: {light!r}")
        f = brdf.cook_torrance(n, v, l, f0, albedo, s.roughness)
        out = out + f * e
    return out


def _rotate(d: torch.Tensor, m: torch.Tensor | None) -> torch.Tensor:
    if m is None:
        return d
    return torch.einsum("ij,...jhw->...ihw", m.to(d), d)


def check_material(maps: MaterialMaps) -> None:
    """Refuse NaN/inf maps with a clear error (sizes are checked by MaterialMaps)."""
    maps.check_finite("material to render")


def render(
    maps: MaterialMaps,
    lights: list,
    camera: Camera | None = None,
    *,
    energy_conserving: bool = True,
    self_occlusion: bool = False,
) -> torch.Tensor:
    """Linear radiance (..., 3, H, W) of the planar sample seen by ``camera`` (default
    orthographic) under the sum of ``lights``.

    ``self_occlusion``: the relief shadows itself (render/occlusion.py: ambient occlusion
    of the environment, shadows from the suns and directional lights), as in a ray-traced
    render or a photograph; off, each pixel is shaded by its normal alone.

    Batched materials render in one go. Without autograd, large images render in row
    chunks so that peak memory stays a small multiple of the material's size.
    """
    check_material(maps)
    if not lights:
        raise InputError("render needs at least one light")
    camera = camera or Camera()
    h, w = maps.shape
    grad = torch.is_grad_enabled() and any(t.requires_grad for t in maps.maps().values())
    step = h if grad else max(1, CHUNK_PIXELS // w)
    horizons = None
    if self_occlusion:
        horizons = occlusion.horizon_tangents(occlusion.relief_px(maps.height, maps.normal))
    outs = []
    for row0 in range(0, h, step):
        rows = min(step, h - row0)
        part = maps if rows == h else maps.crop(row0, 0, rows, w, wrap=False)
        pts = plane_points(h, w, row0, rows, dtype=maps.dtype, device=maps.device)
        s = ShadingInputs(
            points=pts,
            normals=part.unit_normal(),
            views=view_directions(pts, camera),
            basecolor=part.basecolor_linear(),
            roughness=part.roughness,
            metallic=part.metallic,
            horizons=None if horizons is None else horizons[..., row0:row0 + rows, :],
        )
        outs.append(shade(s, lights, camera, energy_conserving=energy_conserving))
    return outs[0] if len(outs) == 1 else torch.cat(outs, dim=-2)


# --------------------------------------------------------------------------- reference
def render_env_reference(
    maps: MaterialMaps,
    env: EnvironmentLight,
    camera: Camera | None = None,
    *,
    samples: int = 1024,
    generator: torch.Generator | None = None,
    energy_conserving: bool = True,
) -> torch.Tensor:
    """Monte-Carlo reference of :func:`render` under one environment map (float64).

    Per pixel, ``samples`` directions from a mixture of GGX half-vector sampling, cosine
    sampling and environment importance sampling, each weighted by the mixture pdf
    (one-sample MIS, balance heuristic): unbiased for the same BRDF. Slow; for tests.
    """
    g = generator if generator is not None else torch.Generator().manual_seed(torch.seed())
    camera = camera or Camera()
    m = maps.to(dtype=torch.float64)
    h, w = m.shape
    pts = plane_points(h, w, dtype=torch.float64)
    n = m.unit_normal().reshape(3, -1).T  # (P, 3)
    v = view_directions(pts, camera).reshape(3, -1).T
    base = m.basecolor_linear().reshape(3, -1).T
    rough = m.roughness.reshape(-1, 1)
    metal = m.metallic.reshape(-1, 1)
    alpha = brdf.roughness_to_alpha(rough)
    f0 = base * metal + brdf.DIELECTRIC_F0 * (1 - metal)
    albedo = base * (1 - metal)
    n_dot_v = (n * v).sum(-1, keepdim=True).clamp_min(0)
    if energy_conserving:
        lut_ab = lookup_lut(brdf_lut().double(), n_dot_v.T.reshape(1, 1, -1), rough.T.reshape(1, 1, -1))
        e_spec = f0 * lut_ab[0, 0].reshape(-1, 1) + lut_ab[1, 0].reshape(-1, 1)
        albedo = albedo * (1 - e_spec.mean(-1, keepdim=True).clamp(0, 1))
    sampler = EnvSampler(env)
    p = n.shape[0]
    u = torch.rand(4, p, samples, generator=g, dtype=torch.float64)
    choice = u[3]
    # strategy 1: GGX half vectors around n
    hl = ggx_half_vectors(u[0], u[1], alpha.expand(p, samples))
    t, b = _tangents(n)
    hv = hl[..., 0:1] * t[:, None] + hl[..., 1:2] * b[:, None] + hl[..., 2:3] * n[:, None]
    l_ggx = 2 * (hv * v[:, None]).sum(-1, keepdim=True) * hv - v[:, None]
    # strategy 2: cosine around n
    r = u[0].sqrt()
    phi = 2 * math.pi * u[1]
    lc = torch.stack([r * phi.cos(), r * phi.sin(), (1 - u[0]).clamp_min(0).sqrt()], -1)
    l_cos = lc[..., 0:1] * t[:, None] + lc[..., 1:2] * b[:, None] + lc[..., 2:3] * n[:, None]
    # strategy 3: the environment
    l_env = sampler.sample(u[0], u[1], u[2])
    third = 1.0 / 3.0
    l = torch.where((choice < third)[..., None], l_ggx, torch.where((choice < 2 * third)[..., None], l_cos, l_env))  # noqa: E741
    l = l / l.norm(dim=-1, keepdim=True).clamp_min(1e-12)  # noqa: E741
    hh = l + v[:, None]
    hh = hh / hh.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    n_dot_l = (n[:, None] * l).sum(-1)
    n_dot_h = (n[:, None] * hh).sum(-1)
    v_dot_h = (v[:, None] * hh).sum(-1)
    d = brdf.ggx_d(n_dot_h, alpha)
    pdf_ggx = d * n_dot_h.clamp_min(0) / (4 * v_dot_h.abs().clamp_min(1e-12))
    pdf_cos = n_dot_l.clamp_min(0) / math.pi
    pdf = third * (pdf_ggx + pdf_cos + sampler.pdf(l))
    vis = brdf.smith_ggx_visibility(n_dot_v.expand_as(n_dot_l), n_dot_l, alpha)
    fres = f0[:, None] + (1 - f0[:, None]) * ((1 - v_dot_h.clamp(0, 1)) ** 5)[..., None]
    f = (d * vis)[..., None] * fres + albedo[:, None] / math.pi
    lit = ((n_dot_l > 0) & (n_dot_v > 0)).double()[..., None]
    contrib = f * n_dot_l.clamp_min(0)[..., None] * sampler.radiance(l) * lit / pdf.clamp_min(1e-12)[..., None]
    est = contrib.mean(1)  # (P, 3)
    return est.T.reshape(3, h, w)


def _tangents(n: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    from controlmat.render.envmap import _frame

    return _frame(n)
