"""Evening a photo's broad lighting (material.lighting): a texture lit by a falloff comes back
to the texture at its mean brightness, an evenly lit one is left nearly as it was, and
``auto`` tells the two apart."""

from __future__ import annotations

import pytest
import torch

from controlmat.material.lighting import (
    AUTO_UNEVENNESS,
    even_light,
    even_lighting,
    light_unevenness,
)
from controlmat.material.maps import linear_to_srgb, srgb_to_linear


def _texture(seed: int = 0, h: int = 192, w: int = 256) -> torch.Tensor:
    """A linear-light texture of fine grain and small blobs, even on the large scale."""
    g = torch.Generator().manual_seed(seed)
    coarse = torch.rand(1, 3, h // 8, w // 8, generator=g)
    blobs = torch.nn.functional.interpolate(coarse, size=(h, w), mode="bilinear", align_corners=False)[0]
    return 0.08 + 0.1 * blobs + 0.05 * torch.rand(3, h, w, generator=g)


def _flash(h: int = 192, w: int = 256, peak: float = 3.0) -> torch.Tensor:
    """(1, H, W) a flash's light on a flat material: bright in the middle, falling off to a
    sixth at the corners (the texture stays below 1: nothing clipped)."""
    y, x = torch.meshgrid(torch.linspace(-1, 1, h), torch.linspace(-w / h, w / h, w), indexing="ij")
    return 0.6 + peak * torch.exp(-(x**2 + y**2) / 0.5)


def _broad(x: torch.Tensor) -> torch.Tensor:
    """The log of the 16x16-cell mean brightness of a (3, H, W) linear image."""
    return torch.log(torch.nn.functional.avg_pool2d(x.mean(0, keepdim=True)[None], 16)[0])


def test_a_flash_falloff_is_divided_out_and_the_texture_kept():
    tex = _texture()
    photo = linear_to_srgb((tex * _flash()).clamp(0, 1))
    assert photo.max() < 1
    evened = srgb_to_linear(even_lighting(photo))
    # the light left over the texture's own broad brightness: most of the flash's is gone
    left = (_broad(evened) - _broad(tex)).std()
    assert left < 0.25 * (_broad(srgb_to_linear(photo)) - _broad(tex)).std()
    # the texture is what is left: its fine pattern correlates with the truth's
    def fine(x):
        return x - torch.nn.functional.avg_pool2d(x[None], 9, 1, 4, count_include_pad=False)[0]
    a, b = fine(evened).flatten(), fine(tex).flatten()
    assert torch.corrcoef(torch.stack([a, b]))[0, 1] > 0.9
    assert evened.shape == photo.shape and evened.min() >= 0 and evened.max() <= 1


def test_an_evenly_lit_photo_is_nearly_unchanged_and_keeps_its_mean():
    photo = linear_to_srgb(_texture(1))
    evened = even_lighting(photo)
    assert (evened - photo).abs().mean() < 0.02
    assert float(srgb_to_linear(evened).mean()) == pytest.approx(float(srgb_to_linear(photo).mean()), rel=0.05)


def test_auto_evens_a_flash_photo_and_leaves_an_even_one():
    flash = linear_to_srgb((_texture(2) * _flash()).clamp(0, 1))
    even = linear_to_srgb(_texture(2))
    assert light_unevenness(flash) > AUTO_UNEVENNESS > light_unevenness(even)
    out, info = even_light(flash, "auto")
    assert info["evened"] and info["mode"] == "auto"
    torch.testing.assert_close(out, even_lighting(flash))
    out, info = even_light(even, "auto")
    assert not info["evened"] and out is even
    assert not even_light(flash, "off")[1]["evened"] and even_light(even, "on")[1]["evened"]
    with pytest.raises(ValueError, match="even-light"):
        even_light(even, "sometimes")


def test_a_tiny_or_thin_photo_is_evened_without_error():
    for h, w in ((64, 64), (64, 400), (3, 3)):
        photo = torch.rand(3, h, w, generator=torch.Generator().manual_seed(h + w))
        assert even_lighting(photo).shape == (3, h, w)
