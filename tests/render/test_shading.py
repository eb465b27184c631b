import math
import warnings

import numpy as np
import pytest
import torch

from controlmat.errors import InputError
from controlmat.material.io import read_material, write_material
from controlmat.material.maps import MaterialMaps
from controlmat.render import shading
from controlmat.render.lights import (
    DirectionalLight,
    EnvironmentLight,
    FlashLight,
    PointLight,
    load_environment,
    procedural_sky,
    uniform_environment,
)
from controlmat.render.previews import render_sphere
from controlmat.render.shading import Camera, render, render_env_reference
from tests.material.test_maps import smooth_height


def material(size=16, rough=0.5, metal=0.0, base=0.6, depth=0.03, seed=0, dtype=torch.float32):
    z = smooth_height(size, size, seed=seed).to(dtype)
    shape = (1, size, size)
    return MaterialMaps.from_maps(
        torch.full((3, size, size), base, dtype=dtype), height=z,
        roughness=torch.full(shape, rough, dtype=dtype), metallic=torch.full(shape, metal, dtype=dtype),
        depth=depth)


def test_white_furnace():
    env = uniform_environment(1.0)
    white = MaterialMaps.from_maps(torch.ones(3, 8, 8), roughness=torch.full((1, 8, 8), 0.5))
    img = render(white, [env])
    assert torch.allclose(img, torch.ones_like(img), atol=0.01)
    # no material reflects more than it receives, bumpy or not, metal or not
    for rough in (0.05, 0.3, 0.7, 1.0):
        for metal in (0.0, 1.0):
            m = material(rough=rough, metal=metal, base=1.0)
            assert float(render(m, [env]).max()) <= 1.01, (rough, metal)
    # the Monte-Carlo reference agrees
    ref = render_env_reference(white, env, samples=256, generator=torch.Generator().manual_seed(0))
    assert abs(float(ref.mean()) - 1.0) < 0.01


def test_paper_sum_without_energy_conservation_exceeds_the_furnace_a_little():
    env = uniform_environment(1.0)
    white = MaterialMaps.from_maps(torch.ones(3, 4, 4), roughness=torch.full((1, 4, 4), 0.5))
    plain = float(render(white, [env], energy_conserving=False).mean())
    assert 1.02 < plain < 1.08  # the named paper-model flag: diffuse + specular, plain sum


@pytest.mark.slow
@pytest.mark.parametrize(("env_kind", "bound"), [("sky", 0.03), ("overcast", 0.04), ("sun", 0.03)])
def test_split_sum_matches_monte_carlo(env_kind, bound):
    """Relative RMSE of split-sum against the MC reference over roughness x metallic.

    A sky without a sun stays within 3% everywhere, and so does a clear sky whose sun is
    taken out of the map and shaded as a directional light (without that: 14%); with a soft sun (overcast 0.9) the
    rough-metal corner reaches 3.6% (the split-sum separation error, which grows with
    the light's directionality: see docs/benchmarks.md for the HDR table)."""
    env = {"sky": lambda: procedural_sky(64, sun_power=0.0),
           "overcast": lambda: procedural_sky(64, sun_elevation=60, overcast=0.9, sun_size=30),
           # a clear sky with a 3-degree sun: shaded as an exact directional light
           "sun": lambda: procedural_sky(128, sun_elevation=40, sun_azimuth=200)}[env_kind]()
    errors = {}
    for rough in (0.1, 0.3, 0.6, 1.0):
        for metal in (0.0, 1.0):
            m = material(size=8, rough=rough, metal=metal)
            fast = render(m, [env]).double()
            ref = render_env_reference(m, env, samples=16384, generator=torch.Generator().manual_seed(1))
            errors[(rough, metal)] = float(((fast - ref) ** 2).mean().sqrt() / ref.mean())
    assert max(errors.values()) < bound, errors


def test_flat_normal_map_renders_like_the_geometric_normal():
    lights = [FlashLight(), PointLight((0.3, -0.2, 0.6)), DirectionalLight((-1, 0.5, 1)),
              procedural_sky(32)]
    base = torch.rand(3, 8, 8, generator=torch.Generator().manual_seed(0))
    flat = MaterialMaps.from_maps(base, normal=torch.zeros(2, 8, 8))
    no_map = MaterialMaps.from_maps(base)  # no normal map at all
    assert torch.equal(render(flat, lights), render(no_map, lights))
    # on the sphere, the tangent frame takes (0, 0, 1) to the geometric normal
    geo = render_sphere(flat, lights, 32, tile=1)
    bumpy = render_sphere(material(size=8), lights, 32, tile=1)
    assert geo.shape == (3, 32, 32) and float(geo.mean()) > 0
    assert not torch.allclose(geo, bumpy)


