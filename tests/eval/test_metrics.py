import math

import pytest
import torch

from controlmat.eval.baselines import heuristic, trivial
from controlmat.eval.metrics import (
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
    assert main(["eval", "--materials", str(tmp_path / "nothing"), "--method", "trivial",
                 "-o", str(tmp_path / "r2"), "--quiet"]) == 2
