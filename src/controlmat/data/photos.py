"""Photo synthesis: a material rendered into a plausible photograph (the ControlNet's input).

Lighting: an environment map (the training HDRs with random rotation and intensity, or a
procedural sky or studio), a flash (a point light at the camera at a random distance), or
both; the relief shadows itself (``self_occlusion``), as in the paper's ray-traced
renders. Camera: orthographic or perspective with a random field of view, slightly tilted.
Sensor and processing: exposure, white balance, tonemapping, vignetting (a failure case
the paper names), noise, JPEG at quality 30-95, and downsampling then upsampling. All
random choices come from the given generator, and are returned as metadata.

The two HDRs held out for evaluation (DESIGN/data README) are never used here.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image

from controlmat.material.maps import MaterialMaps, linear_to_srgb
from controlmat.render.lights import (
    EnvironmentLight,
    FlashLight,
    load_environment,
    procedural_sky,
    studio,
)
from controlmat.render.shading import Camera, render
from controlmat.render.tonemap import tonemap

#: Environment maps reserved for evaluation: never in training photos.
HELD_OUT_ENVMAPS = ("kiara_1_dawn_1k.hdr", "studio_small_03_1k.hdr")


@dataclass(frozen=True)
class PhotoConfig:
    envmap_dir: str | None = None  # folder of .hdr/.exr maps (held-out ones are skipped)
    p_flash: float = 0.25  # flash only
    p_mix: float = 0.15  # environment + flash
    p_procedural: float = 0.35  # a procedural sky/studio instead of an HDR file
    fov: tuple[float, float] = (25.0, 60.0)
    p_ortho: float = 0.3
    tilt: tuple[float, float] = (0.0, 10.0)
    ev_jitter: float = 0.7  # exposure error around automatic, in stops
    white_balance: float = 0.12  # per-channel gain spread
    noise: tuple[float, float] = (0.0, 0.03)
    vignette: tuple[float, float] = (0.0, 0.5)
    p_vignette: float = 0.4
    jpeg: tuple[int, int] = (30, 95)
    p_jpeg: float = 0.7
    downsample: tuple[float, float] = (1.0, 3.0)
    p_downsample: float = 0.4
    self_occlusion: bool = True  # the relief shadows itself (render/occlusion.py)
    extra: dict = field(default_factory=dict)


def _u(g: torch.Generator, lo: float = 0.0, hi: float = 1.0) -> float:
    return lo + (hi - lo) * float(torch.rand((), generator=g))


@lru_cache(maxsize=4)
def training_envmaps(folder: str | None) -> tuple[EnvironmentLight, ...]:
    """The environment maps of ``folder`` allowed in training, loaded once per process."""
    if folder is None or not Path(folder).is_dir():
        return ()
    paths = sorted(p for p in Path(folder).iterdir()
                   if p.suffix.lower() in (".hdr", ".exr") and p.name not in HELD_OUT_ENVMAPS)
    return tuple(load_environment(p) for p in paths)


def _environment(g: torch.Generator, config: PhotoConfig, meta: dict) -> EnvironmentLight:
    files = training_envmaps(config.envmap_dir)
    if files and _u(g) >= config.p_procedural:
        env = files[int(torch.randint(0, len(files), (), generator=g))]
        meta["environment"] = env.name
    elif _u(g) < 0.8:
        elevation = SKY_ELEVATIONS[int(torch.randint(0, len(SKY_ELEVATIONS), (), generator=g))]
        overcast = SKY_OVERCAST[int(torch.randint(0, len(SKY_OVERCAST), (), generator=g))]
        azimuth = _u(g, 0, 360)
        meta["environment"] = f"sky(elevation={elevation}, overcast={overcast})"
        return _procedural_sky(elevation, overcast).rotated(azimuth).scaled(_u(g, 0.5, 2.0))
    else:
        env = _studio()
        meta["environment"] = "studio"
    rotation, intensity = _u(g, 0, 360), 2 ** _u(g, -1, 1)
    meta.update(rotation=round(rotation, 1), intensity=round(intensity, 3))
    return env.rotated(rotation).scaled(intensity)


#: The bank of procedural skies (any azimuth): few enough that each is prefiltered once
#: per process (measured: drawing them freely made synthesis 4x slower).
SKY_ELEVATIONS = (12, 25, 40, 55, 70, 85)
SKY_OVERCAST = (0.0, 0.4, 0.85)


@lru_cache(maxsize=len(SKY_ELEVATIONS) * len(SKY_OVERCAST))
def _procedural_sky(elevation: float, overcast: float) -> EnvironmentLight:
    return procedural_sky(64, sun_elevation=elevation, overcast=overcast)


def warm_up(config: PhotoConfig | None = None) -> int:
    """Prefilter every environment synthesis can draw (a one-off cost per process, a few
    seconds per HDR); returns how many."""
    from controlmat.render.envmap import get_prefiltered

    config = config or PhotoConfig()
    envs = [*training_envmaps(config.envmap_dir), _studio()]
    envs += [_procedural_sky(e, o) for e in SKY_ELEVATIONS for o in SKY_OVERCAST]
    for env in envs:
        get_prefiltered(env)
    return len(envs)


@lru_cache(maxsize=1)
def _studio() -> EnvironmentLight:
    return studio(64)


def synthesize(maps: MaterialMaps, generator: torch.Generator, config: PhotoConfig | None = None
               ) -> tuple[torch.Tensor, dict]:
    """A photo (3, H, W) sRGB in [0, 1] of the material, and what was drawn."""
    config = config or PhotoConfig()
    g = generator
    meta: dict = {}
    h, w = maps.shape
    # 1. camera
    fov = None if _u(g) < config.p_ortho else _u(g, *config.fov)
    camera = Camera(fov=fov, tilt=_u(g, *config.tilt), tilt_azimuth=_u(g, 0, 360))
    if fov is None:
        camera = Camera(fov=None, distance=_u(g, 0.6, 2.0), tilt=camera.tilt, tilt_azimuth=camera.tilt_azimuth)
    meta["camera"] = {"fov": None if fov is None else round(fov, 1), "tilt": round(camera.tilt, 1)}
    # 2. light
    r = _u(g)
    lights = []
    if r < config.p_flash + config.p_mix:
        lights.append(FlashLight(intensity=(1.0, 1.0, 1.0)))
        meta["flash"] = True
    if r >= config.p_flash:
        lights.append(_environment(g, config, meta))
    # 3. render, expose, white balance, tonemap
    with torch.no_grad():
        rgb = render(maps, lights, camera, self_occlusion=config.self_occlusion)
    meta["self_occlusion"] = config.self_occlusion
    lum = (0.2126 * rgb[0] + 0.7152 * rgb[1] + 0.0722 * rgb[2]).mean().clamp_min(1e-6)
    ev = _u(g, -config.ev_jitter, config.ev_jitter)
    rgb = rgb * (0.18 / lum) * 2**ev
    wb = torch.tensor([1 + _u(g, -config.white_balance, config.white_balance) for _ in range(3)])
    rgb = rgb * (wb / wb.mean()).view(3, 1, 1)
    meta.update(ev=round(ev, 2), white_balance=[round(float(x), 3) for x in wb])
    if _u(g) < config.p_vignette:
        strength = _u(g, *config.vignette)
        yy, xx = torch.meshgrid(torch.linspace(-1, 1, h), torch.linspace(-1, 1, w), indexing="ij")
        rgb = rgb * (1 - strength * ((xx**2 + yy**2) / 2).clamp(0, 1) ** 1.5)[None]
        meta["vignette"] = round(strength, 3)
    photo = linear_to_srgb(tonemap(rgb, "aces" if _u(g) < 0.7 else "reinhard"))
    # 4. sensor noise, resolution loss, JPEG
    sigma = _u(g, *config.noise)
    if sigma > 0:
        noise = torch.randn(photo.shape, generator=g) * sigma * (0.5 + photo.sqrt())
        photo = (photo + noise).clamp(0, 1)
        meta["noise"] = round(sigma, 4)
    if _u(g) < config.p_downsample:
        factor = _u(g, *config.downsample)
        small = (max(8, round(h / factor)), max(8, round(w / factor)))
        photo = F.interpolate(F.interpolate(photo[None], size=small, mode="bilinear", antialias=True,
                                            align_corners=False), size=(h, w), mode="bilinear",
                              align_corners=False)[0].clamp(0, 1)
        meta["downsample"] = round(factor, 2)
    if _u(g) < config.p_jpeg:
        quality = int(round(_u(g, *config.jpeg)))
        photo = jpeg(photo, quality)
        meta["jpeg_quality"] = quality
    return photo.contiguous(), meta


def jpeg(photo: torch.Tensor, quality: int) -> torch.Tensor:
    """Encode and decode as JPEG (compression artefacts), (3, H, W) sRGB in [0, 1]."""
    arr = np.rint(photo.clamp(0, 1).numpy().transpose(1, 2, 0) * 255).astype(np.uint8)
    buf = io.BytesIO()
    Image.fromarray(arr).save(buf, format="JPEG", quality=int(quality))
    buf.seek(0)
    back = np.asarray(Image.open(buf).convert("RGB"), dtype=np.float32) / 255.0
    return torch.from_numpy(back.transpose(2, 0, 1).copy())


__all__ = ["HELD_OUT_ENVMAPS", "PhotoConfig", "jpeg", "synthesize", "training_envmaps", "warm_up"]
