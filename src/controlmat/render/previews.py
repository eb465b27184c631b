"""Previews people look at: a render under a named rig, clay, N x N tiling, a sphere."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from controlmat.errors import InputError
from controlmat.material.maps import MaterialMaps, renormalize
from controlmat.render.lights import named_light
from controlmat.render.shading import Camera, ShadingInputs, render, shade

#: Clay: a mid-grey (sRGB 0.5) dielectric of fixed roughness, keeping normals and height.
CLAY_BASECOLOR = 0.5
CLAY_ROUGHNESS = 0.6

#: World -> environment frame for the sphere scene (world +y up becomes the env zenith).
SPHERE_TO_ENV = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def clay(maps: MaterialMaps) -> MaterialMaps:
    """The material's geometry in grey clay (the paper's "Clay" renders)."""
    grey = torch.full_like(maps.basecolor, CLAY_BASECOLOR)
    return MaterialMaps(grey, maps.normal, maps.height, torch.full_like(maps.roughness, CLAY_ROUGHNESS),
                        torch.zeros_like(maps.metallic), maps.opacity, maps.height_range, dict(maps.meta))


def tiled(maps: MaterialMaps, n: int) -> MaterialMaps:
    """An n x n tiling of the maps (seams, if any, show at the tile borders)."""
    return maps.apply(lambda t: t.repeat(*([1] * (t.dim() - 2)), n, n))


def fit(maps: MaterialMaps, size: int | None) -> MaterialMaps:
    """Resize so the longer side is ``size`` (None: unchanged)."""
    if size is None:
        return maps
    h, w = maps.shape
    scale = size / max(h, w)
    return maps.resize(max(1, round(h * scale)), max(1, round(w * scale)))


def render_sphere(maps: MaterialMaps, lights: list, size: int = 512, *, tile: int = 2,
                  energy_conserving: bool = True, background: float = 0.0) -> torch.Tensor:
    """Linear radiance (3, size, size) of a unit sphere wearing the tileable maps, seen by
    an orthographic camera along -z (world +y up); analytic ray-sphere hits, UV lookup with
    wrap (u around the equator, ``tile`` repeats; v from pole to pole)."""
    dtype = maps.dtype
    c = (torch.arange(size, dtype=dtype) + 0.5) / size * 2 - 1
    yy, xx = torch.meshgrid(-c, c, indexing="ij")
    r2 = xx * xx + yy * yy
    hit = r2 < 1
    zz = (1 - r2).clamp_min(0).sqrt()
    p = torch.stack([xx, yy, zz])  # geometric normal = position on the unit sphere
    phi = torch.atan2(xx, zz)  # around +y, 0 facing the camera
    theta = torch.acos(yy.clamp(-1, 1))
    u = phi / (2 * math.pi) * tile
    v = theta / math.pi * tile / 2
    grid = torch.stack([torch.remainder(u, 1) * 2 - 1, torch.remainder(v, 1) * 2 - 1], -1)[None]
    tex = maps.to_tensor()[None] if not maps.batch_shape else maps.to_tensor()[:1]
    # circular padding by one texel, then sample (wrap-around bilinear)
    tex = F.pad(tex, (1, 1, 1, 1), mode="circular")
    th, tw = tex.shape[-2:]
    g = grid.clone()
    g[..., 0] = (g[..., 0] * (tw - 2) / tw)
    g[..., 1] = (g[..., 1] * (th - 2) / th)
    sampled = F.grid_sample(tex, g.to(dtype), mode="bilinear", padding_mode="border", align_corners=False)[0]
    m = MaterialMaps.from_tensor(sampled)
    tangent = torch.stack([torch.cos(phi), torch.zeros_like(phi), -torch.sin(phi)])
    bitangent = torch.cross(p, tangent, dim=0)  # points up along the surface (towards -v)
    nt = m.unit_normal()
    n = renormalize(tangent * nt[0:1] + bitangent * nt[1:2] + p * nt[2:3])
    s = ShadingInputs(points=p, normals=n, views=torch.zeros_like(p) + torch.tensor([0, 0, 1.0], dtype=dtype)[:, None, None],
                      basecolor=m.basecolor_linear(), roughness=m.roughness, metallic=m.metallic)
    out = shade(s, lights, Camera(distance=4.0), energy_conserving=energy_conserving, to_env=SPHERE_TO_ENV)
    return torch.where(hit[None], out, torch.full_like(out, background))


def preview(maps: MaterialMaps, light: str = "studio", *, rotate: float = 0.0, size: int | None = None,
            clay_render: bool = False, tile: int = 1, sphere: bool = False,
            camera: Camera | None = None, self_occlusion: bool = False) -> torch.Tensor:
    """Linear radiance of a preview: ``light`` a named rig or an environment file.
    ``self_occlusion``: the relief shadows itself (render/occlusion.py; planar views only)."""
    if sphere and self_occlusion:
        raise InputError("--shadows: the relief's own shadows are drawn on the plane only, not on the sphere")
    lights = named_light(light, rotate=rotate)
    m = clay(maps) if clay_render else maps
    if sphere:
        return render_sphere(fit(m, 512), lights, size or 512, tile=max(tile, 1))
    if tile > 1:
        m = tiled(fit(m, None if size is None else max(1, size // tile)), tile)
    else:
        m = fit(m, size)
    return render(m, lights, camera, self_occlusion=self_occlusion)