def rot90_material(m: MaterialMaps) -> MaterialMaps:
    """Rotate the sample 90 degrees counter-clockwise: pixels and normal vectors."""
    def rot(t):
        return torch.rot90(t, 1, dims=(-2, -1))

    def rot_normal(n):
        r = rot(n)
        return torch.stack([-r[1], r[0], r[2]])

    return m.apply(rot, normal_fn=rot_normal)


def test_rotating_material_and_lights_together_rotates_the_image():
    m = material(size=16, rough=0.4, metal=0.3, seed=2)
    m = MaterialMaps.from_maps(torch.rand(3, 16, 16, generator=torch.Generator().manual_seed(1)),
                               normal=m.normal, height=m.height, roughness=m.roughness,
                               metallic=m.metallic)
    env = procedural_sky(32, sun_elevation=35, sun_azimuth=10, sun_size=12)
    cases = [
        ([PointLight((0.3, 0.1, 0.5))], [PointLight((-0.1, 0.3, 0.5))]),
        ([DirectionalLight((1, 0.2, 0.7))], [DirectionalLight((-0.2, 1, 0.7))]),
        ([env], [env.rotated(90)]),
    ]
    for camera in (Camera(), Camera(fov=40)):
        for lights, rotated_lights in cases:
            a = torch.rot90(render(m, lights, camera), 1, dims=(-2, -1))
            b = render(rot90_material(m), rotated_lights, camera)
            torch.testing.assert_close(a, b, atol=2e-4, rtol=1e-3)


def test_gradients_agree_with_finite_differences():
    g = torch.Generator().manual_seed(0)
    h, w = 3, 4
    env = procedural_sky(16, sun_size=20)
    lights = [FlashLight(), DirectionalLight((0.4, -0.3, 1.0)), env]
    maps = {
        "basecolor": torch.rand(3, h, w, generator=g, dtype=torch.float64) * 0.8 + 0.1,
        "normal": torch.cat([torch.rand(2, h, w, generator=g, dtype=torch.float64) * 0.6 - 0.3,
                             torch.ones(1, h, w, dtype=torch.float64)]),
        "roughness": torch.rand(1, h, w, generator=g, dtype=torch.float64) * 0.6 + 0.3,
        "metallic": torch.rand(1, h, w, generator=g, dtype=torch.float64),
    }
    names = list(maps)
    inputs = tuple(maps[n].clone().requires_grad_(True) for n in names)

    def f(*tensors):
        kw = dict(zip(names, tensors, strict=True))
        m = MaterialMaps(height=torch.zeros(1, h, w, dtype=torch.float64),
                         opacity=torch.ones(1, h, w, dtype=torch.float64), **kw)
        return render(m, lights, Camera(fov=50))

    assert torch.autograd.gradcheck(f, inputs, eps=1e-6, atol=1e-5, rtol=1e-3)


def test_light_from_the_left_brightens_left_facing_slopes(tmp_path):
    size = 32
    x = torch.arange(size, dtype=torch.float32)
    ridges = (0.5 + 0.5 * torch.sin(2 * math.pi * 2 * x / size))[None, None, :].expand(1, size, size)
    m = MaterialMaps.from_maps(torch.full((3, size, size), 0.5), height=ridges.contiguous(),
                               roughness=torch.full((1, size, size), 0.9), depth=0.05)
    light = [DirectionalLight((-1.0, 0.0, 0.5))]  # from the left, above
    img = render(m, light).mean(0)
    facing_left = m.normal[0] < -0.1
    facing_right = m.normal[0] > 0.1
    assert float(img[facing_left].mean()) > 1.5 * float(img[facing_right].mean())
    # the same map stored as DirectX and converted at load renders the same
    write_material(m, tmp_path / "dx", normal="dx")
    (tmp_path / "dx" / "material.json").unlink()
    dx = read_material(tmp_path / "dx", normal="dx")
    gl = read_material(tmp_path / "dx")  # misread as GL: inverted vertical slopes
    torch.testing.assert_close(render(dx, light), render(m, light), atol=0.02, rtol=0)
    assert torch.allclose(dx.normal[0], gl.normal[0]) and not torch.allclose(dx.normal[1], gl.normal[1])


