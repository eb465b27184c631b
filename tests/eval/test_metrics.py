import math

import numpy as np
import pytest
import torch

from controlmat.baselines import heuristic, trivial
from controlmat.eval.metrics import (
    chroma_kept,
    correlation,
    height_correlation_needed,
    map_rmse,
    mean_ci95,
    normal_cosine,
    patch_seam_score,
    rerender_rmse,
    seam_score,
    ssim,
)
from controlmat.material.maps import MaterialMaps
from controlmat.render.lights import DirectionalLight, FlashLight
from tests.conftest import random_material


def test_map_rmse_hand_computed():
    a = MaterialMaps.from_maps(torch.zeros(3, 2, 2), roughness=torch.zeros(1, 2, 2))
    b = MaterialMaps.from_maps(torch.zeros(3, 2, 2), roughness=torch.tensor([[[0.0, 0.0], [0.0, 0.4]]]))
    r = map_rmse(a, b)
    assert r["roughness"] == pytest.approx(0.2)  # sqrt(0.16 / 4)
    assert r["basecolor"] == 0 and r["normal"] == pytest.approx(0)


def test_height_rmse_uses_normalised_heights():
    h = torch.linspace(0, 1, 16).view(1, 4, 4)
    a = MaterialMaps.from_maps(torch.zeros(3, 4, 4), height=h)
    b = MaterialMaps.from_maps(torch.zeros(3, 4, 4), height=h * 0.5 + 0.2)  # same shape, other range
    assert map_rmse(a, b)["height"] == pytest.approx(0, abs=1e-6)


def test_a_height_beats_the_constant_exactly_when_its_correlation_exceeds_the_one_needed():
    g = torch.Generator().manual_seed(0)
    constant = MaterialMaps.from_maps(torch.zeros(3, 32, 32), height=torch.full((1, 32, 32), 0.3))
    wins = []
    for i in range(40):
        truth = torch.rand(1, 32, 32, generator=g) ** (1 + i % 3)  # skewed: the mean is not 0.5
        noise = torch.rand(1, 32, 32, generator=g)
        w = i / 39
        pred = w * truth + (1 - w) * noise
        a = MaterialMaps.from_maps(torch.zeros(3, 32, 32), height=pred)
        b = MaterialMaps.from_maps(torch.zeros(3, 32, 32), height=truth)
        beats = map_rmse(a, b)["height"] < map_rmse(constant, b)["height"]
        needed = height_correlation_needed(pred, truth)
        assert beats == (correlation(pred, truth) > needed)
        wins.append(beats)
    assert any(wins) and not all(wins)  # both sides of the threshold were tried
    # a stretched height cannot hedge: one with the truth's own mean (0.5) and spread must be
    # correlated at 0.5 to tie the constant, however faint it was before the stretch
    h = torch.rand(1, 64, 64, generator=g)
    assert height_correlation_needed(h, h) == pytest.approx(0.5, abs=0.01)
    assert height_correlation_needed(0.01 * h, h) == pytest.approx(height_correlation_needed(h, h))
    assert height_correlation_needed(torch.ones(1, 4, 4), h) == math.inf


def test_normal_cosine_hand_computed():
    flat = MaterialMaps.from_maps(torch.zeros(3, 1, 2))
    tilted = MaterialMaps.from_maps(torch.zeros(3, 1, 2), normal=torch.tensor([[[0.6, 0.0]], [[0.0, 0.0]]]))
    # pixel 0: cos = 0.8 -> 0.2; pixel 1: 0 -> mean 0.1
    assert normal_cosine(tilted, flat) == pytest.approx(0.1, abs=1e-6)


def test_ci95():
    mean, ci = mean_ci95([1.0, 2.0, 3.0, 4.0])
    assert mean == 2.5 and ci == pytest.approx(3.182 * math.sqrt(5 / 3) / 2, rel=1e-4)


