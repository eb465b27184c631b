import math

import pytest
import torch

from controlmat.errors import InputError
from controlmat.material.maps import (
    DEFAULT_DEPTH,
    NUM_CHANNELS,
    MaterialMaps,
    flip_green,
    height_from_normal,
    height_normal_agreement,
    linear_to_srgb,
    measure_normal_convention,
    normal_from_height,
    relief_from_normals,
    renormalize,
    srgb_to_linear,
)
from tests.conftest import random_material


def smooth_height(h=64, w=64, seed=0):
    """A periodic height made of a few low-frequency sinusoids."""
    g = torch.Generator().manual_seed(seed)
    y = torch.arange(h, dtype=torch.float64)[:, None] / h
    x = torch.arange(w, dtype=torch.float64)[None, :] / w
    z = torch.zeros(h, w, dtype=torch.float64)
    for _ in range(6):
        kx, ky = (int(v) for v in torch.randint(-4, 5, (2,), generator=g))
        phase = float(torch.rand(1, generator=g)) * 2 * math.pi
        z += torch.cos(2 * math.pi * (kx * x + ky * y) + phase)
    z = (z - z.min()) / (z.max() - z.min())
    return z[None]


def test_pack_unpack_roundtrip(material):
    x = material.to_tensor()
    assert x.shape == (NUM_CHANNELS, 32, 48)
    assert x.min() >= -1 and x.max() <= 1
    back = MaterialMaps.from_tensor(x)
    for name, value in material.maps().items():
        expected = renormalize(value) if name == "normal" else value
        torch.testing.assert_close(getattr(back, name), expected, atol=1e-5, rtol=0)


def test_channel_order_is_the_design_order(material):
    x = material.to_tensor()
    torch.testing.assert_close(x[0:3], material.basecolor * 2 - 1)
    torch.testing.assert_close(x[3:5], material.normal[:2])
    torch.testing.assert_close(x[5:6], material.height * 2 - 1)
    torch.testing.assert_close(x[6:7], material.roughness * 2 - 1)
    torch.testing.assert_close(x[7:8], material.metallic * 2 - 1)
    torch.testing.assert_close(x[8:9], material.opacity * 2 - 1)


def test_from_tensor_reconstructs_unit_normals_and_clamps():
    x = torch.randn(2, NUM_CHANNELS, 8, 8) * 3
    m = MaterialMaps.from_tensor(x)
    assert m.batch_shape == (2,)
    torch.testing.assert_close(m.normal.norm(dim=-3), torch.ones(2, 8, 8))
    assert (m.normal[:, 2] >= 0).all()
    assert m.basecolor.min() >= 0 and m.basecolor.max() <= 1


def test_gl_dx_is_an_involution(material):
    dx = material.to_dx()
    assert torch.equal(dx[1], -material.normal[1])
    assert torch.equal(MaterialMaps.normal_from_dx(dx), material.normal)
    assert torch.equal(flip_green(flip_green(material.normal)), material.normal)


def test_defaults_for_missing_maps():
    base = torch.rand(3, 16, 16)
    m = MaterialMaps.from_maps(base)
    assert torch.equal(m.opacity, torch.ones(1, 16, 16))
    assert torch.equal(m.metallic, torch.zeros(1, 16, 16))
    assert torch.equal(m.normal[2], torch.ones(16, 16))


def test_normal_from_height_slopes_follow_the_gl_convention():
    # Height rising to the right (+x) tilts the normal left (-x); rising upwards (towards
    # row 0) tilts it down (-y): the surface faces away from the slope.
    h, w = 32, 32
    cols = torch.arange(w, dtype=torch.float64)
    rows = torch.arange(h, dtype=torch.float64)
    ramp_x = torch.sin(2 * math.pi * cols / w)[None, None, :].expand(1, h, w)
    n = normal_from_height(ramp_x, depth=0.1)
    rising = 2  # sin is rising near column 0..7
    assert n[0, :, rising].max() < 0
    ramp_up = torch.sin(-2 * math.pi * rows / h)[None, :, None].expand(1, h, w)  # rising upwards
    n = normal_from_height(ramp_up, depth=0.1)
    # rows just above row 0 (i.e. row h-2) have the height rising towards the top
    assert n[1, 1, :].max() < 0  # at row 1, moving up (to row 0) the height rises
    assert n[2].min() > 0


