"""Lights: point, flash (a point light at the camera), directional, and environment maps
(equirectangular HDR files or procedural skies and studios), and any sum of them.

World frame of the planar sample (render/shading.py): the sample lies in the plane z = 0,
+x right, +y up in the image, +z towards the camera. Environment maps are stored in their
own frame with the zenith at +z: a sample on the ground lit by the sky. Pixel (row, col) of
an equirectangular map of size H x W looks along theta = pi (row + 0.5) / H from the zenith
and phi = 2 pi (col + 0.5) / W, direction (sin t cos p, sin t sin p, cos t). ``rotation``
turns the map about the zenith (degrees, counter-clockwise seen from above).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from controlmat.errors import InputError


# --------------------------------------------------------------------------- point lights
@dataclass
class PointLight:
    """An isotropic point light; ``intensity`` is linear RGB radiant intensity (W/sr), so
    the irradiance at distance d facing the light is intensity / d² (inverse square)."""

    position: tuple[float, float, float]
    intensity: tuple[float, float, float] = (1.0, 1.0, 1.0)


@dataclass
class FlashLight:
    """A point light at the camera (phone flash); ``intensity`` as for PointLight."""

    intensity: tuple[float, float, float] = (1.0, 1.0, 1.0)


@dataclass
class DirectionalLight:
    """A distant light arriving from ``direction`` (towards the light, need not be unit)
    with ``irradiance`` (linear RGB, W/m² on a surface facing it)."""

    direction: tuple[float, float, float]
    irradiance: tuple[float, float, float] = (1.0, 1.0, 1.0)


# --------------------------------------------------------------------------- environments
def equirect_directions(height: int, width: int, dtype=torch.float32, device=None) -> torch.Tensor:
    """Unit directions (3, H, W) of the pixel centres of an equirectangular map (env frame)."""
    theta = (torch.arange(height, dtype=dtype, device=device) + 0.5) * (math.pi / height)
    phi = (torch.arange(width, dtype=dtype, device=device) + 0.5) * (2 * math.pi / width)
    t, p = torch.meshgrid(theta, phi, indexing="ij")
    return torch.stack([t.sin() * p.cos(), t.sin() * p.sin(), t.cos()])


def equirect_solid_angles(height: int, width: int, dtype=torch.float32, device=None) -> torch.Tensor:
    """Solid angle (1, H, W) of each pixel of an equirectangular map (they sum to 4 pi)."""
    edges = torch.arange(height + 1, dtype=torch.float64, device=device) * (math.pi / height)
    band = (edges[:-1].cos() - edges[1:].cos()) * (2 * math.pi / width)
    return band.to(dtype)[None, :, None].expand(1, height, width).contiguous()


def direction_to_uv(d: torch.Tensor, rotation_rad: float = 0.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Env-frame unit directions (..., 3, H, W) -> equirect (u, v) in [0, 1), row/col units
    normalised: u = phi / 2 pi, v = theta / pi."""
    x, y, z = d.unbind(dim=-3)
    phi = torch.atan2(y, x) - rotation_rad
    u = torch.remainder(phi / (2 * math.pi), 1.0)
    v = torch.acos(z.clamp(-1.0, 1.0)) / math.pi
    return u, v


def _grid(u: torch.Tensor, v: torch.Tensor, width: int) -> torch.Tensor:
    """grid_sample coordinates for an equirect map padded by one wrapped column each side."""
    x = 2.0 * (u * width + 1.0) / (width + 2) - 1.0
    y = 2.0 * v - 1.0
    return torch.stack([x, y], dim=-1)


def _pad_wrap(env: torch.Tensor) -> torch.Tensor:
    return torch.cat([env[..., -1:], env, env[..., :1]], dim=-1)


def sample_equirect(env: torch.Tensor, d: torch.Tensor, rotation_rad: float = 0.0) -> torch.Tensor:
    """Bilinear radiance (..., C, H, W) of a (C, He, We) equirect map in directions
    ``d`` (..., 3, H, W) (env frame); wraps in longitude, clamps at the poles."""
    lead, (h, w) = d.shape[:-3], d.shape[-2:]
    u, v = direction_to_uv(d.reshape(-1, 3, h, w), rotation_rad)
    grid = _grid(u, v, env.shape[-1])  # (N, H, W, 2)
    src = _pad_wrap(env)[None].expand(grid.shape[0], -1, -1, -1)
    out = F.grid_sample(src.to(d.dtype), grid, mode="bilinear", padding_mode="border",
                        align_corners=False)
    return out.reshape(*lead, env.shape[0], h, w)