def test_ssim_identities():
    x = torch.rand(3, 32, 32, generator=torch.Generator().manual_seed(0))
    assert ssim(x, x) == pytest.approx(1.0)
    assert ssim(x, 1 - x) < 0
    # a constant offset c on constant images: (2 mu (mu + c) + C1) / (mu² + (mu + c)² + C1)
    a, b = torch.full((1, 16, 16), 0.3), torch.full((1, 16, 16), 0.5)
    c1 = 0.01**2
    assert ssim(a, b) == pytest.approx((2 * 0.3 * 0.5 + c1) / (0.09 + 0.25 + c1), rel=1e-6)


def test_seam_scores():
    g = torch.Generator().manual_seed(0)
    x = torch.rand(1, 64, 64, generator=g)
    assert 0.8 < seam_score(x) < 1.2
    ramp = torch.linspace(0, 1, 64).view(1, 1, 64).expand(1, 64, 64)
    assert seam_score(ramp) > 10
    blocks = torch.rand(1, 4, 4, generator=g).repeat_interleave(16, 1).repeat_interleave(16, 2)
    assert patch_seam_score(blocks + 0.01 * x, 16) > 10
    assert patch_seam_score(x, 16) == pytest.approx(1.0, abs=0.2)


def test_rerender_rmse_zero_for_identical_and_positive_otherwise():
    m = random_material(size=(16, 16))
    lights = [[FlashLight()], [DirectionalLight((1, 0, 1))]]
    r = rerender_rmse(m, m, lights)
    assert r["mean"] == 0 and len(r["per_light"]) == 2
    other = random_material(size=(16, 16), seed=3)
    assert rerender_rmse(other, m, lights)["mean"] > 0


def test_baselines():
    photo = torch.rand(3, 48, 40, generator=torch.Generator().manual_seed(1))
    t = trivial(photo)
    assert torch.equal(t.basecolor, photo) and float(t.roughness.mean()) == 0.5 and float(t.metallic.max()) == 0
    assert torch.equal(t.normal[2], torch.ones(48, 40))
    # a flash photo of a uniform grey surface: the heuristic removes the hotspot
    yy, xx = torch.meshgrid(torch.linspace(-1, 1, 64), torch.linspace(-1, 1, 64), indexing="ij")
    hotspot = (0.3 + 0.6 * torch.exp(-(xx**2 + yy**2) / 0.2)).expand(3, -1, -1).contiguous()
    h = heuristic(hotspot)
    assert float(h.basecolor.std()) < 0.5 * float(hotspot.std())
    assert h.shape == (64, 64) and float(h.metallic.max()) == 0


def test_eval_cli_writes_report_and_figures(tmp_path):
    import json

    from controlmat.cli import main
    from controlmat.material.io import write_material

    for k in range(2):
        write_material(random_material(size=(40, 40), seed=k), tmp_path / "mats" / f"m{k}")
    assert main(["eval", "--materials", str(tmp_path / "mats"), "--method", "trivial", "--size", "32",
                 "-o", str(tmp_path / "rep"), "--quiet"]) == 0
    doc = json.loads((tmp_path / "rep" / "metrics.json").read_text())
    assert set(doc["materials"]) == {"m0", "m1"} and len(doc["lights"]) == 4
    assert {"renderings", "basecolor", "normal", "height", "roughness", "metallic"} <= set(doc["mean"])
    text = (tmp_path / "rep" / "report.md").read_text()
    assert "Table 1" in text and "**mean**" in text and "paper" in text
    assert (tmp_path / "rep" / "figures" / "m0.png").exists()
    assert doc["self_occlusion"] is True and "the relief shadowing itself" in text
    # the trivial height is constant: no correlation, none that could make it better
    assert all(v["height_corr"] == 0 and v["height_corr_needed"] is None for v in doc["materials"].values())
    assert "Height: constant on every material" in text
    assert main(["eval", "--materials", str(tmp_path / "mats"), "--method", "trivial", "--size", "32",
                 "-o", str(tmp_path / "plain"), "--quiet", "--no-self-occlusion"]) == 0
    assert json.loads((tmp_path / "plain" / "metrics.json").read_text())["self_occlusion"] is False
    assert "--no-self-occlusion" in (tmp_path / "plain" / "report.md").read_text()
    assert doc["input_fov"] is None and "orthographic" in text
    assert main(["eval", "--materials", str(tmp_path / "mats"), "--method", "trivial", "--size", "32",
                 "-o", str(tmp_path / "fov"), "--quiet", "--input-fov", "40"]) == 0
    assert json.loads((tmp_path / "fov" / "metrics.json").read_text())["input_fov"] == 40.0
    assert "perspective camera of 40 degrees" in (tmp_path / "fov" / "report.md").read_text()
    assert main(["eval", "--materials", str(tmp_path / "mats"), "--method", "trivial", "--size", "32",
                 "-o", str(tmp_path / "badfov"), "--quiet", "--input-fov", "180"]) == 2
    assert not (tmp_path / "badfov").exists()
    assert main(["eval", "--materials", str(tmp_path / "nothing"), "--method", "trivial",
                 "-o", str(tmp_path / "r2"), "--quiet"]) == 2


