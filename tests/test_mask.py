"""Mask-guided capture (the paper's inpainting): a region the user marks is hidden from the
ControlNet, the global condition, the first guess and the colour anchoring, and made from
the surrounding material; outside it the capture stays the capture without a mask; bad
masks are refused up front with exit code 2."""

import json

import numpy as np
import pytest
import torch
from PIL import Image

from controlmat.cli import main
from controlmat.diffusion.patching import PhotoCondition
from controlmat.diffusion.regions import check_region, fill_from_around, region_at
from controlmat.errors import InputError
from controlmat.pipeline import SamplingOptions, capture
from tests.test_pipeline import FAST, model_dir, photo, tiny, write_photo  # noqa: F401 (fixtures)


def disc(h: int, w: int, cy: float, cx: float, r: float) -> torch.Tensor:
    yy, xx = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
    return ((yy - cy) ** 2 + (xx - cx) ** 2 <= r**2).float()


def test_the_region_is_masked_in_the_condition_and_cuts_equal_the_whole():
    img = torch.rand(3, 48, 40, generator=torch.Generator().manual_seed(1))
    region = disc(48, 40, 20, 12, 6) > 0
    for tileable in (False, True):
        lazy = PhotoCondition(img, tileable, 1 / 16, dtype=torch.float32, region=region)
        whole = lazy.materialize()
        assert torch.all(whole[0, 3][region] == 1) and torch.all(whole[0, :3][:, region] == 0)
        assert torch.equal(whole[0, 3] > 0, region | (PhotoCondition(img, tileable, 1 / 16).materialize()[0, 3] > 0))
        for dy, dx, top, left in [(8, 16, 40, 32), (-5, 3, 17, 2)]:
            rows, cols = torch.arange(top, top + 16) % 48, torch.arange(left, left + 16) % 40
            expected = torch.roll(whole, (dy, dx), dims=(-2, -1))[..., rows, :][..., cols]
            assert torch.equal(lazy.rolled(dy, dx).crop(top, left, 16, 16), expected)


def test_a_thin_mark_survives_the_small_scales():
    line = torch.zeros(512, 512, dtype=torch.bool)
    line[200, :] = True  # one pixel high
    small = region_at(line, 128, 128)
    assert small.shape == (128, 128) and small[50].all() and small.sum() == 128


def test_bad_masks_are_refused():
    img = torch.rand(3, 64, 96)
    with pytest.raises(InputError, match="empty"):
        check_region(torch.zeros(64, 96), img)
    with pytest.raises(InputError, match="white everywhere"):
        check_region(torch.ones(32, 48), img)
    with pytest.raises(InputError, match="aspect ratio"):
        check_region(torch.ones(64, 64), img)
    region = check_region(disc(32, 48, 16, 24, 5), img)  # half the size: resized to the photo's
    assert region.shape == (64, 96) and region[32, 48] and not region[0, 0]


def test_the_fill_from_around_fills_a_hole_smoothly():
    """A constant comes back as itself, a plane (not periodic) as a plane, a periodic field
    as a field that wraps; nothing known, zeros."""
    hole = torch.zeros(128, 96, dtype=torch.bool)
    hole[30:70, 20:60] = True
    const = torch.tensor([0.3, -0.2])[:, None, None].expand(2, 128, 96)
    torch.testing.assert_close(fill_from_around(const, ~hole, False), const, atol=1e-5, rtol=0)
    yy, xx = torch.meshgrid(torch.linspace(0, 1, 128), torch.linspace(0, 1, 96), indexing="ij")
    plane = (0.5 * xx + 0.25 * yy)[None]
    assert float((fill_from_around(plane, ~hole, False) - plane)[:, hole].abs().max()) < 0.02
    band = torch.ones(128, 96, dtype=torch.bool)  # the whole border, across the wrap
    band[16:-16, 12:-12] = False
    wave = torch.sin(2 * torch.pi * torch.arange(96) / 96)[None, None, :].expand(1, 128, 96)
    wrapped, edged = fill_from_around(wave, ~band, True), fill_from_around(wave, ~band, False)
    assert float((wrapped[..., 0] - wrapped[..., -1]).abs().max()) < 0.1  # across the wrap, a neighbour's step
    assert float((edged[..., 0] - edged[..., -1]).abs().min()) > 1  # each side from its own edge
    assert torch.equal(fill_from_around(const, torch.zeros(128, 96, dtype=torch.bool), False), torch.zeros_like(const))