def downsample_equirect(env: torch.Tensor, height: int) -> torch.Tensor:
    """Resample an equirect map (C, H, W) to (C, height, 2 height). Shrinking averages
    texels weighted by their solid angle (rows near the poles cover less of the sphere), so
    the map's integral over the sphere is preserved; enlarging is bilinear."""
    if env.shape[-2] == height:
        return env
    if height > env.shape[-2]:
        return F.interpolate(env[None], size=(height, 2 * height), mode="bilinear",
                             align_corners=False)[0]
    sa = equirect_solid_angles(env.shape[-2], env.shape[-1], dtype=env.dtype, device=env.device)
    num = F.interpolate((env * sa)[None], size=(height, 2 * height), mode="area")[0]
    den = F.interpolate(sa[None], size=(height, 2 * height), mode="area")[0]
    return num / den.clamp_min(1e-30)


@dataclass
class EnvironmentLight:
    """An equirectangular environment map of linear RGB radiance (3, H, 2H), env frame
    with the zenith at +z (module docstring). ``rotation`` in degrees about the zenith,
    ``intensity`` a scale. The prefiltered data of the split-sum path is computed once per
    object, on first use (render/envmap.py)."""

    radiance: torch.Tensor
    rotation: float = 0.0
    intensity: float = 1.0
    name: str = "environment"
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        r = self.radiance
        if r.dim() != 3 or r.shape[0] != 3:
            raise InputError(f"{self.name}: an environment map must be (3, H, W), got {tuple(r.shape)}")
        h, w = r.shape[-2:]
        if w != 2 * h:
            raise InputError(f"{self.name}: an environment map must be equirectangular (width = "
                             f"2 x height); it is {w}x{h}")
        if not torch.isfinite(r).all():
            raise InputError(f"{self.name}: the environment map holds NaN or infinite values")
        if float(r.min()) < 0:
            self.radiance = r.clamp_min(0.0)

    @property
    def rotation_rad(self) -> float:
        return math.radians(self.rotation)

    def lookup(self, d: torch.Tensor) -> torch.Tensor:
        """Radiance in directions ``d`` (..., 3, H, W), env frame; bilinear."""
        return sample_equirect(self.radiance, d, self.rotation_rad) * self.intensity

    def rotated(self, degrees: float) -> EnvironmentLight:
        """The same map turned by ``degrees`` more (shares the prefiltered data)."""
        return EnvironmentLight(self.radiance, self.rotation + degrees, self.intensity, self.name,
                                self._cache)

    def scaled(self, factor: float) -> EnvironmentLight:
        return EnvironmentLight(self.radiance, self.rotation, self.intensity * factor, self.name,
                                self._cache)


def load_environment(path: str | Path, *, rotation: float = 0.0, intensity: float = 1.0) -> EnvironmentLight:
    """Read an equirectangular environment map: Radiance .hdr, OpenEXR .exr, or an 8/16-bit
    image (accepted with a warning: LDR maps clip the sun, so lighting is too flat; they are
    decoded from sRGB to linear)."""
    from controlmat.material.images import check_file, read_image

    path = Path(path)
    check_file(path)
    ext = path.suffix.lower()
    if ext == ".hdr":
        import cv2

        data = np.fromfile(path, dtype=np.uint8)
        arr = cv2.imdecode(data, cv2.IMREAD_ANYDEPTH | cv2.IMREAD_COLOR)
        if arr is None:
            raise InputError(f"{path}: not a readable Radiance .hdr file")
        arr = arr[..., ::-1].astype(np.float32)
    else:
        img = read_image(path)
        arr = img.pixels
        if img.bits != 32:
            warnings.warn(f"{path.name}: an LDR environment map ({img.bits}-bit); its highlights "
                          "are clipped and renders will look flat: prefer .hdr or .exr", stacklevel=2)
            from controlmat.material.maps import srgb_to_linear

            arr = srgb_to_linear(torch.from_numpy(arr)).numpy()
        if arr.shape[2] == 1:
            arr = np.repeat(arr, 3, axis=2)
        arr = arr[..., :3]
    t = torch.from_numpy(np.ascontiguousarray(arr.transpose(2, 0, 1)))
    return EnvironmentLight(t, rotation=rotation, intensity=intensity, name=path.name)