def test_eval_only_the_listed_materials(tmp_path):
    """--only-file LIST scores the materials the list names (a bare name found beside the
    materials, as val.txt), and a name with no folder is refused before anything is written."""
    import json

    from controlmat.cli import main
    from controlmat.material.io import write_material

    for k in range(3):
        write_material(random_material(size=(40, 40), seed=k), tmp_path / "mats" / f"m{k}")
    (tmp_path / "mats" / "val.txt").write_text("# validation\nm2\nm0\n")
    assert main(["eval", "--materials", str(tmp_path / "mats"), "--method", "trivial", "--size", "32",
                 "--only-file", "val.txt", "-o", str(tmp_path / "rep"), "--quiet"]) == 0
    assert sorted(json.loads((tmp_path / "rep" / "metrics.json").read_text())["materials"]) == ["m0", "m2"]
    (tmp_path / "bad.txt").write_text("m1\nm9\n")
    assert main(["eval", "--materials", str(tmp_path / "mats"), "--method", "trivial,heuristic", "--size", "32",
                 "--only-file", str(tmp_path / "bad.txt"), "-o", str(tmp_path / "bad"), "--quiet"]) == 2
    assert not (tmp_path / "bad").exists()


def test_the_evaluation_photo_shows_the_reliefs_own_shadows():
    from controlmat.eval.report import eval_lights, input_photo
    from tests.render.test_occlusion import pits

    m = pits()
    light = eval_lights()[0]
    occluded, plain = input_photo(m, light), input_photo(m, light, self_occlusion=False)
    c = m.shape[0] // 2
    assert float(occluded[:, c, c].mean()) < float(plain[:, c, c].mean()) - 0.02  # the pit's floor is shaded
    assert float((occluded - plain)[:, 0, 0].abs().max()) < 0.02  # the open plane is not


def test_the_perspective_evaluation_photo_shows_a_flat_materials_roughness():
    # orthographically a flat material's roughness recolours the photo uniformly; in
    # perspective the environment's reflection moves across it (bench/studies/roughness_signal.py)
    from controlmat.eval.report import eval_lights, input_photo

    light = eval_lights()[0]

    def photos(fov):
        return [input_photo(MaterialMaps.from_maps(torch.full((3, 32, 32), 0.5), roughness=torch.full((1, 32, 32), r),
                                                   metallic=torch.ones(1, 32, 32)), light, fov=fov) for r in (0.2, 0.8)]

    for photo in photos(None):
        assert float(photo.std(dim=(-2, -1)).max()) < 1e-4  # one colour at every pixel
    smooth, rough = photos(40.0)
    assert float((smooth - rough).std(dim=(-2, -1)).max()) > 0.01  # no uniform recolouring turns one into the other