@pytest.fixture(scope="module")
def shipped():
    from controlmat.models.bundle import load_bundle
    from controlmat.models.shipped import SHIPPED

    if not (SHIPPED / "bundle.json").is_file():
        pytest.skip("no shipped model in this checkout")
    return load_bundle(SHIPPED)


@pytest.fixture(scope="module")
def highlight():
    """A brown texture with a white highlight painted in, the highlight's mask, and the
    shipped model's captures of it at 128 px (same seed) without and with the mask; and the
    texture without the highlight."""
    g = torch.Generator().manual_seed(0)
    base = torch.tensor([0.45, 0.30, 0.18])[:, None, None] * (0.85 + 0.3 * torch.rand(1, 128, 128, generator=g))
    spot = disc(128, 128, 60, 70, 14)
    return torch.where(spot > 0, torch.ones(3, 1, 1), base), spot, base


def test_a_masked_capture_is_the_capture_of_the_photo_without_what_the_mask_hides(shipped, highlight):
    """Same seed: the photo with a highlight captured with the highlight masked, against the
    texture without the highlight captured plainly. Nothing the mask hides reaches the maps:
    not the diffusion's condition, not the global condition, not the estimate blended in,
    which reads the photo with the region filled from around it (before 2026-12-25 it read
    the highlight, which made the whole material glossy). Measured with v0.7: outside the mask
    dilated by 24 px 0.007 / 0.006 / 0.011 against the unmasked capture's 0.089 / 0.010 / 0.365
    (basecolor / normal / roughness; the highlight read as gloss took the roughness from about
    0.61 to 0.26), inside 0.044 / 0.021 / 0.029 (0.045 / 0.021 / 0.028 with the guess's masked latents
    set to the mean of the rest, until 2026-12-25; v0.6.2: 0.005 / 0.003 / 0.006 outside, 0.032 /
    0.016 / 0.022 inside); the height is stretched to [0, 1] per material, so a highlight's
    removal moves it everywhere."""
    img, spot, base = highlight
    opts = SamplingOptions(size=(128, 128), seed=0, steps=10)
    clean = capture(base, shipped, opts)[0].maps
    plain = capture(img, shipped, opts)[0].maps
    masked = capture(img, shipped, opts, mask=spot)[0]
    assert masked.meta["mask"]["share"] == pytest.approx(float(spot.mean()), abs=1e-3)
    outside, inside = disc(128, 128, 60, 70, 38) == 0, spot > 0

    def rmse(a, b, where):
        return float((a - b).pow(2).mean(0)[where].mean().sqrt())

    for name in ("basecolor", "normal", "roughness"):
        got, clean_map = getattr(masked.maps, name), getattr(clean, name)
        assert rmse(got, clean_map, outside) < 0.03, name
        assert rmse(got, clean_map, inside) < 0.06, name
        assert rmse(got, clean_map, outside) <= rmse(getattr(plain, name), clean_map, outside), name
    assert rmse(masked.maps.roughness, clean.roughness, outside) < 0.25 * rmse(plain.roughness, clean.roughness, outside)


def test_what_the_mask_hides_does_not_reach_the_capture_at_all(shipped, highlight):
    """Two photos that differ only under the mask (a white highlight, a blue disc) give the
    same capture bit for bit, plain, with the light evened, and tileable with the light
    evened: no part of the capture reads the hidden pixels. Before 2026-12-25 --even-light,
    the tileable cut, the first guess and the spatial condition's resampling read the photo
    itself: tileable with the light evened, the two captures differed by up to 0.165 on the
    basecolor and 0.209 on the height."""
    white, spot, base = highlight
    blue = torch.where(spot > 0, torch.tensor([0.0, 0.1, 0.9])[:, None, None], base)
    for kw in ({}, {"even_light": "on"}, {"tileable": True, "even_light": "on"}):
        opts = SamplingOptions(size=(128, 128), seed=0, steps=3, **kw)
        a, b = capture(white, shipped, opts, mask=spot)[0].maps, capture(blue, shipped, opts, mask=spot)[0].maps
        for name in ("basecolor", "normal", "height", "roughness", "metallic"):
            assert torch.equal(getattr(a, name), getattr(b, name)), (kw, name)