# --------------------------------------------------------------------------- procedural
def procedural_sky(
    height: int = 256,
    sun_elevation: float = 45.0,
    sun_azimuth: float = 30.0,
    sun_size: float = 3.0,
    sun_power: float = 1.0,
    sky_color: tuple[float, float, float] = (0.35, 0.55, 1.0),
    horizon_color: tuple[float, float, float] = (0.9, 0.9, 0.95),
    ground_color: tuple[float, float, float] = (0.25, 0.22, 0.2),
    overcast: float = 0.0,
) -> EnvironmentLight:
    """A sun and sky gradient as an environment map (no files needed).

    ``sun_elevation``/``sun_azimuth`` in degrees; the sun is a soft disc of angular
    diameter ``sun_size`` degrees whose irradiance on a surface facing it is ``sun_power``
    times pi (so the sun alone lights a white Lambertian facing it to radiance ``sun_power``);
    ``overcast`` in [0, 1] moves energy from the sun into a brighter, greyer sky.
    """
    w = 2 * height
    d = equirect_directions(height, w)
    el, az = math.radians(sun_elevation), math.radians(sun_azimuth)
    sun_dir = torch.tensor([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    z = d[2]
    up = z.clamp_min(0.0)
    sky = torch.tensor(sky_color)[:, None, None]
    hor = torch.tensor(horizon_color)[:, None, None]
    ground = torch.tensor(ground_color)[:, None, None]
    t = up ** 0.5
    grey = torch.full_like(sky, 0.8)
    sky = sky * (1 - overcast) + grey * overcast
    radiance = torch.where(z >= 0, hor * (1 - t) + sky * t, ground * (0.5 + 0.5 * (-z).clamp(0, 1) ** 0.3))
    radiance = radiance * (0.3 + 0.7 * overcast)
    cos_angle = (d * sun_dir[:, None, None]).sum(0)
    angle = torch.acos(cos_angle.clamp(-1, 1))
    radius = math.radians(sun_size) / 2
    disc = torch.exp(-0.5 * (angle / (radius / 2)) ** 2)  # soft disc
    halo = torch.exp(-angle / math.radians(10.0)) * 0.15
    sa = equirect_solid_angles(height, w)[0]
    weight = (disc * sa).sum()
    sun = disc / weight * math.pi * sun_power * (1 - overcast)
    radiance = radiance + sun[None] * torch.tensor([1.0, 0.96, 0.9])[:, None, None]
    radiance = radiance + halo[None] * (1 - overcast) * torch.tensor([1.0, 0.9, 0.75])[:, None, None]
    return EnvironmentLight(radiance.float(), name="sky")


def studio(height: int = 256, key_power: float = 1.0) -> EnvironmentLight:
    """A photo studio as an environment map: a large key softbox, a fill and a rim strip
    over a dim grey surround (no files needed)."""
    w = 2 * height
    d = equirect_directions(height, w)
    radiance = torch.full((3, height, w), 0.05)
    boxes = [  # (elevation, azimuth, half-width, half-height in degrees, power)
        (55.0, 220.0, 20.0, 14.0, 3.0 * key_power),
        (35.0, 20.0, 25.0, 15.0, 1.2 * key_power),
        (15.0, 120.0, 6.0, 30.0, 2.0 * key_power),
    ]
    theta = torch.acos(d[2].clamp(-1, 1))
    phi = torch.atan2(d[1], d[0])
    for el, az, hw, hh, power in boxes:
        dphi = torch.remainder(phi - math.radians(az) + math.pi, 2 * math.pi) - math.pi
        dth = theta - math.radians(90 - el)
        inside = torch.sigmoid((math.radians(hw) - dphi.abs()) * 40) * torch.sigmoid(
            (math.radians(hh) - dth.abs()) * 40)
        radiance = radiance + inside[None] * power
    floor = d[2] < 0
    radiance = torch.where(floor[None], radiance * 0.0 + 0.08, radiance)
    return EnvironmentLight(radiance.float(), name="studio")


def uniform_environment(value: float = 1.0, height: int = 16) -> EnvironmentLight:
    """A constant environment (the white furnace)."""
    return EnvironmentLight(torch.full((3, height, 2 * height), float(value)), name="uniform")


Light = PointLight | FlashLight | DirectionalLight | EnvironmentLight

#: Named light rigs of the CLI and previews.
RIGS = ("flash", "sun", "sky", "overcast", "studio")


@lru_cache(maxsize=8)
def _rig(name: str) -> EnvironmentLight:
    """The environment of a named rig, made once per process (its prefiltered data, cached
    on the object, is then shared by every render)."""
    if name in ("sun", "sky"):
        return procedural_sky(128, sun_elevation=40.0, sun_azimuth=200.0)
    if name == "overcast":
        return procedural_sky(128, sun_elevation=60.0, overcast=0.8)
    return studio(128)


@lru_cache(maxsize=16)
def _environment_file(path: str, mtime: float) -> EnvironmentLight:
    return load_environment(path)


def named_light(name: str, *, rotate: float = 0.0) -> list:
    """A named rig, or an environment map file (.hdr, .exr, or an LDR image)."""
    if name == "flash":
        return [FlashLight(intensity=(2.0, 2.0, 2.0))]
    if name in ("sun", "sky", "overcast", "studio"):
        return [_rig(name).rotated(rotate)]
    path = Path(name)
    if path.suffix.lower() in (".hdr", ".exr", ".png", ".jpg", ".jpeg", ".tif", ".tiff") and path.is_file():
        return [_environment_file(str(path.resolve()), path.stat().st_mtime).rotated(rotate)]
    if path.suffix.lower() in (".hdr", ".exr", ".png", ".jpg", ".jpeg", ".tif", ".tiff"):
        return [load_environment(path, rotation=rotate)]
    raise InputError(f"unknown light {name!r}: use one of {', '.join(RIGS)} or an .hdr/.exr file")