def test_frankot_chellappa_inverts_normal_from_height():
    z = smooth_height()
    n = normal_from_height(z, depth=0.05)
    back = height_from_normal(n, depth=0.05)
    zc = z - z.mean()
    torch.testing.assert_close(back, zc, atol=1e-6, rtol=0)


def _corr(a, b):
    a, b = a.flatten().double(), b.flatten().double()
    a, b = a - a.mean(), b - b.mean()
    return float((a * b).sum() / (a.norm() * b.norm()))


def test_frankot_chellappa_survives_a_few_horizontal_normals():
    # Painted and generated normal maps have a few pixels near the horizontal; their slopes
    # (nx / nz) are near-infinite. Uncapped, three such pixels make a spike that fills the
    # height range and leaves the rest flat after normalising (matfuse_castle_brick).
    z = smooth_height()
    n = normal_from_height(z, depth=0.05).clone()
    for r, c in ((5, 9), (30, 40), (50, 12)):
        n[:, r, c] = torch.tensor([1.0, 0.0, 0.0], dtype=n.dtype)
    back = height_from_normal(n, depth=0.05)
    assert _corr(back, z) > 0.95  # uncapped: 0.01
    spiky = n.clone()
    spiky[:, 5, 9] = torch.tensor([1.0, 0.0, 1e-6], dtype=n.dtype)  # nz clamped to 1e-3: slope 1000
    normalised = MaterialMaps.from_maps(torch.rand(3, 64, 64), normal=spiky.float()).height
    assert float(normalised.std()) > 0.5 * float(z.std())  # uncapped: 0.16 times


def test_height_normal_agreement_tells_height_from_depth():
    z = smooth_height().float()
    n = normal_from_height(z)
    assert height_normal_agreement(z, n) > 0.99
    assert height_normal_agreement(1 - z, n) < -0.99  # a depth map
    other = normal_from_height(smooth_height(seed=5).float())
    assert abs(height_normal_agreement(z, other)) < 0.5
    assert height_normal_agreement(torch.full_like(z, 0.5), n) == 0.0  # flat: no evidence either way


def test_relief_is_the_depth_the_normals_were_made_with():
    z = smooth_height().float()
    n = normal_from_height(z, depth=0.037)
    assert relief_from_normals(z, n) == pytest.approx(0.037, rel=1e-6)
    assert relief_from_normals(z * 0.5, n) == pytest.approx(0.074, rel=1e-6)  # half the range: twice the scale
    assert relief_from_normals(1 - z, n) is None  # slopes against the normals'
    assert relief_from_normals(torch.full_like(z, 0.5), n) is None  # flat
    m = MaterialMaps.from_maps(torch.rand(3, 64, 64), height=z, depth=0.037)
    assert m.relief() == pytest.approx(0.037, rel=1e-6)
    assert m.relief(max_size=32) == pytest.approx(0.037, rel=0.05)  # measured on a smaller copy
    assert MaterialMaps.from_maps(torch.rand(3, 8, 8)).relief() == DEFAULT_DEPTH


def test_missing_height_is_integrated_and_missing_normal_derived():
    z = smooth_height(32, 32).float()
    n = normal_from_height(z)
    m = MaterialMaps.from_maps(torch.rand(3, 32, 32), normal=n)
    assert m.meta["derived"] == ["height"]
    zc = (z - z.min()) / (z.max() - z.min())
    torch.testing.assert_close(m.height, zc, atol=1e-4, rtol=0)
    m2 = MaterialMaps.from_maps(torch.rand(3, 32, 32), height=z)
    assert m2.meta["derived"] == ["normal"]
    torch.testing.assert_close(m2.normal, n)


def test_two_channel_normal_gets_z():
    xy = torch.tensor([0.6, 0.0]).view(2, 1, 1).expand(2, 4, 4)
    m = MaterialMaps.from_maps(torch.rand(3, 4, 4), normal=xy)
    torch.testing.assert_close(m.normal[2], torch.full((4, 4), 0.8))