def test_eval_reads_a_depth_map_the_right_way_up(tmp_path):
    # A set that ships a depth map (dark = high) as its height (godot_rock): every method
    # would be scored against an upside-down truth. The normals decide, and the report says so.
    import json
    from dataclasses import replace

    from controlmat.cli import main
    from controlmat.eval.report import load_target
    from controlmat.material.io import write_material

    m = random_material(size=(40, 40), seed=3, opacity=False)
    write_material(m, tmp_path / "mats" / "right")
    write_material(replace(m, height=1 - m.height), tmp_path / "mats" / "depth")
    right, depth = load_target(tmp_path / "mats" / "right", 40), load_target(tmp_path / "mats" / "depth", 40)
    assert "eval_notes" not in right.meta
    torch.testing.assert_close(depth.height, right.height, atol=2 / 65535, rtol=0)
    assert "depth map" in depth.meta["eval_notes"][0]
    assert main(["eval", "--materials", str(tmp_path / "mats"), "--method", "trivial", "--size", "32",
                 "-o", str(tmp_path / "rep"), "--quiet"]) == 0
    doc = json.loads((tmp_path / "rep" / "metrics.json").read_text())
    assert list(doc["notes"]) == ["depth"]
    assert "depth map" in (tmp_path / "rep" / "report.md").read_text()


def test_eval_compares_several_methods_side_by_side(tmp_path):
    import json

    from controlmat.cli import main
    from controlmat.material.images import read_image
    from controlmat.material.io import write_material

    for k in range(2):
        write_material(random_material(size=(40, 40), seed=k), tmp_path / "mats" / f"m{k}")
    assert main(["eval", "--materials", str(tmp_path / "mats"), "--method", "trivial,heuristic", "--size", "32",
                 "-o", str(tmp_path / "cmp"), "--quiet"]) == 0
    doc = json.loads((tmp_path / "cmp" / "comparison.json").read_text())
    assert set(doc) == {"trivial", "heuristic"}
    assert doc["trivial"]["flip_renderings"] > 0
    table = (tmp_path / "cmp" / "comparison.md").read_text()
    assert "| trivial |" in table and "| heuristic |" in table
    sheet = read_image(tmp_path / "cmp" / "side_by_side" / "m0.png").pixels
    assert sheet.shape[0] == 3 * 32  # ground truth + two methods
    single = read_image(tmp_path / "cmp" / "heuristic" / "figures" / "m0.png").pixels
    assert np.allclose(sheet[64:], single[32:], atol=1 / 255)
    heur = json.loads((tmp_path / "cmp" / "heuristic" / "metrics.json").read_text())["materials"]
    above = sum(v["height_corr"] > v["height_corr_needed"] for v in heur.values())
    assert f"the constant 0.5 on {above} of 2 materials" in (tmp_path / "cmp" / "heuristic" / "report.md").read_text()


def test_flip_identities():
    from controlmat.eval.metrics import flip

    g = torch.Generator().manual_seed(0)
    a = torch.rand(3, 32, 32, generator=g)
    assert flip(a, a) == pytest.approx(0.0, abs=1e-6)
    b = (a + 0.2 * torch.rand(3, 32, 32, generator=g)).clamp(0, 1)
    c = (a + 0.5 * torch.rand(3, 32, 32, generator=g)).clamp(0, 1)
    assert 0 < flip(b, a) < flip(c, a) <= 1


