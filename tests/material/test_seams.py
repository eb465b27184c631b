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
    busy_band = _noise(size=64)[:1]
    busy_band[:, 4:-4, 4:-4] = 0.0  # detail in the band only
    assert band_sharpness(busy_band) > 10  # (the inside's tiles along the band see its edge)
    spike = torch.zeros(1, 64, 64)
    spike[0, 0, 0] = 1.0  # one pixel is no band's detail: the median tile of each is empty
    assert band_sharpness(spike) == 1.0
    assert band_sharpness(_noise(size=64)[0]) > 0.9  # (H, W) as well as (C, H, W)
    try:
        band_sharpness(torch.zeros(1, 2, 2))
    except ValueError as e:
        assert "no interior" in str(e)
    else:
        raise AssertionError("a 2x2 image has no interior and must be refused")


def test_an_object_inside_a_plain_ground_is_not_the_grounds_detail():
    # a faint ground with a sharp-edged object in the middle (a sign on a plate): the band is
    # as sharp as the ground, and the object's edges must not make it read as blurred
    ground = 0.5 + 0.02 * (_noise(1, 256)[:1] - 0.5)
    sign = ground.clone()
    sign[:, 96:160, 96:160] = 0.9  # 8% of the inside
    sign[:, 100:156:6, 100:156] = 0.1  # its lettering
    assert 0.9 < band_sharpness(sign) < 1.1
    assert 0.9 < band_sharpness(ground) < 1.1
    mean_ratio = float(_mean_abs_laplacian(sign, band=True) / _mean_abs_laplacian(sign, band=False))
    assert mean_ratio < 0.8  # the means' ratio (the statistic before) called the band blurred
    # and a band blurred all along still reads as blurred beside the object
    assert band_sharpness(_blur_band(sign, 16)) < 0.5


def _mean_abs_laplacian(x, band, width=16):
    from controlmat.material.seams import abs_laplacian
    lap = abs_laplacian(x[0].double())
    mask = torch.ones_like(lap, dtype=torch.bool)
    mask[width:-width, width:-width] = False
    return lap[mask if band else ~mask].mean()
