"""The border-band sharpness (material.seams.band_sharpness): about 1 for a texture, low for
a band inpainted as a blur, which the seam score alone scores as seamless."""

import torch
import torch.nn.functional as F

from controlmat.material.seams import band_sharpness, seam_score


def _noise(seed=0, size=128):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(3, size, size, generator=g)


def _blur_band(x, width):
    """``x`` with its border band of ``width`` pixels replaced by a periodic box blur of it."""
    padded = torch.cat([x[..., -4:], x, x[..., :4]], dim=-1)
    padded = torch.cat([padded[..., -4:, :], padded, padded[..., :4, :]], dim=-2)
    blurred = F.avg_pool2d(padded[None], 9, stride=1)[0]
    band = torch.ones_like(x[:1], dtype=torch.bool)
    band[:, width:-width, width:-width] = False
    return torch.where(band, blurred, x)


def test_a_texture_scores_about_one_and_a_blurred_band_low():
    x = _noise()
    assert 0.95 < band_sharpness(x) < 1.05
    blurred = _blur_band(x, 8)
    assert band_sharpness(blurred) < 0.5
    # the seam score sees no step at the border: it calls the blurred band better than seamless
    assert seam_score(blurred) < seam_score(x) <= 1.1


def test_band_sharpness_edge_cases():
    assert band_sharpness(torch.zeros(1, 64, 64)) == 1.0
    spike = torch.zeros(1, 64, 64)
    spike[0, 0, 0] = 1.0  # detail in the band only
    assert band_sharpness(spike) == float("inf")
    assert band_sharpness(_noise(size=64)[0]) > 0.9  # (H, W) as well as (C, H, W)
    try:
        band_sharpness(torch.zeros(1, 2, 2))
    except ValueError as e:
        assert "no interior" in str(e)
    else:
        raise AssertionError("a 2x2 image has no interior and must be refused")
