"""The relief's self-occlusion (render/occlusion.py): exact on flat and known reliefs, and
the reason it exists: without it a relief turned inside out under the light turned 180
degrees renders the same image, with it the hollows are darker whatever the light."""

import math

import pytest
import torch

from controlmat.data.datasets import flip_relief
from controlmat.material.maps import MaterialMaps
from controlmat.render import occlusion, shading
from controlmat.render.lights import (
    DirectionalLight,
    FlashLight,
    procedural_sky,
    uniform_environment,
)
from controlmat.render.shading import Camera, render
from tests.render.test_shading import material


def pits(size=32, depth=0.3):
    """A flat plane with one round pit (smooth walls) in the middle, as a material."""
    yy, xx = torch.meshgrid(torch.arange(size, dtype=torch.float32), torch.arange(size, dtype=torch.float32),
                            indexing="ij")
    r2 = ((xx - size / 2) ** 2 + (yy - size / 2) ** 2) / (size / 5) ** 2
    height = (1.0 - torch.exp(-r2))[None]  # 0 at the pit's bottom, 1 on the plane
    shape = (1, size, size)
    return MaterialMaps.from_maps(torch.full((3, size, size), 0.6), height=height,
                                  roughness=torch.full(shape, 0.6), metallic=torch.zeros(shape), depth=depth)


def test_relief_px_recovers_the_depth_the_normals_were_made_with():
    for depth in (0.02, 0.1):
        m = material(size=32, depth=depth)
        px = occlusion.relief_px(m.height, m.normal)
        torch.testing.assert_close(px, m.height * depth * 32, rtol=0.02, atol=1e-3)
    flat = MaterialMaps.from_maps(torch.full((3, 8, 8), 0.5))
    assert float(occlusion.relief_px(flat.height, flat.normal).abs().max()) == 0.0
    # a height whose slopes run against its normals (a depth map) is not given relief
    m = material(size=32, depth=0.05)
    assert float(occlusion.relief_px(1.0 - m.height, m.normal).abs().max()) == 0.0


def test_horizon_of_a_wall_and_occlusion_of_a_flat_plane():
    size = 32
    h = torch.zeros(1, size, size)
    h[:, :, 20] = 6.0  # a wall 6 px high in column 20
    t = occlusion.horizon_tangents(h, radius=8)
    east, west = occlusion.AZIMUTHS.index((1, 0)), occlusion.AZIMUTHS.index((-1, 0))
    # from column 17 the wall is 3 px east: its top stands at tan = 6 / 3
    assert float(t[east, 10, 17]) == pytest.approx(2.0)
    assert float(t[west, 10, 17]) == 0.0  # nothing rises to the west
    assert float(t[east, 10, 2]) == 0.0  # out of reach (18 px > radius 8)
    assert torch.all(t[:, :, 20] == 0)  # the wall's top sees nothing above it
    ao = occlusion.ambient_occlusion(t)
    assert float(ao[0, 10, 17]) < float(ao[0, 10, 10]) == 1.0
    # a flat plane: no horizon anywhere, nothing occluded
    assert torch.all(occlusion.ambient_occlusion(occlusion.horizon_tangents(torch.zeros(1, 16, 16))) == 1)


def test_sun_visibility_follows_the_horizon_in_the_suns_azimuth():
    size = 32
    h = torch.zeros(1, size, size)
    h[:, :, 20] = 6.0
    t = occlusion.horizon_tangents(h, radius=8)
    low_east = torch.tensor([math.cos(0.5), 0.0, math.sin(0.5)])  # 29 degrees up, due east
    low_west = torch.tensor([-math.cos(0.5), 0.0, math.sin(0.5)])
    assert float(occlusion.sun_visibility(t, low_east)[0, 10, 17]) == 0.0  # behind the wall (63 degrees)
    assert float(occlusion.sun_visibility(t, low_west)[0, 10, 17]) == 1.0
    assert float(occlusion.sun_visibility(t, torch.tensor([0.0, 0.0, 1.0]))[0, 10, 17]) == 1.0  # overhead
    assert torch.all(occlusion.sun_visibility(t, torch.tensor([1.0, 0.0, -0.1])) == 0)  # below the horizon


def test_flat_materials_render_the_same_with_or_without_self_occlusion():
    flat = MaterialMaps.from_maps(torch.full((3, 16, 16), 0.5), roughness=torch.full((1, 16, 16), 0.4))
    for lights in ([procedural_sky(16)], [FlashLight()], [DirectionalLight((0.3, 0.2, 1.0))]):
        torch.testing.assert_close(render(flat, lights, self_occlusion=True), render(flat, lights), atol=0, rtol=0)


def test_shading_alone_cannot_tell_raised_from_sunk_and_self_occlusion_can():
    m = pits()
    sky = procedural_sky(32, sun_elevation=35, sun_azimuth=20)
    inside_out = flip_relief(m)
    plain, turned = render(m, [sky]), render(inside_out, [sky.rotated(180)])
    torch.testing.assert_close(plain, turned, atol=1e-5, rtol=0)  # the ambiguity, exactly
    occluded, turned_occluded = render(m, [sky], self_occlusion=True), render(inside_out, [sky.rotated(180)],
                                                                            self_occlusion=True)
    assert float((occluded - turned_occluded).abs().max()) > 0.02
    # under an even light the pit's floor is darker than the plane, and darker than a bump's top
    even = [uniform_environment(1.0)]
    img = render(m, even, self_occlusion=True).mean(0)
    bump = render(inside_out, even, self_occlusion=True).mean(0)
    c = m.shape[0] // 2
    assert float(img[c, c]) < 0.9 * float(img[1, 1])
    assert float(bump[c, c]) == pytest.approx(float(bump[1, 1]), rel=1e-3)
    torch.testing.assert_close(render(m, even).mean(0)[c, c], img[1, 1], atol=1e-4, rtol=0)


def test_self_occlusion_is_differentiable_and_chunking_keeps_it(monkeypatch):
    m = pits(size=24)
    lights = [procedural_sky(16, sun_elevation=30), DirectionalLight((1.0, 0.0, 0.6))]
    whole = render(m, lights, Camera(fov=45), self_occlusion=True)
    monkeypatch.setattr(shading, "CHUNK_PIXELS", 24 * 5)
    torch.testing.assert_close(render(m, lights, Camera(fov=45), self_occlusion=True), whole, atol=1e-6, rtol=0)
    h = m.height.clone().requires_grad_(True)
    render(MaterialMaps(**{**m.maps(), "height": h}), lights, self_occlusion=True).sum().backward()
    assert h.grad is not None and float(h.grad.abs().sum()) > 0
