"""A physics identity of the renderer, and bench/studies/roughness_signal.py's measurement: seen
straight down by an orthographic camera under an environment light, a flat material's
roughness adds a constant to each channel of the linear photo, so a uniform recolouring
makes the same photo; a perspective camera or a relief breaks it."""

import importlib.util
from pathlib import Path

import pytest
import torch

from controlmat.material.maps import MaterialMaps
from controlmat.render.lights import procedural_sky
from controlmat.render.shading import Camera
from tests.render.test_shading import material

spec = importlib.util.spec_from_file_location("roughness_signal",
                                              Path(__file__).parents[2] / "bench" / "studies" / "roughness_signal.py")
roughness_signal = importlib.util.module_from_spec(spec)
spec.loader.exec_module(roughness_signal)

SKY = procedural_sky(32, sun_elevation=40, sun_azimuth=30)


def flat(metal: float, size: int = 24) -> MaterialMaps:
    g = torch.Generator().manual_seed(1)
    return MaterialMaps.from_maps(0.2 + 0.6 * torch.rand(3, size, size, generator=g),
                                  roughness=torch.full((1, size, size), 0.5), metallic=torch.full((1, size, size), metal))


def test_affine_residual_removes_exactly_an_affine_function():
    x = torch.rand(3, 8, 8, generator=torch.Generator().manual_seed(0))
    y = 2.5 * x + torch.tensor([0.1, -0.2, 0.3])[:, None, None]
    assert float(roughness_signal.affine_residual(y, x).abs().max()) < 1e-5
    noise = torch.rand(3, 8, 8, generator=torch.Generator().manual_seed(1))
    left = roughness_signal.affine_residual(noise, x)
    assert float((left * (x - x.mean(dim=(-2, -1), keepdim=True))).sum(dim=(-2, -1)).abs().max()) < 1e-4


@pytest.mark.parametrize("metal", [0.0, 1.0])
def test_orthographic_photo_of_a_flat_material_cannot_tell_its_roughness(metal):
    change, unexplained = roughness_signal.signal(flat(metal), SKY, Camera())
    assert change > 0.5  # roughness does change the photo (8-bit levels)...
    assert unexplained < 1e-3  # ...but only as a recolouring the same at every pixel would


@pytest.mark.parametrize("metal", [0.0, 1.0])
def test_a_perspective_camera_or_a_relief_shows_the_roughness(metal):
    _, perspective = roughness_signal.signal(flat(metal), SKY, Camera(fov=40.0))
    _, relief = roughness_signal.signal(material(size=24, rough=0.5, metal=metal, depth=0.05), SKY, Camera())
    assert perspective > 0.05 and relief > 0.05