def test_lpips_with_random_weights(tmp_path):
    from safetensors.torch import save_file

    from controlmat.errors import InputError
    from controlmat.eval.lpips import ALEXNET, LPIPS, TORCHVISION_INDEX

    torch.manual_seed(0)
    state = {}
    for j, (i, o, k, _s, _p) in enumerate(ALEXNET):
        state[f"features.{TORCHVISION_INDEX[j]}.weight"] = torch.randn(o, i, k, k) * 0.05
        state[f"features.{TORCHVISION_INDEX[j]}.bias"] = torch.zeros(o)
        state[f"lin{j}.model.1.weight"] = torch.rand(1, o, 1, 1)  # the lpips package's key layout
    save_file(state, str(tmp_path / "lpips.safetensors"))
    net = LPIPS.from_file(tmp_path / "lpips.safetensors")
    g = torch.Generator().manual_seed(1)
    a, b = torch.rand(2, 3, 64, 64, generator=g), torch.rand(2, 3, 64, 64, generator=g)
    assert torch.allclose(net(a, a), torch.zeros(2), atol=1e-6)
    assert torch.allclose(net(a, b), net(b, a), atol=1e-6)
    assert (net(a, b) > 0).all()
    near = (a + 0.02 * torch.randn(a.shape, generator=g)).clamp(0, 1)
    assert (net(a, near) < net(a, b)).all()
    save_file({"x": torch.zeros(1)}, str(tmp_path / "bad.safetensors"))
    with pytest.raises(InputError, match="not LPIPS"):
        LPIPS.from_file(tmp_path / "bad.safetensors")
    with pytest.raises(InputError, match="safetensors"):
        LPIPS.from_file(tmp_path / "lpips.pth")


def test_low_frequency_share():
    from controlmat.eval.metrics import low_frequency_share

    yy, xx = torch.meshgrid(torch.arange(64.0), torch.arange(64.0), indexing="ij")
    slow = torch.stack([torch.sin(2 * math.pi * xx / 64), torch.cos(2 * math.pi * yy / 32), torch.ones_like(xx)])
    fast = torch.stack([torch.sin(2 * math.pi * xx / 4), torch.cos(2 * math.pi * yy / 4), torch.ones_like(xx)])
    assert low_frequency_share(slow) > 0.99
    assert low_frequency_share(fast) < 0.01
    mixed = 0.5 * (slow + fast)
    assert 0.3 < low_frequency_share(mixed) < 0.7


def test_block_aligned_seam_score_sees_through_a_decoder_grid():
    """A periodic image with a step at every 8-pixel block boundary (as an f = 8 decoder
    draws) scores > 1 plainly, 1 against the other block boundaries; a real seam on top
    scores high either way."""
    g = torch.Generator().manual_seed(0)
    blocks = torch.rand(1, 8, 8, generator=g).repeat_interleave(8, -1).repeat_interleave(8, -2)  # 64 x 64
    smooth = 0.01 * torch.rand(1, 64, 64, generator=g)
    x = blocks * 0.1 + smooth  # periodic: the blocks tile
    assert seam_score(x) > 1.5
    assert seam_score(x, period=8) == pytest.approx(1.0, abs=0.25)
    seamed = x.clone()
    seamed[..., :, :4] += 0.3  # a step between the last column and the first
    assert seam_score(seamed, period=8) > 2.0
    with pytest.raises(ValueError, match="no interior lines"):
        seam_score(torch.rand(1, 6, 6), period=8)


def test_chroma_kept_identities():
    g = torch.Generator().manual_seed(0)
    targets = [torch.rand(3, 8, 8, generator=g) * torch.rand(3, 1, 1, generator=g) for _ in range(5)]
    assert chroma_kept(targets, targets) == pytest.approx(1.0)
    grey = [t.mean(0, keepdim=True).expand(3, -1, -1) for t in targets]
    assert chroma_kept(grey, targets) == pytest.approx(0.0, abs=1e-9)
    half = [(t + g_) / 2 for t, g_ in zip(targets, grey, strict=True)]  # half-way to grey
    assert chroma_kept(half, targets) == pytest.approx(0.5)
    # brightness alone does not count as chroma
    assert chroma_kept([t + 0.2 for t in targets], targets) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="grey"):
        chroma_kept(targets, grey)