def test_a_highlight_under_the_mask_is_gone_from_the_basecolor(shipped, highlight):
    """With the highlight masked, the basecolor there is the surrounding material's, not
    white. Measured with v0.7: luminance inside 0.495 masked (0.485 around it; 0.496 and
    0.486 with the guess's masked latents set to the mean of the rest), 0.683 without
    the mask; v0.6.2 0.502 masked (0.485 around it), 0.674 without the mask (0.361 around
    it); in the photo 1.0 and 0.31. Masked, the estimate reads the texture without the
    highlight, and sets it brighter (the plain capture of the texture alone: 0.48). Before the estimate read the photo with its region filled (2026-12-25):
    0.388 masked (0.366 around it); and before the masked region started from the mean of
    the rest of the guess (2026-12-24), from every material's mean: 0.407 masked (0.366
    around), too bright by 0.04. v0.6 and v0.6.1: 0.466 masked (0.442 around
    it), 0.542 without the mask (0.431 around it). v0.5.1: 0.452 masked
    (0.425 around), 0.490 without (0.414). v0.5: 0.452 masked (0.441
    around), 0.495 without (0.427); v0.4: 0.42 masked, 0.48 without, 0.38 around."""
    img, spot, _ = highlight
    opts = SamplingOptions(size=(128, 128), seed=0, steps=10)
    plain = capture(img, shipped, opts)[0].maps.basecolor.mean(0)
    masked = capture(img, shipped, opts, mask=spot)[0].maps.basecolor.mean(0)
    inside, ring = spot > 0, (disc(128, 128, 60, 70, 30) > 0) & (spot == 0)
    assert float(plain[inside].mean()) > float(plain[ring].mean()) + 0.05  # without the mask it shows
    assert float(masked[inside].mean()) < float(masked[ring].mean()) + 0.03  # with it, it is gone
    assert float(masked[inside].mean()) < float(plain[inside].mean()) - 0.03


def test_a_masked_tileable_capture_at_1024_px(shipped, highlight):
    """The mask works with --tileable and through the multiscale ladder's patches."""
    img, spot, _ = highlight
    big = torch.nn.functional.interpolate(img[None], size=(1024, 1024), mode="bilinear", align_corners=False)[0]
    r = capture(big, shipped, SamplingOptions(size=(1024, 1024), seed=0, steps=2, tileable=True), mask=spot)[0]
    assert r.maps.shape == (1024, 1024) and r.meta["tiling"] and r.meta["mask"]["share"] > 0.03


def test_cli_mask_is_checked_up_front_and_recorded(tmp_path, model_dir, capsys):  # noqa: F811
    good = write_photo(tmp_path / "photo.png")
    w, h = Image.open(good).size
    arr = np.zeros((h, w), np.uint8)
    arr[h // 3 : h // 2, w // 3 : w // 2] = 255
    Image.fromarray(arr).save(tmp_path / "mask.png")
    Image.fromarray(np.zeros((h, w), np.uint8)).save(tmp_path / "empty.png")
    Image.fromarray(np.full((h, w), 255, np.uint8)).save(tmp_path / "white.png")
    Image.fromarray(np.zeros((h, 2 * w), np.uint8)).save(tmp_path / "wide.png")
    common = ["--model", str(model_dir), "--size", "64", "--steps", "2"]
    for mask, message in [("empty.png", "empty"), ("white.png", "white everywhere"), ("wide.png", "aspect ratio"),
                          ("missing.png", "missing.png")]:
        out = tmp_path / f"o-{mask}"
        assert main(["capture", str(good), "-o", str(out), "--mask", str(tmp_path / mask), *common]) == 2
        assert message in capsys.readouterr().err and not out.exists()
    assert main(["capture", str(good), str(good), "-o", str(tmp_path / "two"), "--mask",
                 str(tmp_path / "mask.png"), *common]) == 2
    assert "one photo" in capsys.readouterr().err
    out = tmp_path / "ok"
    assert main(["capture", str(good), "-o", str(out), "--mask", str(tmp_path / "mask.png"), "--quiet", *common]) == 0
    meta = json.loads((out / "photo" / "material.json").read_text())
    record = meta["generation"]["mask"]
    assert record["file"] == str(tmp_path / "mask.png") and len(record["sha256"]) == 64 and 0 < record["share"] < 0.2
