"""The optional colour anchoring of a capture's basecolor to its photo (material.colour)."""

import pytest
import torch

from controlmat.errors import InputError
from controlmat.eval.metrics import seam_score
from controlmat.material.colour import colour_gain, match_photo_colour
from controlmat.material.maps import srgb_to_linear


def field(h, w, seed, lo=0.15, hi=0.85):
    g = torch.Generator().manual_seed(seed)
    small = lo + (hi - lo) * torch.rand(3, 4, 4, generator=g)
    return torch.nn.functional.interpolate(small[None], size=(h, w), mode="bilinear", align_corners=False)[0]


def chroma(x):
    m = srgb_to_linear(x).mean((1, 2))
    return m / m.mean()


def test_off_is_the_identity_and_bad_modes_are_refused():
    bc, ph = field(32, 32, 0), field(32, 32, 1)
    assert match_photo_colour(bc, ph, "off") is bc
    with pytest.raises(InputError, match="colour mode"):
        match_photo_colour(bc, ph, "auto")
    with pytest.raises(InputError, match=r"\(3, H, W\)"):
        match_photo_colour(bc, ph[:1], "mean")


def test_mean_gives_the_photos_colour_and_keeps_the_estimates_brightness_and_texture():
    bc = 0.3 + 0.3 * field(48, 48, 0, 0.3, 0.7)  # a brownish estimate, well inside [0, 1]
    bc = bc * torch.tensor([1.2, 0.9, 0.7]).view(3, 1, 1)
    ph = field(64, 64, 2, 0.2, 0.5) * torch.tensor([0.6, 1.1, 0.4]).view(3, 1, 1)  # a green photo, another size
    out = match_photo_colour(bc, ph, "mean")
    assert torch.allclose(chroma(out), chroma(ph), atol=2e-3)
    lin, lin_out = srgb_to_linear(bc), srgb_to_linear(out)
    assert torch.allclose(lin_out.mean(), lin.mean(), rtol=0.02)  # brightness: the estimate's
    gain = lin_out / lin  # one gain per channel: the texture is the estimate's
    assert torch.allclose(gain, gain.mean((1, 2), keepdim=True).expand_as(gain), atol=1e-4)
    # a grey photo takes a tint away
    grey = field(32, 32, 3).mean(0, keepdim=True).expand(3, -1, -1)
    assert torch.allclose(chroma(match_photo_colour(bc, grey, "mean")), torch.ones(3), atol=2e-3)


def test_local_follows_colour_regions_and_stays_tileable():
    h = w = 64
    ph = torch.empty(3, h, w)
    ph[:, :, : w // 2] = torch.tensor([0.6, 0.2, 0.2]).view(3, 1, 1)  # red left, blue right
    ph[:, :, w // 2 :] = torch.tensor([0.2, 0.2, 0.6]).view(3, 1, 1)
    bc = torch.full((3, h, w), 0.4)
    out = match_photo_colour(bc, ph, "local", grid=8)
    assert out[0, :, :8].mean() > out[2, :, :8].mean() + 0.1  # red where the photo is red
    assert out[2, :, -8:].mean() > out[0, :, -8:].mean() + 0.1
    # a uniform photo: the local field is the mean gain everywhere
    flat = torch.tensor([0.5, 0.4, 0.2]).view(3, 1, 1).expand(3, h, w)
    assert torch.allclose(colour_gain(bc, flat, "local"), colour_gain(bc, flat, "mean").expand(3, h, w), atol=1e-5)
    # periodic: a tileable estimate stays tileable however the photo's colour varies
    x = torch.linspace(0, 2 * torch.pi, w + 1)[:-1]
    tileable = (0.5 + 0.2 * torch.sin(x)).view(1, 1, w).expand(3, h, w).contiguous()
    ramp = torch.linspace(0.1, 0.9, w).view(1, 1, w).expand(3, h, w) * torch.tensor([1.0, 0.5, 0.2]).view(3, 1, 1)
    for periodic in (True, False):
        g = colour_gain(tileable, ramp, "local", tileable=periodic)
        wrap = (g[..., 0] - g[..., -1]).abs().max()
        inner = (g[..., 1:] - g[..., :-1]).abs().max()
        assert (wrap <= inner * 1.01) if periodic else (wrap > 4 * inner)
    assert seam_score(match_photo_colour(tileable, ramp, "local", tileable=True)) < 2  # no step at the wrap


def texture(h, w, seed):
    """A fine random texture in [0.2, 1] (its own layout below any cell)."""
    return 0.2 + 0.8 * torch.rand(3, h, w, generator=torch.Generator().manual_seed(seed))


def test_detail_takes_the_photos_layout_at_the_estimates_colour():
    h = w = 64
    estimate = torch.tensor([0.5, 0.5, 0.3]).view(3, 1, 1).expand(3, h, w).contiguous()  # smooth: levels only
    tex = texture(h, w, 0).mean(0, keepdim=True).expand(3, -1, -1)
    photo = tex * torch.tensor([0.6, 0.7, 0.9]).view(3, 1, 1)  # the photo's texture, under a blue cast (gains within max_gain)
    out = match_photo_colour(estimate, photo, "detail", grid=1)
    lo, lp, le = srgb_to_linear(out), srgb_to_linear(photo), srgb_to_linear(estimate)
    ratio = lo / lp  # one gain per channel: every pixel's layout is the photo's
    assert torch.allclose(ratio, ratio[:, :1, :1].expand_as(ratio), rtol=1e-3)
    assert torch.allclose(lo.mean((1, 2)), le.mean((1, 2)), rtol=1e-3)  # the estimate's colour, not the photo's
    # finer cells: the estimate's levels per region, the photo's layout within them
    half = estimate.clone()
    half[:, :, w // 2 :] *= 0.5
    out = srgb_to_linear(match_photo_colour(half, photo, "detail", grid=8))
    assert out[:, :, : w // 4].mean() > 1.7 * out[:, :, -w // 4 :].mean()
    corr = torch.corrcoef(torch.stack([out[1, :, :8].flatten(), lp[1, :, :8].flatten()]))[0, 1]
    assert corr > 0.99


def test_photo_keeps_the_photos_colour_at_the_estimates_brightness():
    h = w = 48
    estimate = field(h, w, 4, 0.3, 0.5)
    photo = texture(h, w, 1) * torch.tensor([0.9, 0.6, 0.3]).view(3, 1, 1)
    out = match_photo_colour(estimate, photo, "photo", grid=1)
    lo, lp, le = srgb_to_linear(out), srgb_to_linear(photo), srgb_to_linear(estimate)
    ratio = lo / lp  # one gain for all three channels and every pixel: the photo's chromaticity
    assert torch.allclose(ratio, ratio[:1, :1, :1].expand_as(ratio), rtol=1e-3)
    assert torch.allclose(lo.mean(), le.mean(), rtol=1e-3)  # brightness: the estimate's
    # a photo of another size is resampled to the estimate's
    assert match_photo_colour(estimate, photo[:, ::2, ::2], "photo").shape == estimate.shape


def test_the_photo_pixel_modes_refuse_a_tileable_material():
    bc, ph = field(32, 32, 0), field(32, 32, 1)
    for mode in ("detail", "photo"):
        with pytest.raises(InputError, match="do not tile"):
            match_photo_colour(bc, ph, mode, tileable=True)


def test_the_cli_offers_every_colour_mode():
    from controlmat.cli import COLOUR_CHOICES
    from controlmat.material.colour import COLOUR_MODES

    assert COLOUR_CHOICES == COLOUR_MODES  # the CLI spells them out so that --help needs no torch