def test_eval_colour_variants_of_a_model_share_its_captures(tmp_path, monkeypatch):
    import json

    import controlmat.pipeline as pipeline
    from controlmat.cli import main
    from controlmat.material.io import write_material
    from controlmat.models.bundle import build_bundle, save_bundle

    for k in range(2):
        write_material(random_material(size=(72, 72), seed=k), tmp_path / "mats" / f"m{k}")
    model = tmp_path / "tiny"
    save_bundle(build_bundle("tiny", seed=0), model)
    calls = []
    real = pipeline.capture
    monkeypatch.setattr(pipeline, "capture", lambda *a, **kw: calls.append(1) or real(*a, **kw))
    methods = f"{model}@off,{model}@mean,{model}@local"
    assert main(["eval", "--materials", str(tmp_path / "mats"), "--method", methods, "--size", "64",
                 "--steps", "2", "-o", str(tmp_path / "cmp"), "--quiet"]) == 0
    assert len(calls) == 2  # one capture per material, for three variants
    doc = json.loads((tmp_path / "cmp" / "comparison.json").read_text())
    assert set(doc) == {"tiny_off", "tiny_mean", "tiny_local"}
    assert doc["tiny_off"]["normal"] == doc["tiny_mean"]["normal"]  # only the basecolor differs
    assert doc["tiny_off"]["basecolor"] != doc["tiny_mean"]["basecolor"]
    assert main(["eval", "--materials", str(tmp_path / "mats"), "--method", f"{model}@warm", "--size", "64",
                 "-o", str(tmp_path / "bad"), "--quiet"]) == 2


def test_ratio_ci95_is_a_paired_bootstrap_of_the_ratio_of_means():
    from controlmat.eval.metrics import ratio_ci95, ratio_verdict

    base = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6]
    same = ratio_ci95(base, base)
    assert same == {"ratio": 1.0, "lo": 1.0, "hi": 1.0, "wins": 0, "n": 6}
    assert ratio_verdict(same) == "no different"
    half = ratio_ci95([v / 2 for v in base], base)
    assert half["ratio"] == pytest.approx(0.5) and half["lo"] == pytest.approx(0.5) and half["hi"] == pytest.approx(0.5)
    assert half["wins"] == 6 and ratio_verdict(half) == "better"
    assert ratio_verdict(ratio_ci95([v * 1.2 for v in base], base)) == "worse"
    # five small wins and one large loss: the mean is the baseline's, and one material decides it
    mixed = [v * 0.9 for v in base[:5]] + [base[5] + 0.15]
    r = ratio_ci95(mixed, base)
    assert r["ratio"] == pytest.approx(sum(mixed) / sum(base)) and r["wins"] == 5
    assert r["lo"] < 1 < r["hi"] and ratio_verdict(r) == "no different"
    assert ratio_ci95(mixed, base) == r  # seeded: a report is reproducible
    assert ratio_ci95(mixed, base, seed=1) != r
    assert ratio_ci95([0.1, 0.2], [0.0, 0.0]) is None and ratio_verdict(None) == "no ratio"
    with pytest.raises(ValueError, match="paired"):
        ratio_ci95([0.1], [0.1, 0.2])


def test_a_comparison_with_a_baseline_gives_each_methods_ratios(tmp_path):
    import json

    from controlmat.cli import main
    from controlmat.eval.report import RATIO_KEYS, baseline_ratios
    from controlmat.material.io import write_material
    from controlmat.models.bundle import build_bundle, save_bundle
    from controlmat.models.estimator import EstimatorConfig
    from controlmat.models.presets import PRESETS

    for k in range(3):
        write_material(random_material(size=(40, 40), seed=k), tmp_path / "mats" / f"m{k}")
    save_bundle(build_bundle("tiny", seed=0, estimator=EstimatorConfig.for_preset(PRESETS["tiny"])).eval(),
                tmp_path / "net")
    method = f"estimator:{tmp_path / 'net'}"
    assert main(["eval", "--materials", str(tmp_path / "mats"), "--method", f"{method},trivial,heuristic",
                 "--size", "32", "-o", str(tmp_path / "cmp"), "--quiet"]) == 0
    ratios = json.loads((tmp_path / "cmp" / "ratios.json").read_text())
    assert set(ratios) == {"estimator-net"} and set(ratios["estimator-net"]) == {"trivial", "heuristic"}
    per = {n: json.loads((tmp_path / "cmp" / n / "metrics.json").read_text())
           for n in ("estimator-net", "trivial", "heuristic")}
    for base in ("trivial", "heuristic"):
        cell = ratios["estimator-net"][base]["roughness"]
        mine = [per["estimator-net"]["materials"][f"m{k}"]["roughness"] for k in range(3)]
        theirs = [per[base]["materials"][f"m{k}"]["roughness"] for k in range(3)]
        assert cell["ratio"] == pytest.approx(sum(mine) / sum(theirs))
        assert cell["wins"] == sum(a < b - 1e-9 for a, b in zip(mine, theirs, strict=True)) and cell["n"] == 3
    assert ratios == json.loads(json.dumps(baseline_ratios(per)))
    table = (tmp_path / "cmp" / "comparison.md").read_text()
    assert "## Against the baselines" in table
    assert "| estimator-net | trivial |" in table and "| estimator-net | heuristic |" in table
    assert "- `estimator-net` against trivial:" in table and len(RATIO_KEYS) == 6
    # baselines alone: nothing to compare with them, no section
    assert main(["eval", "--materials", str(tmp_path / "mats"), "--method", "trivial,heuristic", "--size", "32",
                 "-o", str(tmp_path / "base"), "--quiet"]) == 0
    assert not (tmp_path / "base" / "ratios.json").exists()
    assert "Against the baselines" not in (tmp_path / "base" / "comparison.md").read_text()


