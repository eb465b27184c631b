"""bench/studies/relief_signal.py's measurement: the normal error at scaled slopes and the height
correlations, on a procedural material against itself, its half-depth and its inside-out
relief."""

import importlib.util
from pathlib import Path

import pytest
import torch

spec = importlib.util.spec_from_file_location("relief_signal", Path(__file__).parents[2] / "bench" / "studies" / "relief_signal.py")
relief_signal = importlib.util.module_from_spec(spec)
spec.loader.exec_module(relief_signal)


@pytest.fixture(scope="module")
def material():
    from controlmat.data.procedural.recipes import make

    return make("stone_wall", 64, torch.Generator().manual_seed(3))[0]


def test_the_truth_scores_zero_at_its_own_slopes_and_the_flat_normal_at_scale_zero(material):
    from controlmat.eval.metrics import normal_cosine

    photo = material.basecolor
    r = relief_signal.relief_rows(material, material, photo)
    ones = dict(zip(relief_signal.SCALES, r["normal"], strict=True))
    flat = material.apply(lambda t: t, normal_fn=lambda n: torch.cat([torch.zeros_like(n[:2]), torch.ones_like(n[2:])]))
    assert ones[1.0] < 1e-6 and ones[0.0] == pytest.approx(normal_cosine(flat, material), abs=1e-7)
    assert ones[0.5] < ones[0.0] and ones[2.0] > ones[1.0]
    assert r["height_truth"] == pytest.approx(1.0)
    assert r["truth_photo"] == pytest.approx(r["height_photo"])


def test_half_the_relief_is_best_doubled_and_an_inside_out_relief_is_worse_than_none(material):
    from controlmat.data.datasets import flatten_relief, flip_relief
    from controlmat.eval.metrics import correlation

    half = relief_signal.relief_rows(flatten_relief(material, 0.5), material, material.basecolor)["normal"]
    assert min(range(len(half)), key=half.__getitem__) == relief_signal.SCALES.index(2.0)
    inside_out = relief_signal.relief_rows(flip_relief(material), material, material.basecolor)
    assert inside_out["normal"][relief_signal.SCALES.index(1.0)] > inside_out["normal"][0]
    assert inside_out["height_truth"] == pytest.approx(-1.0)
    assert correlation(torch.ones(4, 4), torch.rand(4, 4)) == 0.0
    x = torch.rand(4, 4)
    assert correlation(x, 3 * x + 1) == pytest.approx(1.0) and correlation(x, -x) == pytest.approx(-1.0)