def test_chunked_rendering_equals_whole(monkeypatch):
    m = material(size=24, rough=0.4, metal=0.5)
    lights = [FlashLight(), procedural_sky(16)]
    whole = render(m, lights, Camera(fov=45))
    monkeypatch.setattr(shading, "CHUNK_PIXELS", 24 * 5)  # 5 rows at a time
    torch.testing.assert_close(render(m, lights, Camera(fov=45)), whole, atol=1e-6, rtol=0)


def test_point_light_inverse_square():
    m = MaterialMaps.from_maps(torch.ones(3, 1, 1), roughness=torch.ones(1, 1, 1))
    near = render(m, [PointLight((0, 0, 1.0))], energy_conserving=False)
    far = render(m, [PointLight((0, 0, 2.0))], energy_conserving=False)
    torch.testing.assert_close(near / far, torch.full_like(near, 4.0), rtol=1e-4, atol=0)


def test_bad_environment_maps(tmp_path):
    with pytest.raises(InputError, match="equirectangular"):
        EnvironmentLight(torch.ones(3, 10, 10))
    bad = torch.ones(3, 8, 16)
    bad[0, 0, 0] = float("nan")
    with pytest.raises(InputError, match="NaN"):
        EnvironmentLight(bad)
    (tmp_path / "broken.hdr").write_bytes(b"#?RADIANCE\nnot really")
    with pytest.raises(InputError, match="broken.hdr"):
        load_environment(tmp_path / "broken.hdr")
    from PIL import Image

    Image.fromarray((np.random.default_rng(0).random((16, 32, 3)) * 255).astype(np.uint8)).save(
        tmp_path / "ldr.png")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = load_environment(tmp_path / "ldr.png")
    assert env.radiance.shape == (3, 16, 32)
    assert any("LDR" in str(w.message) for w in caught)
    Image.new("RGB", (30, 20)).save(tmp_path / "square.png")
    with pytest.raises(InputError, match="equirectangular"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        load_environment(tmp_path / "square.png")


def test_nan_maps_are_rejected():
    m = material(size=4)
    m.roughness[0, 0, 0] = float("inf")
    with pytest.raises(InputError, match="NaN or infinite"):
        render(m, [FlashLight()])


@pytest.mark.shared
def test_shared_hdrs_load_and_render(shared_data):
    m = material(size=16)
    for path in sorted((shared_data / "envmaps").glob("*.hdr"))[:2]:
        env = load_environment(path)
        assert env.radiance.shape[-1] == 2 * env.radiance.shape[-2]
        img = render(m, [env])
        assert torch.isfinite(img).all() and float(img.mean()) > 0


def test_sun_extraction_conserves_energy():
    from controlmat.render.envmap import extract_sun
    from controlmat.render.lights import equirect_solid_angles

    env = procedural_sky(128, sun_elevation=35, sun_azimuth=70)
    residual, suns = extract_sun(env.radiance)
    assert len(suns) == 1
    direction, irradiance, spread = suns[0]
    sa = equirect_solid_angles(128, 256)
    total = (env.radiance * sa).sum((1, 2))
    torch.testing.assert_close((residual * sa).sum((1, 2)) + irradiance, total, rtol=1e-4, atol=0)
    elevation = math.degrees(math.asin(float(direction[2])))
    azimuth = math.degrees(math.atan2(float(direction[1]), float(direction[0])))
    assert elevation == pytest.approx(35, abs=1) and azimuth == pytest.approx(70, abs=1)
    assert spread < math.radians(1.5)
    # a smooth sky has no sun to take out
    assert extract_sun(procedural_sky(64, sun_power=0.0).radiance)[1] == []


@pytest.mark.parametrize("height", [32, 48])
def test_irradiance_by_fft_equals_the_brute_force_sum(height):
    """The FFT along longitude is a reordering of the double loop's sums, not an
    approximation: equal to float rounding, for the default and a size that does not divide
    the source's 128 rows; a uniform sky of radiance L gives E = pi L on every normal."""
    from controlmat.render.envmap import irradiance_brute_force, irradiance_map

    g = torch.Generator().manual_seed(0)
    env = torch.rand(3, 96, 192, generator=g) ** 4 * 5  # a few bright texels, as a sky with a sun
    env[:, 10, 17] = 400.0  # and one very bright texel off the grid's symmetry
    fast, ref = irradiance_map(env, height), irradiance_brute_force(env, height)
    assert fast.shape == ref.shape == (3, height, 2 * height)
    torch.testing.assert_close(fast, ref, rtol=1e-5, atol=1e-5 * float(ref.abs().max()))
    uniform = irradiance_map(torch.full((3, 64, 128), 0.7), height)
    torch.testing.assert_close(uniform, torch.full_like(uniform, math.pi * 0.7), rtol=1e-3, atol=0)