def test_eval_over_several_seeds_scores_each_material_by_the_mean_of_its_draws(tmp_path):
    """Equivalence: --seed 0 --seeds 2 gives each material the mean of the --seed 0 and
    --seed 1 evaluations' scores; the baselines, which have no seed, are evaluated once."""
    import json

    from controlmat.cli import main
    from controlmat.eval.report import RATIO_KEYS
    from controlmat.material.io import write_material
    from controlmat.models.bundle import build_bundle, save_bundle

    for k in range(2):
        write_material(random_material(size=(72, 72), seed=k), tmp_path / "mats" / f"m{k}")
    model = tmp_path / "tiny"
    save_bundle(build_bundle("tiny", seed=0), model)
    common = ["eval", "--materials", str(tmp_path / "mats"), "--size", "64", "--steps", "2", "--quiet"]
    for s in (0, 1):
        assert main([*common, "--method", str(model), "--seed", str(s), "-o", str(tmp_path / f"s{s}")]) == 0
    assert main([*common, "--method", f"{model},trivial", "--seeds", "2", "-o", str(tmp_path / "both")]) == 0
    one = [json.loads((tmp_path / f"s{s}" / "metrics.json").read_text()) for s in (0, 1)]
    both = json.loads((tmp_path / "both" / "tiny" / "metrics.json").read_text())
    assert both["seeds"] == [0, 1] and one[0]["seeds"] == [0] and "mean_per_seed" not in one[0]
    for name in ("m0", "m1"):
        draws = [r["materials"][name] for r in one]
        assert draws[0]["roughness"] != draws[1]["roughness"]  # two different captures
        for key in (*RATIO_KEYS, "ssim_renderings", "height_corr"):
            assert both["materials"][name][key] == pytest.approx((draws[0][key] + draws[1][key]) / 2)
        assert both["materials"][name]["per_seed"] == [{k: d[k] for k in RATIO_KEYS} for d in draws]
    assert both["mean_per_seed"][1]["roughness"] == pytest.approx(one[1]["mean"]["roughness"])
    trivial = json.loads((tmp_path / "both" / "trivial" / "metrics.json").read_text())
    assert trivial["seeds"] is None and "per_seed" not in trivial["materials"]["m0"]
    assert "draws per photo, seeds 0-1" in (tmp_path / "both" / "tiny" / "report.md").read_text()
    assert "## Over the seeds" in (tmp_path / "both" / "comparison.md").read_text()
    assert "one draw per photo, seed 1" in (tmp_path / "s1" / "report.md").read_text()
    assert main([*common, "--method", str(model), "--seeds", "0", "-o", str(tmp_path / "bad")]) == 2
    assert not (tmp_path / "bad").exists()