def test_height_normalisation_keeps_the_range():
    h = torch.linspace(-0.02, 0.03, 16).view(1, 4, 4)
    m = MaterialMaps.from_maps(torch.rand(3, 4, 4), height=h)
    assert m.height.min() == 0 and m.height.max() == 1
    lo, hi = m.height_range
    assert lo == pytest.approx(-0.02) and hi == pytest.approx(0.03)
    m2 = MaterialMaps.from_maps(torch.rand(3, 4, 4), height=torch.linspace(0.2, 0.6, 16).view(1, 4, 4))
    assert m2.height_range == (0.0, 1.0)  # already in [0, 1]: kept as is
    n = m2.normalized_height()
    assert n.height.min() == 0 and n.height.max() == 1
    assert n.height_range == pytest.approx((0.2, 0.6))


def test_roll_then_unroll_is_identity(material):
    rolled = material.roll(5, -7)
    assert not torch.equal(rolled.basecolor, material.basecolor)
    back = rolled.roll(-5, 7)
    for name, value in material.maps().items():
        assert torch.equal(getattr(back, name), value), name


def test_crop_wraps(material):
    h, w = material.shape
    c = material.crop(h - 4, w - 4, 8, 8)
    assert c.shape == (8, 8)
    assert torch.equal(c.basecolor[:, 4:, 4:], material.basecolor[:, :4, :4])
    assert torch.equal(c.basecolor[:, :4, :4], material.basecolor[:, -4:, -4:])
    with pytest.raises(ValueError):
        material.crop(h - 4, 0, 8, 8, wrap=False)


def test_resize_wraps_and_keeps_constants(material):
    r = material.resize(16, 24)
    assert r.shape == (16, 24)
    torch.testing.assert_close(r.normal.norm(dim=0), torch.ones(16, 24))
    const = MaterialMaps.from_maps(torch.full((3, 30, 30), 0.25))
    assert torch.allclose(const.resize(64).basecolor, torch.full((3, 64, 64), 0.25))
    # Periodic: resizing a rolled material equals rolling the resized one (shift by whole
    # output pixels).
    a = material.roll(0, 4).resize(16, 24)
    b = material.resize(16, 24).roll(0, 2)
    torch.testing.assert_close(a.basecolor, b.basecolor, atol=1e-5, rtol=0)


def test_batching(material):
    other = random_material(seed=1)
    batch = MaterialMaps.stack([material, other])
    assert batch.batch_shape == (2,) and len(batch) == 2
    a, b = batch.unbind()
    assert torch.equal(a.basecolor, material.basecolor)
    assert torch.equal(b.roughness, other.roughness)
    assert batch.to_tensor().shape == (2, 9, 32, 48)


def test_device_and_dtype_moves(material):
    m = material.to(dtype=torch.float64)
    assert m.dtype == torch.float64 and m.normal.dtype == torch.float64
    assert m.device.type == "cpu"


def test_mismatched_sizes_are_refused():
    with pytest.raises(InputError, match="different sizes"):
        MaterialMaps.from_maps(torch.rand(3, 8, 8), roughness=torch.rand(1, 8, 9))


def test_nan_is_rejected(material):
    bad = material.apply(lambda t: t)
    bad.roughness[0, 0, 0] = float("nan")
    with pytest.raises(InputError, match="NaN"):
        bad.check_finite()


def test_srgb_roundtrip():
    x = torch.linspace(0, 1, 101)
    torch.testing.assert_close(linear_to_srgb(srgb_to_linear(x)), x, atol=1e-6, rtol=0)
    assert float(srgb_to_linear(torch.tensor(0.5))) == pytest.approx(0.21404, abs=1e-4)


def test_convention_measurement_tells_gl_from_dx():
    # An anisotropic height (a diagonal ridge pattern and bumps) so the two readings differ.
    z = smooth_height(64, 64, seed=3).float()
    n = normal_from_height(z, depth=0.05)
    assert measure_normal_convention(n)["verdict"] == "gl"
    assert measure_normal_convention(flip_green(n))["verdict"] == "dx"


def test_from_tensor_inplace_equals_copy():
    x = torch.randn(9, 8, 8) * 2
    a = MaterialMaps.from_tensor(x.clone())
    b = MaterialMaps.from_tensor(x.clone(), inplace=True)
    for name in ("basecolor", "normal", "height", "roughness", "metallic", "opacity"):
        assert torch.equal(getattr(a, name), getattr(b, name)), name


