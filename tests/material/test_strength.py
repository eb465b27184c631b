"""material.strength and `--relief` / `--roughness-strength`: a relief scaled by a is the
relief of the height scaled by a (its normals those of that height), the roughness is pulled
to 0.5 and no further, 1 changes nothing, a capture at a strength is the full capture scaled,
the factors are the model's recommendation for captures only, and bad values are refused."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import replace

import pytest
import torch

from controlmat.errors import InputError
from controlmat.material.maps import MaterialMaps
from controlmat.material.relief import normal_from_height
from controlmat.material.strength import (
    METAL_FLOOR,
    NEUTRAL_ROUGHNESS,
    floor_metallic,
    scale_relief,
    with_strength,
)
from controlmat.models.bundle import build_bundle, load_bundle, save_bundle
from controlmat.pipeline import SamplingOptions, capture, generate, model_defaults


def _material(seed: int = 0, s: int = 48) -> MaterialMaps:
    g = torch.Generator().manual_seed(seed)
    height = torch.nn.functional.avg_pool2d(torch.rand(1, 1, s, s, generator=g), 5, 1, 2, count_include_pad=False)[0]
    height = (height - height.min()) / (height.max() - height.min())
    return MaterialMaps.from_maps(torch.rand(3, s, s, generator=g), normal=normal_from_height(height, 0.05),
                                  height=height, roughness=torch.rand(1, s, s, generator=g))


@pytest.mark.parametrize("a", [0.0, 0.3, 0.75])
def test_a_scaled_relief_is_the_relief_of_the_scaled_height(a):
    m = _material()
    normal, height = scale_relief(m.normal, m.height, a)
    mean = m.height.mean()
    torch.testing.assert_close(height, mean + a * (m.height - mean))
    # normals from heights are linear in their slopes: the normals of the scaled height
    torch.testing.assert_close(normal, normal_from_height(height, 0.05), atol=1e-5, rtol=0)
    torch.testing.assert_close(height.mean(), mean)  # the mean level is kept
    if a == 0:
        assert torch.equal(normal[:2], torch.zeros_like(normal[:2])) and float(height.std()) < 1e-6


def test_the_roughness_is_pulled_to_the_constant_and_one_changes_nothing():
    m = _material(1)
    assert with_strength(m) is m and with_strength(m, relief=1.0, roughness=1.0) is m
    half = with_strength(m, roughness=0.5)
    torch.testing.assert_close(half.roughness - NEUTRAL_ROUGHNESS, 0.5 * (m.roughness - NEUTRAL_ROUGHNESS))
    assert torch.equal(half.normal, m.normal) and torch.equal(half.height, m.height)
    flat = with_strength(m, relief=0.0, roughness=0.0)
    assert torch.equal(flat.roughness, torch.full_like(m.roughness, NEUTRAL_ROUGHNESS))
    assert flat.meta["strength"] == {"relief": 0.0, "roughness": 0.0}
    assert torch.equal(flat.basecolor, m.basecolor)  # only relief and roughness change
    assert torch.equal(m.roughness, _material(1).roughness)  # the original is not changed


def test_faint_metal_is_floored_without_a_step():
    m = _material(3)
    ramp = torch.linspace(0, 1, 10001).view(1, 1, -1).expand(1, 4, -1)
    m = dataclasses.replace(m, metallic=ramp.clone(), basecolor=m.basecolor[:, :4, :1].expand(3, 4, 10001).clone(),
                            normal=m.normal[:, :4, :1].expand(3, 4, 10001).clone(), height=ramp.clone(),
                            roughness=ramp.clone(), opacity=torch.ones_like(ramp))
    got = floor_metallic(m).metallic[0, 0]
    lo, hi = METAL_FLOOR
    x = ramp[0, 0]
    assert torch.equal(got[x <= lo], torch.zeros_like(got[x <= lo]))  # faint metal is none
    assert torch.equal(got[x >= hi], x[x >= hi])  # metal is kept
    steps = got[1:] - got[:-1]
    assert float(steps.min()) >= 0 and float(steps.max()) < 5e-4  # monotone, and no contour where it ramps
    assert torch.equal(floor_metallic(m).height, m.height) and torch.equal(m.metallic, ramp)  # only the metalness, a copy


def test_a_capture_and_a_generation_draw_no_faint_metal_unless_told_to(bundle):
    # the floor is on by default (a model without a metal_floor recommendation);
    # --no-metal-floor (metal_floor=False) gives the maps as drawn
    photo = torch.rand(3, 64, 64, generator=torch.Generator().manual_seed(4))
    opts = SamplingOptions(size=(64, 64), steps=2, seed=0, guidance=1.0)
    floored = capture(photo, bundle, opts)[0], generate(bundle, opts)[0]
    off = dataclasses.replace(opts, metal_floor=False)
    drawn = capture(photo, bundle, off)[0], generate(bundle, off)[0]
    for got, raw in zip(floored, drawn, strict=True):
        torch.testing.assert_close(got.maps.metallic, floor_metallic(raw.maps).metallic, atol=0, rtol=0)
        torch.testing.assert_close(got.maps.basecolor, raw.maps.basecolor, atol=0, rtol=0)
        assert got.meta["options"]["metal_floor"] is True and raw.meta["options"]["metal_floor"] is False
    assert float(drawn[0].maps.metallic.min()) < 0.1 < float(drawn[0].maps.metallic.max())  # the floor had work


@pytest.mark.parametrize("bad", [-0.1, 1.5, float("nan")])
def test_bad_strengths_are_refused(bad):
    with pytest.raises(InputError, match="between 0"):
        with_strength(_material(), relief=bad)
    with pytest.raises(InputError, match="--roughness-strength"):
        SamplingOptions(roughness_strength=bad).check()
    with pytest.raises(InputError, match="--relief"):
        SamplingOptions(relief=bad).check()


@pytest.fixture(scope="module")
def bundle():
    return build_bundle("tiny", seed=0).eval()


def test_a_capture_at_a_strength_is_the_full_capture_scaled(bundle):
    photo = torch.rand(3, 64, 64, generator=torch.Generator().manual_seed(2))
    opts = SamplingOptions(size=(64, 64), steps=2, seed=0, guidance=1.0)
    full = capture(photo, bundle, opts)[0]
    weak = capture(photo, bundle, replace(opts, relief=0.4, roughness_strength=0.6))[0]
    want = with_strength(full.maps, relief=0.4, roughness=0.6)
    torch.testing.assert_close(weak.maps.to_tensor(), want.to_tensor())
    assert weak.meta["options"]["relief"] == 0.4 and weak.meta["options"]["roughness_strength"] == 0.6
    assert full.meta["options"]["relief"] == 1.0  # the tiny model recommends nothing: as drawn


def test_the_strengths_are_a_recommendation_for_captures(bundle, tmp_path):
    from controlmat.cli import main

    save_bundle(bundle, tmp_path / "m")
    doc = json.loads((tmp_path / "m" / "bundle.json").read_text())
    doc.setdefault("sampling", {}).update(relief=0.5, roughness_strength=0.25)
    (tmp_path / "m" / "bundle.json").write_text(json.dumps(doc))
    b = load_bundle(tmp_path / "m")
    o = model_defaults(SamplingOptions(), b)
    assert (o.relief, o.roughness_strength) == (0.5, 0.25)
    g = model_defaults(SamplingOptions(), b, photo=False)  # a generation draws its own relief in full
    assert (g.relief, g.roughness_strength) == (1.0, 1.0)
    assert model_defaults(SamplingOptions(relief=1.0), b).relief == 1.0
    gen = generate(b, SamplingOptions(size=(64, 64), steps=1, seed=0, relief=0.0))[0]
    assert float(gen.maps.normal[:2].abs().max()) == 0.0  # asked for, a generation is flattened too
    assert main(["generate", "--model", str(tmp_path / "m"), "--size", "64", "--steps", "1", "--relief", "2",
                 "-o", str(tmp_path / "bad")]) == 2
    assert not (tmp_path / "bad").exists()
    # the metal floor: on unless the model recommends otherwise, and --no-metal-floor wins
    assert model_defaults(SamplingOptions(), b).metal_floor is True
    doc["sampling"]["metal_floor"] = False
    (tmp_path / "m" / "bundle.json").write_text(json.dumps(doc))
    assert model_defaults(SamplingOptions(), load_bundle(tmp_path / "m")).metal_floor is False
    assert main(["generate", "--model", str(tmp_path / "m"), "--size", "64", "--steps", "1", "--metal-floor",
                 "-o", str(tmp_path / "on"), "--quiet"]) == 0
    meta = json.loads(next((tmp_path / "on").rglob("material.json")).read_text())
    assert meta["options"]["metal_floor"] is True


def test_the_photo_height_adds_the_photos_brightness_at_a_share_of_the_heights_spread():
    from controlmat.material.maps import srgb_to_linear
    from controlmat.material.strength import photo_height

    m = _material(3)
    photo = torch.rand(3, 24, 24, generator=torch.Generator().manual_seed(4))  # resized to the height's 48 px
    assert photo_height(m.height, photo, 0.0) is m.height
    h = photo_height(m.height, photo, 0.5)
    assert h.shape == m.height.shape and float(h.min()) >= 0 and float(h.max()) <= 1
    lum = srgb_to_linear(torch.nn.functional.interpolate(photo[None], size=(48, 48), mode="bilinear",
                                                         align_corners=False, antialias=True)[0])
    lum = (0.2126 * lum[0] + 0.7152 * lum[1] + 0.0722 * lum[2]).flatten()

    def corr(a, b):
        return float(torch.corrcoef(torch.stack([a.flatten(), b.flatten()]))[0, 1])

    assert corr(h, lum) > corr(m.height, lum) + 0.2
    # what was added is the luminance at half the height's spread (up to the move back into [0, 1])
    added = photo_height(m.height * 0.5 + 0.25, photo, 0.5) - (m.height * 0.5 + 0.25)
    assert abs(float(added.std()) - 0.5 * float((m.height * 0.5).std())) < 0.01
    flat = torch.full((3, 24, 24), 0.4)
    torch.testing.assert_close(photo_height(m.height, flat, 0.5), m.height)


def test_a_capture_with_the_photo_height_is_the_capture_lifted_and_a_tileable_one_takes_none(bundle, tmp_path):
    from controlmat.material.strength import photo_height

    photo = torch.rand(3, 64, 64, generator=torch.Generator().manual_seed(5))
    opts = SamplingOptions(size=(64, 64), steps=2, seed=0, guidance=1.0)
    plain = capture(photo, bundle, opts)[0]
    lifted = capture(photo, bundle, replace(opts, photo_height=0.4))[0]
    torch.testing.assert_close(lifted.maps.height, photo_height(plain.maps.height, photo, 0.4))
    assert torch.equal(lifted.maps.normal, plain.maps.normal)
    with pytest.raises(InputError, match="does not tile"):
        SamplingOptions(tileable=True, photo_height=0.4).check()
    with pytest.raises(InputError, match="--photo-height"):
        SamplingOptions(photo_height=1.5).check()
    save_bundle(bundle, tmp_path / "m")
    doc = json.loads((tmp_path / "m" / "bundle.json").read_text())
    doc.setdefault("sampling", {})["photo_height"] = 0.4
    (tmp_path / "m" / "bundle.json").write_text(json.dumps(doc))
    b = load_bundle(tmp_path / "m")
    assert model_defaults(SamplingOptions(), b).photo_height == 0.4
    assert model_defaults(SamplingOptions(tileable=True), b).photo_height == 0.0  # the photo does not tile
    assert model_defaults(SamplingOptions(), b, photo=False).photo_height == 0.0


def test_a_masked_capture_takes_no_brightness_from_under_the_mask(bundle):
    from controlmat.diffusion.regions import fill_region
    from controlmat.material.strength import photo_height

    photo = torch.rand(3, 64, 64, generator=torch.Generator().manual_seed(6)) * 0.3
    photo[:, 20:40, 20:40] = 0.6 + 0.4 * torch.rand(3, 20, 20, generator=torch.Generator().manual_seed(7))  # masked
    mask = torch.zeros(64, 64)
    mask[18:42, 18:42] = 1
    opts = SamplingOptions(size=(64, 64), steps=2, seed=0, guidance=1.0)
    plain = capture(photo, bundle, opts, mask=mask)[0]
    lifted = capture(photo, bundle, replace(opts, photo_height=0.5), mask=mask)[0]
    region = mask > 0.5
    seen = fill_region(photo, region, False)  # what the models read of it
    torch.testing.assert_close(lifted.maps.height, photo_height(plain.maps.height, seen, 0.5))
    # the highlight drew no relief: inside the mask the height is the plain one, shifted (and
    # scaled, where the whole moved back into [0, 1]) but for the fill's gentle slope (with
    # the masked pixels' own brightness instead: 0.94)
    a, b = lifted.maps.height[0, 22:38, 22:38].flatten(), plain.maps.height[0, 22:38, 22:38].flatten()
    assert float(torch.corrcoef(torch.stack([a, b]))[0, 1]) > 0.999
    c = photo_height(plain.maps.height, photo, 0.5)[0, 22:38, 22:38].flatten()
    assert float(torch.corrcoef(torch.stack([c, b]))[0, 1]) < 0.99
