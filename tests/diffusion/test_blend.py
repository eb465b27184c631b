"""The direct estimate blended into a capture (diffusion/blend.py): weight 0 is the capture,
weight 1 the estimate, the inpainted pixels (tile border, user mask) stay the diffusion's
so that a tileable capture still tiles, and the pipeline, CLI and bundle carry the option."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest
import torch

from controlmat.diffusion.blend import (
    MAX_ESTIMATE_PX,
    blend_estimate,
    blend_weight,
    estimate_at,
    hidden_pixels,
)
from controlmat.diffusion.regions import fill_region
from controlmat.errors import InputError
from controlmat.material.maps import MaterialMaps
from controlmat.models.bundle import build_bundle, save_bundle
from controlmat.models.estimator import EstimatorConfig, estimate_maps
from controlmat.models.presets import PRESETS
from controlmat.pipeline import SamplingOptions, capture

TINY = EstimatorConfig.for_preset(PRESETS["tiny"])


@pytest.fixture(scope="module")
def bundle():
    b = build_bundle("tiny", seed=0, estimator=TINY).eval()
    with torch.no_grad():  # an estimate that differs from the trivial one everywhere
        for p in b.estimator.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=torch.Generator().manual_seed(p.numel())))
    return b


def _maps(seed: int, s: int = 64) -> MaterialMaps:
    g = torch.Generator().manual_seed(seed)
    return MaterialMaps.from_tensor(torch.rand(9, s, s, generator=g) * 2 - 1)


def test_weight_zero_is_the_capture_and_one_the_estimate(bundle):
    photo, maps = torch.rand(3, 64, 64), _maps(0)
    assert blend_estimate(maps, estimate_at(bundle.estimator, photo, 64, 64), 0.0) is maps
    est = estimate_maps(bundle.estimator, photo)
    one = blend_estimate(maps, estimate_at(bundle.estimator, photo, 64, 64), 1.0)
    for name in ("basecolor", "height", "roughness", "metallic", "opacity", "normal"):
        torch.testing.assert_close(getattr(one, name), getattr(est, name), atol=1e-5, rtol=1e-5)
    half = blend_estimate(maps, estimate_at(bundle.estimator, photo, 64, 64), 0.5)
    torch.testing.assert_close(half.roughness, (maps.roughness + est.roughness) / 2)
    torch.testing.assert_close(half.normal.norm(dim=0), torch.ones(64, 64), atol=1e-5, rtol=0)
    assert half.meta["estimate_blend"] == 0.5


def test_a_map_with_a_share_of_its_own_takes_it_and_the_others_the_blends(bundle):
    photo, maps = torch.rand(3, 64, 64), _maps(2)
    est = estimate_at(bundle.estimator, photo, 64, 64)
    mixed = blend_estimate(maps, est, 0.5, shares={"height": 1.0, "metallic": 0.0})
    torch.testing.assert_close(mixed.height, est.height)  # the estimate's alone
    assert torch.equal(mixed.metallic, maps.metallic)  # the diffusion's alone
    torch.testing.assert_close(mixed.roughness, (maps.roughness + est.roughness) / 2)  # the blend's share
    half = blend_estimate(maps, est, 0.5)
    torch.testing.assert_close(mixed.normal, half.normal)
    assert mixed.meta["estimate_blend"]["height"] == 1.0 and mixed.meta["estimate_blend"]["basecolor"] == 0.5
    # shares that repeat the blend are the blend; all shares 0 is the capture itself
    same = blend_estimate(maps, est, 0.5, shares={"roughness": 0.5})
    assert torch.equal(same.to_tensor(), half.to_tensor())
    assert blend_estimate(maps, est, 0.0, shares={"height": 0.0}) is maps
    # a share of its own with no blend: only that map moves
    only = blend_estimate(maps, est, 0.0, shares={"height": 1.0})
    torch.testing.assert_close(only.height, est.height)
    assert torch.equal(only.basecolor, maps.basecolor) and torch.equal(only.normal, maps.normal)


def test_estimate_maps_are_read_and_checked():
    from controlmat.diffusion.options import parse_estimate_maps

    assert parse_estimate_maps("height=1,metallic=0") == {"height": 1.0, "metallic": 0.0}
    assert parse_estimate_maps("height:1;metallic:0") == {"height": 1.0, "metallic": 0.0}
    assert parse_estimate_maps("none") == {} and parse_estimate_maps("") == {}
    for bad, message in (("hieght=1", "not a map; give MAP=W with MAP one of basecolor"),
                         ("height=1.5", "between 0 and 1"), ("height", "give MAP=W"), ("height=much", "give MAP=W")):
        with pytest.raises(InputError, match=message):
            parse_estimate_maps(bad)
    with pytest.raises(InputError, match="not a map"):
        SamplingOptions(estimate_maps={"shine": 0.5}).check()


def test_the_inpainted_pixels_stay_the_diffusions_with_a_ramp_around_them():
    hidden = hidden_pixels(64, 64, True, 1 / 16, None)
    assert hidden[:4].all() and hidden[:, -4:].all() and not hidden[4:-4, 4:-4].any()
    w = blend_weight(64, 64, 0.8, hidden, ramp=4)[0]
    assert (w[hidden] == 0).all()
    assert w[32, 32] == pytest.approx(0.8) and w[32, 4] == pytest.approx(0.2) and w[32, 7] == pytest.approx(0.8)
    region = torch.zeros(32, 32, dtype=torch.bool)
    region[10:14, 10:14] = True  # half the size: resampled to the maps
    both = hidden_pixels(64, 64, True, 1 / 16, region)
    assert both[20:28, 20:28].all() and both[:4].all() and not both[32:40, 32:40].any()


def test_a_tileable_capture_blended_keeps_its_border_and_tiles_as_well(bundle):
    photo = torch.rand(3, 64, 64, generator=torch.Generator().manual_seed(1))
    opts = SamplingOptions(size=(64, 64), steps=2, seed=0, tileable=True, guidance=1.0, colour="off")
    plain = capture(photo, bundle, replace(opts, estimate_blend=0.0))[0]
    mixed = capture(photo, bundle, replace(opts, estimate_blend=0.7))[0]
    band = hidden_pixels(64, 64, True, 1 / 16, None)
    for name in ("basecolor", "roughness", "height", "normal"):
        a, b = getattr(plain.maps, name), getattr(mixed.maps, name)
        torch.testing.assert_close(b[:, band], a[:, band])  # what tiles is the diffusion's, to the pixel
        assert (b[:, ~band] - a[:, ~band]).abs().max() > 1e-3  # and inside the estimate is mixed in
    assert mixed.meta["options"]["estimate_blend"] == 0.7
    # no seam added (the score is the border's step over the interior's, and the blend
    # changes the interior's, so it may also fall)
    assert max(mixed.meta["tiling"]["seam"].values()) <= max(plain.meta["tiling"]["seam"].values()) + 0.05


def test_inside_a_mask_the_capture_is_the_diffusions(bundle):
    """Inside a mask the maps are the diffusion's; far from it, at weight 1, the estimate's,
    read from the photo with the region filled from around it."""
    photo = torch.rand(3, 64, 64, generator=torch.Generator().manual_seed(2))
    mask = torch.zeros(64, 64)
    mask[16:40, 20:44] = 1
    opts = SamplingOptions(size=(64, 64), steps=2, seed=0, guidance=1.0, colour="off")
    plain = capture(photo, bundle, opts, mask=mask)[0].maps
    mixed = capture(photo, bundle, replace(opts, estimate_blend=1.0), mask=mask)[0].maps
    inside = mask > 0
    torch.testing.assert_close(mixed.basecolor[:, inside], plain.basecolor[:, inside])
    # the estimate read the photo with the region filled from around it (a hidden highlight
    # would bleed into the estimate around the region)
    est = estimate_maps(bundle.estimator, fill_region(photo, inside, False))
    far = torch.zeros(64, 64, dtype=torch.bool)
    far[50:, 50:] = True
    torch.testing.assert_close(mixed.basecolor[:, far], est.basecolor[:, far], atol=1e-5, rtol=1e-5)


def test_the_estimate_of_a_large_output_is_read_smaller_and_upsampled(bundle):
    photo = torch.rand(3, 40, 80)
    est = estimate_at(bundle.estimator, photo, 2 * MAX_ESTIMATE_PX, MAX_ESTIMATE_PX)
    assert est.shape == (MAX_ESTIMATE_PX, 2 * MAX_ESTIMATE_PX)


def test_the_option_is_checked_and_needs_an_estimator(bundle, tmp_path):
    with pytest.raises(InputError, match="--estimate-blend must be between 0 and 1"):
        SamplingOptions(estimate_blend=1.5).check()
    with pytest.raises(InputError, match="--estimate-blend needs a model with a map estimator"):
        capture(torch.rand(3, 64, 64), build_bundle("tiny", seed=0).eval(),
                SamplingOptions(size=(64, 64), steps=1, estimate_blend=0.5))
    # a bundle's recommendation is the default, and a flag overrides it
    save_bundle(bundle, tmp_path / "m")
    doc = json.loads((tmp_path / "m" / "bundle.json").read_text())
    doc.setdefault("sampling", {})["estimate_blend"] = 0.4
    (tmp_path / "m" / "bundle.json").write_text(json.dumps(doc))
    from controlmat.models.bundle import load_bundle
    from controlmat.pipeline import model_defaults

    b = load_bundle(tmp_path / "m")
    assert model_defaults(SamplingOptions(), b).estimate_blend == 0.4
    assert model_defaults(SamplingOptions(estimate_blend=0.0), b).estimate_blend == 0.0
    assert model_defaults(SamplingOptions(), b, photo=False).estimate_blend == 0.0


def test_a_capture_takes_estimate_maps_from_the_model_or_a_flag(bundle, tmp_path):
    from controlmat.cli.training import parse_sampling
    from controlmat.models.bundle import load_bundle
    from controlmat.pipeline import model_defaults

    photo = torch.rand(3, 64, 64, generator=torch.Generator().manual_seed(4))
    opts = SamplingOptions(size=(64, 64), steps=2, seed=0, guidance=1.0, colour="off", estimate_blend=0.0)
    plain = capture(photo, bundle, replace(opts, estimate_maps={}))[0]
    height = capture(photo, bundle, replace(opts, estimate_maps={"height": 1.0}))[0]
    est = estimate_at(bundle.estimator, photo, 64, 64)
    torch.testing.assert_close(height.maps.height, est.height)
    assert torch.equal(height.maps.basecolor, plain.maps.basecolor)
    assert height.meta["options"]["estimate_maps"] == {"height": 1.0}
    with pytest.raises(InputError, match="--estimate-maps needs a model with a map estimator"):
        capture(photo, build_bundle("tiny", seed=0).eval(), replace(opts, estimate_maps={"height": 1.0}))
    # recommended by the model; a tileable capture takes its tileable recommendation ("none": no map of its own)
    save_bundle(bundle, tmp_path / "m")
    doc = json.loads((tmp_path / "m" / "bundle.json").read_text())
    doc.setdefault("sampling", {}).update(estimate_maps={"height": 1.0},
                                          tileable=parse_sampling("estimate_maps=none"))
    (tmp_path / "m" / "bundle.json").write_text(json.dumps(doc))
    b = load_bundle(tmp_path / "m")
    assert model_defaults(SamplingOptions(), b).estimate_maps == {"height": 1.0}
    assert model_defaults(SamplingOptions(tileable=True), b).estimate_maps == {}
    assert model_defaults(SamplingOptions(), b, photo=False).estimate_maps == {}
    assert model_defaults(SamplingOptions(estimate_maps={"metallic": 0.0}), b).estimate_maps == {"metallic": 0.0}


def test_the_cli_takes_the_flag(tmp_path, bundle):
    import numpy as np
    from PIL import Image

    from controlmat.cli import main

    save_bundle(bundle, tmp_path / "m")
    Image.fromarray(np.random.default_rng(0).integers(0, 256, (64, 64, 3), dtype=np.uint8)).save(tmp_path / "p.png")
    rc = main(["capture", str(tmp_path / "p.png"), "-o", str(tmp_path / "out"), "--model", str(tmp_path / "m"),
               "--size", "64", "--steps", "1", "--estimate-blend", "0.5", "--seed", "0"])
    assert rc == 0
    doc = json.loads(next((tmp_path / "out").glob("*/material.json")).read_text())
    assert json.dumps(doc).count('"estimate_blend": 0.5') >= 1
    assert main(["capture", str(tmp_path / "p.png"), "-o", str(tmp_path / "out2"), "--model", str(tmp_path / "m"),
                 "--estimate-blend", "2"]) == 2
    assert main(["capture", str(tmp_path / "p.png"), "-o", str(tmp_path / "out3"), "--model", str(tmp_path / "m"),
                 "--estimate-maps", "hieght=1"]) == 2
    assert not (tmp_path / "out2").exists() and not (tmp_path / "out3").exists()
    assert main(["capture", str(tmp_path / "p.png"), "-o", str(tmp_path / "out4"), "--model", str(tmp_path / "m"),
                 "--size", "64", "--steps", "1", "--estimate-maps", "height=1,metallic=0", "--seed", "0"]) == 0
    doc = json.loads(next((tmp_path / "out4").glob("*/material.json")).read_text())
    assert doc["options"]["estimate_maps"] == {"height": 1.0, "metallic": 0.0}


def test_the_inpainting_pass_draws_the_hidden_pixels_from_higher_up(bundle, monkeypatch):
    import controlmat.pipeline as pipeline
    from controlmat.diffusion.blend import hidden_latent, two_pass
    from controlmat.pipeline import guess_latent, scales, schedule_of, total_units

    photo = torch.rand(3, 128, 128, generator=torch.Generator().manual_seed(3))
    opts = SamplingOptions(size=(128, 128), steps=10, seed=0, tileable=True, guidance=1.0, colour="off",
                           init="estimator", start=0.2, estimate_blend=0.0, base=128)
    one = capture(photo, bundle, opts)[0].maps.to_tensor()
    # no higher start, no second pass: the same capture to the bit
    for same in (None, 0.2, 0.1):
        assert torch.equal(capture(photo, bundle, replace(opts, inpaint_start=same))[0].maps.to_tensor(), one)
    calls, real = [], pipeline.sample

    def spy(name, denoise, x, schedule, timesteps, **kw):
        out = real(name, denoise, x, schedule, timesteps, **kw)
        calls.append((x.clone(), timesteps, out.clone()))
        return out

    monkeypatch.setattr(pipeline, "sample", spy)
    o = replace(opts, inpaint_start=0.8)
    units = []
    capture(photo, bundle, o, progress=units.append)
    (x1, t1, drawn), (x2, t2, _) = calls
    schedule = schedule_of(bundle)
    assert t1[0] > t2[0] and t1 == schedule.timesteps(10, 0.8) and t2 == schedule.timesteps(10, 0.2)
    guess = guess_latent(bundle, photo, 128, 128, pipeline.model_defaults(o, bundle))
    noise = (x1 - schedule.alpha_bar(t1[0]) ** 0.5 * guess) / (1 - schedule.alpha_bar(t1[0])) ** 0.5
    hidden = hidden_latent(o, None, 16, 16)
    assert hidden[0].all() and not hidden[4:12, 4:12].any()
    start = schedule.add_noise(torch.where(hidden, drawn, guess), noise, t2[0])  # the drawn border, the guess inside
    torch.testing.assert_close(x2, start, atol=1e-4, rtol=1e-4)
    assert sum(units) == total_units(bundle, scales(bundle, (128, 128), o), o)
    assert total_units(bundle, scales(bundle, (128, 128), o), o) > total_units(bundle, scales(bundle, (128, 128), opts), opts)
    # a mask alone asks for it too; a capture that starts from noise never does
    plain = replace(o, tileable=False)
    assert not two_pass(plain, False) and two_pass(plain, True) and not two_pass(replace(o, init="mean"), True)
    with pytest.raises(InputError, match="--inpaint-start"):
        SamplingOptions(inpaint_start=0.0).check()


def test_a_tileable_capture_takes_the_models_tileable_recommendations(bundle, tmp_path):
    from controlmat.cli.training import parse_sampling
    from controlmat.models.bundle import load_bundle
    from controlmat.pipeline import model_defaults

    save_bundle(bundle, tmp_path / "m")
    doc = json.loads((tmp_path / "m" / "bundle.json").read_text())
    doc.setdefault("sampling", {}).update(start=0.2, estimate_blend=0.5, init="estimator",
                                          tileable=parse_sampling("start=0.6,estimate_blend=0"))
    (tmp_path / "m" / "bundle.json").write_text(json.dumps(doc))
    b = load_bundle(tmp_path / "m")
    plain, tiled = model_defaults(SamplingOptions(), b), model_defaults(SamplingOptions(tileable=True), b)
    assert (plain.start, plain.estimate_blend) == (0.2, 0.5)
    assert (tiled.start, tiled.estimate_blend, tiled.init) == (0.6, 0.0, "estimator")
    assert model_defaults(SamplingOptions(tileable=True, start=0.3), b).start == 0.3  # a flag still wins
    for bad, message in (("start", "KEY=VALUE"), ("speed=2", "KEY=VALUE"), ("start=fast", "not a float"),
                         ("refine_steps=0.5", "not a int")):
        with pytest.raises(InputError, match=message):
            parse_sampling(bad)
    assert parse_sampling("refine_steps=16,mend_seams=yes") == {"refine_steps": 16, "mend_seams": True}


def test_the_offset_fill_starts_the_border_from_the_photo_made_to_tile(bundle, tmp_path):
    from controlmat.diffusion.blend import cut_at, photo_cut
    from controlmat.material.seams import seam_score
    from controlmat.material.tiling import offset_fill_maps
    from controlmat.pipeline import _encode, guess_latent, model_defaults

    photo = torch.rand(3, 128, 128, generator=torch.Generator().manual_seed(4))
    opts = model_defaults(SamplingOptions(size=(128, 128), steps=2, seed=0, tileable=True, guidance=1.0, colour="off",
                                          init="estimator", start=0.3, base=128, border_fill="offset"), bundle)
    # the guess is the photo's estimate made to tile, the band included (no hole of means)
    guess = guess_latent(bundle, photo, 128, 128, opts)
    cut = cut_at(photo_cut(photo, opts), 128, 128)
    want = _encode(bundle, offset_fill_maps(estimate_maps(bundle.estimator, photo), cut=cut).to_tensor()[None], opts)
    torch.testing.assert_close(guess, want)
    holed = guess_latent(bundle, photo, 128, 128, replace(opts, border_fill="mean"))
    band = hidden_pixels(16, 16, True, opts.border, None)
    assert not torch.allclose(guess[0][:, band], holed[0][:, band])

    # the estimate is made to tile too, and blended in over the band as well
    plain = capture(photo, bundle, replace(opts, estimate_blend=0.0))[0]
    mixed = capture(photo, bundle, replace(opts, estimate_blend=0.5))[0]
    pix = hidden_pixels(128, 128, True, opts.border, None)
    assert (mixed.maps.basecolor[:, pix] - plain.maps.basecolor[:, pix]).abs().max() > 1e-3
    assert mixed.meta["options"]["border_fill"] == "offset"
    # the estimate tiles, so the blend adds no seam (a capture blended beside a hole did)
    assert seam_score(mixed.maps.height) < seam_score(plain.maps.height) + 0.1
    # a capture that does not tile is not changed by the option
    flat = replace(opts, tileable=False, estimate_blend=0.5)
    torch.testing.assert_close(capture(photo, bundle, flat)[0].maps.to_tensor(),
                               capture(photo, bundle, replace(flat, border_fill="mean"))[0].maps.to_tensor())
    with pytest.raises(InputError, match="--border-fill"):
        SamplingOptions(border_fill="mirror").check()


def test_the_photo_fill_shows_the_model_the_photo_made_to_tile(bundle, monkeypatch):
    from controlmat.diffusion.blend import cut_at, photo_cut
    from controlmat.material.tiling import offset_fill
    from controlmat.pipeline import spatial_condition

    photo = torch.rand(3, 128, 128, generator=torch.Generator().manual_seed(6))
    masked = spatial_condition(photo, 128, 128, True, 1 / 16).materialize()
    o = SamplingOptions(tileable=True, border_fill="photo")
    cut = photo_cut(photo, o)
    filled = spatial_condition(photo, 128, 128, True, 1 / 16, fill_cut=cut).materialize()
    masked, filled = masked[0], filled[0]
    assert masked[3, :8].eq(1).all() and filled[3].eq(0).all()  # the mask channel: the band, then nothing
    want = offset_fill(photo, 1 / 16, cut=cut_at(cut, 128, 128)) * 2 - 1
    torch.testing.assert_close(filled[:3].float(), want, atol=2e-3, rtol=0)  # (float16)
    # a capture asks for it in photo mode only, with the photo's cut
    import controlmat.pipeline as pipeline

    seen, real = [], pipeline.spatial_condition
    monkeypatch.setattr(pipeline, "spatial_condition", lambda *a, **k: seen.append(a[-1]) or real(*a, **k))
    opts = SamplingOptions(size=(128, 128), steps=2, seed=0, tileable=True, guidance=1.0, colour="off",
                           init="estimator", start=0.3, base=128, estimate_blend=0.5)
    capture(photo, bundle, replace(opts, border_fill="offset"))
    capture(photo, bundle, replace(opts, border_fill="photo"))
    assert seen == [None, cut]


def test_the_border_fill_is_a_recommendation_and_a_flag(bundle, tmp_path):
    import numpy as np
    from PIL import Image

    from controlmat.cli import main
    from controlmat.cli.training import parse_sampling
    from controlmat.models.bundle import load_bundle
    from controlmat.pipeline import model_defaults

    save_bundle(bundle, tmp_path / "m")
    doc = json.loads((tmp_path / "m" / "bundle.json").read_text())
    doc.setdefault("sampling", {})["tileable"] = parse_sampling("border_fill=offset")
    (tmp_path / "m" / "bundle.json").write_text(json.dumps(doc))
    b = load_bundle(tmp_path / "m")
    assert model_defaults(SamplingOptions(tileable=True), b).border_fill == "offset"
    assert model_defaults(SamplingOptions(), b).border_fill == "mean"
    Image.fromarray(np.random.default_rng(0).integers(0, 256, (64, 64, 3), dtype=np.uint8)).save(tmp_path / "p.png")
    args = ["capture", str(tmp_path / "p.png"), "--model", str(tmp_path / "m"), "--size", "64", "--steps", "1",
            "--tileable", "--seed", "0"]
    assert main([*args, "-o", str(tmp_path / "out"), "--border-fill", "mean"]) == 0
    doc = json.loads(next((tmp_path / "out").glob("*/material.json")).read_text())
    assert '"border_fill": "mean"' in json.dumps(doc)
    with pytest.raises(SystemExit) as e:  # argparse refuses the choice, before anything loads
        main([*args, "-o", str(tmp_path / "bad"), "--border-fill", "mirror"])
    assert e.value.code == 2 and not (tmp_path / "bad").exists()
    # the border's flags on a capture that does not tile would be ignored: refused, saying why
    flat = [a for a in args if a != "--tileable"]
    for flags in (["--border-fill", "photo"], ["--mend-seams"], ["--border-fill", "mean", "--mend-seams"]):
        assert main([*flat, "-o", str(tmp_path / "flat"), *flags]) == 2
        assert not (tmp_path / "flat").exists()
    assert main([*flat, "-o", str(tmp_path / "flat"), "--no-mend-seams"]) == 0  # asks for nothing to be ignored
    with pytest.raises(SystemExit) as e:  # a generation has no photo to fill its border from
        main(["generate", "--model", str(tmp_path / "m"), "-o", str(tmp_path / "gen"), "--mend-seams"])
    assert e.value.code == 2 and not (tmp_path / "gen").exists()


def test_the_seam_mend_changes_only_the_band_and_makes_the_capture_tile(bundle, tmp_path):
    import numpy as np
    from PIL import Image

    from controlmat.cli import main
    from controlmat.cli.training import parse_sampling
    from controlmat.material.seams import seam_score
    from controlmat.material.tiling import mend_seams
    from controlmat.models.bundle import load_bundle
    from controlmat.pipeline import model_defaults

    photo = torch.rand(3, 128, 128, generator=torch.Generator().manual_seed(7))
    opts = SamplingOptions(size=(128, 128), steps=2, seed=0, tileable=True, guidance=1.0, colour="off",
                           init="estimator", start=0.3, base=128, border_fill="photo", estimate_blend=0.5)
    plain = capture(photo, bundle, replace(opts, mend_seams=False))[0]
    mended = capture(photo, bundle, replace(opts, mend_seams=True))[0]
    # the mend is the last step: the same capture, its band cut in from the maps themselves
    torch.testing.assert_close(mended.maps.to_tensor(), mend_seams(plain.maps).to_tensor(), atol=1e-6, rtol=0)
    inside = (slice(None), slice(8, -8), slice(8, -8))
    torch.testing.assert_close(mended.maps.basecolor[inside], plain.maps.basecolor[inside], atol=0, rtol=0)
    for name in ("basecolor", "normal", "height"):
        assert seam_score(getattr(mended.maps, name)) < 1.1
        assert mended.meta["tiling"]["seam"][name] == round(seam_score(getattr(mended.maps, name)), 3)
    assert mended.meta["options"]["mend_seams"] is True
    # a capture that does not tile is not changed by the option
    flat = replace(opts, tileable=False)
    torch.testing.assert_close(capture(photo, bundle, replace(flat, mend_seams=True))[0].maps.to_tensor(),
                               capture(photo, bundle, flat)[0].maps.to_tensor())
    # a recommendation of the model's tileable sampling, off by default, and a flag
    save_bundle(bundle, tmp_path / "m")
    doc = json.loads((tmp_path / "m" / "bundle.json").read_text())
    doc.setdefault("sampling", {})["tileable"] = parse_sampling("border_fill=photo,mend_seams=true")
    (tmp_path / "m" / "bundle.json").write_text(json.dumps(doc))
    b = load_bundle(tmp_path / "m")
    assert model_defaults(SamplingOptions(tileable=True), b).mend_seams is True
    assert model_defaults(SamplingOptions(), b).mend_seams is False
    assert model_defaults(SamplingOptions(tileable=True), bundle).mend_seams is False
    Image.fromarray(np.random.default_rng(0).integers(0, 256, (64, 64, 3), dtype=np.uint8)).save(tmp_path / "p.png")
    args = ["capture", str(tmp_path / "p.png"), "--model", str(tmp_path / "m"), "--size", "64", "--steps", "1",
            "--tileable", "--seed", "0"]
    assert main([*args, "-o", str(tmp_path / "out"), "--no-mend-seams"]) == 0
    doc = json.loads(next((tmp_path / "out").glob("*/material.json")).read_text())
    assert '"mend_seams": false' in json.dumps(doc)
    with pytest.raises(InputError, match="not a boolean"):
        parse_sampling("mend_seams=maybe")