def test_normals_from_xy_by_bands_equal_one_pass():
    from controlmat.material.maps import normal_from_xy, normal_z, renormalize

    xy = torch.rand(2, 2, 70, 33, generator=torch.Generator().manual_seed(0)) * 2.4 - 1.2
    xy[0, :, 5, 5] = 0  # flat
    one_pass = renormalize(torch.cat([xy, normal_z(xy)], dim=-3))
    assert torch.equal(normal_from_xy(xy, rows=16), one_pass)
    assert torch.equal(normal_from_xy(xy), one_pass)


def test_material_mean_is_the_mean_of_the_maps_and_of_the_normal_directions():
    from controlmat.material.maps import MaterialMean

    g = torch.Generator().manual_seed(0)
    items = [MaterialMaps.from_maps(torch.rand(3, 8, 8, generator=g), height=torch.rand(1, 8, 8, generator=g),
                                    roughness=torch.rand(1, 8, 8, generator=g)) for _ in range(3)]
    acc = MaterialMean()
    for m in items:
        acc.add(m)
    mean = acc.result()
    assert torch.allclose(mean.basecolor, torch.stack([m.basecolor for m in items]).mean(0))
    assert torch.allclose(mean.height, torch.stack([m.height for m in items]).mean(0))
    n = torch.stack([m.unit_normal() for m in items]).sum(0)
    assert torch.allclose(mean.normal, n / n.norm(dim=0, keepdim=True), atol=1e-6)
    sd = torch.stack([m.roughness for m in items]).double().std(0).mean()
    assert acc.spread()["roughness"] == pytest.approx(float(sd), rel=1e-5)
    # one material: itself, no spread
    one = MaterialMean()
    one.add(items[0])
    assert torch.allclose(one.result().basecolor, items[0].basecolor) and one.spread()["basecolor"] == 0
    with pytest.raises(ValueError, match="different sizes"):
        acc.add(MaterialMaps.from_maps(torch.rand(3, 4, 4)))
    with pytest.raises(ValueError, match="no material"):
        MaterialMean().result()


def test_snap_opacity_makes_near_opaque_and_near_clear_exact():
    from controlmat.material.maps import OPACITY_SNAP, snap_opacity

    o = torch.tensor([0.0, 0.5 * OPACITY_SNAP, 0.05, 0.5, 0.9, 1 - 0.5 * OPACITY_SNAP, 1.0])
    assert snap_opacity(o).tolist() == pytest.approx([0.0, 0.0, 0.05, 0.5, 0.9, 1.0, 1.0])


def test_opacity_without_real_cutouts_is_opaque():
    """A decoded map that is opaque but for noise (0.957 on 1.3% of the pixels, as a captured
    wood carving had) is written opaque and never exported as alphaMode BLEND."""
    from controlmat.material.maps import has_cutouts, snap_opacity

    o = torch.ones(1, 100, 100)
    o[0, :13, :10] = 0.957  # 1.3% of the pixels a little below 1
    o[0, 50, 50] = 0.2  # and one stray pixel clearly below: 0.01%, under the share of a cut-out
    assert not has_cutouts(o) and torch.equal(snap_opacity(o), torch.ones_like(o))
    o[0, 60:70, 60:70] = 0.0  # a real hole: 1% of the pixels
    assert has_cutouts(o) and float(snap_opacity(o).min()) == 0.0


def test_renormalize_gives_the_same_values_with_and_without_gradients():
    from controlmat.material.relief import renormalize

    x = torch.randn(2, 3, 5, 7, generator=torch.Generator().manual_seed(0))
    x[0, :, 0, 0] = 0  # no length: the flat normal
    x[1, :, 1, 1] = torch.tensor([0.0, 0.0, -5.0])  # pointing down: clamped to no length
    lean = renormalize(x)
    g = x.clone().requires_grad_()
    graded = renormalize(g)
    assert torch.equal(lean, graded.detach())
    assert torch.equal(lean[0, :, 0, 0], torch.tensor([0.0, 0.0, 1.0])) and torch.equal(lean[1, :, 1, 1], lean[0, :, 0, 0])
    graded.sum().backward()
    assert torch.isfinite(g.grad[1, :, 2:]).all()  # (at no length the gradient is undefined)
