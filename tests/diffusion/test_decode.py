import pytest
import torch
import torch.nn.functional as F
from torch import nn

from controlmat.diffusion.decode import (
    border_mask,
    decode_wrapped,
    patched_decode,
    patched_encode,
    truncated_gaussian,
    upsample_latent,
)
from controlmat.eval.metrics import seam_score
from controlmat.models.bundle import build_bundle
from controlmat.models.vae import decode as vae_decode


def test_truncated_gaussian_is_zero_at_the_border():
    w = truncated_gaussian(64)
    # zero at the window's edge; the first pixel centre, half a pixel inside, is ~1% of the peak
    assert w[0] < 0.02 * w.max() and w[-1] < 0.02 * w.max() and w.min() > 0
    assert int(w.argmax()) in (31, 32)


class Upsampler(nn.Module):
    """A local 'decoder': nearest upsampling x8 and a small circular convolution."""

    def __init__(self):
        super().__init__()
        torch.manual_seed(0)
        self.conv = nn.Conv2d(14, 9, 3, padding=1, padding_mode="circular")

    def forward(self, z):
        return self.conv(F.interpolate(z, scale_factor=8, mode="nearest"))


def test_one_patch_decode_equals_full():
    dec = Upsampler()
    z = torch.randn(1, 14, 8, 8)
    with torch.no_grad():
        for mode in ("naive", "overlap", "mean-match"):
            assert torch.equal(patched_decode(dec, z, mode=mode, patch=8), dec(z))


class NormalisingDecoder(nn.Module):
    """A local decoder whose output mean depends on what it is given, as GroupNorm makes a
    real VAE decoder's: each call removes its own per-channel mean. Decoding patches
    separately then shifts each patch: the artefact mean matching exists to fix."""

    def __init__(self):
        super().__init__()
        torch.manual_seed(0)
        self.conv = nn.Conv2d(14, 9, 3, padding=1, padding_mode="replicate")

    def forward(self, z):
        y = self.conv(F.interpolate(z, scale_factor=8, mode="bilinear", align_corners=False))
        return y - y.mean(dim=(-2, -1), keepdim=True)


def test_mean_matching_removes_patch_offsets():
    dec = NormalisingDecoder()
    g = torch.Generator().manual_seed(0)
    z = torch.randn(1, 14, 32, 32, generator=g) + torch.linspace(-2, 2, 32)[None, None, None, :]
    with torch.no_grad():
        # patched decoding works on the torus (patches wrap around), so its reference is a
        # whole decode with wrap-around margins
        full = decode_wrapped(dec, z, 8)
        err = {m: float((patched_decode(dec, z, mode=m, patch=8, lowres_max=32) - full).abs().mean()
                        / full.abs().mean()) for m in ("naive", "overlap", "mean-match")}
    # Stated tolerance: within 5% mean relative error of the whole decode (measured 3.7%;
    # naive stitching 75%, overlap without mean matching 62%).
    assert err["mean-match"] < 0.05, err
    assert err["naive"] > 5 * err["mean-match"] and err["overlap"] > 5 * err["mean-match"], err


def test_patched_decoding_runs_with_the_tiny_vae():
    vae = build_bundle("tiny").vae.eval()
    z = torch.randn(1, 14, 24, 16, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        for mode in ("naive", "overlap", "mean-match"):
            out = patched_decode(lambda t: vae_decode(vae, t), z, mode=mode, patch=8)
            assert out.shape == (1, 9, 192, 128) and torch.isfinite(out).all()


def test_patched_decode_keeps_tileability():
    dec = Upsampler()  # circular: its full decode of a periodic latent tiles
    h = 24
    y = torch.arange(h, dtype=torch.float32)
    z = torch.stack([torch.sin(2 * torch.pi * (k % 3 + 1) * (y[:, None] + 2 * y[None, :]) / h + k)
                     for k in range(14)])[None]
    with torch.no_grad():
        full = dec(z)
        out = patched_decode(dec, z, mode="mean-match", patch=8, lowres_max=8)
    assert seam_score(out[0]) < 1.1 * seam_score(full[0])


def test_patched_encode_matches_a_local_encoder():
    enc = nn.AvgPool2d(8)  # a perfectly local encoder: patches must reproduce it exactly
    x = torch.randn(1, 9, 96, 64)
    torch.testing.assert_close(patched_encode(enc, x, patch_px=32), enc(x), atol=1e-5, rtol=0)


def test_latent_upsampling_wraps():
    z = torch.randn(1, 14, 8, 8)
    up = upsample_latent(z, 2)
    assert up.shape == (1, 14, 16, 16)
    a = upsample_latent(torch.roll(z, 1, dims=-1), 2)
    torch.testing.assert_close(a, torch.roll(up, 2, dims=-1), atol=1e-5, rtol=0)


def test_border_mask_is_exactly_one_sixteenth():
    m = border_mask(256, 128)
    assert m.shape == (1, 256, 128)
    assert m[0, :16].min() == 1 and m[0, -16:].min() == 1 and m[0, :, :8].min() == 1 and m[0, :, -8:].min() == 1
    assert m[0, 16:-16, 8:-8].max() == 0
    assert int(m.sum()) == 256 * 128 - (256 - 32) * (128 - 16)


def test_periodic_decode_is_one_period_of_decoding_a_tiling():
    """decode_periodic(z) is one period of the periodic decode of a 3 x 3 tiling of z
    (GroupNorm statistics and attention weights are those of one period), it commutes with
    rolling the latent (no position is a border), and it is close to the centre of a plain
    decode of the tiling, which sees zeros only far away."""
    from controlmat.models.vae import decode, decode_periodic

    vae = build_bundle("tiny").vae.eval()
    z = torch.randn(1, 14, 16, 12, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        one = decode_periodic(vae, z)
        assert torch.allclose(decode_periodic(vae, z.repeat(1, 1, 3, 3)), one.repeat(1, 1, 3, 3), atol=1e-4)
        centre = decode(vae, z.repeat(1, 1, 5, 5))[..., 256:384, 192:288]
        plain = decode(vae, z)
        # the plain decode of z differs from the tiling at its borders; the periodic one does not
        assert float((one - centre).abs().mean()) < 0.2 * float((plain - centre).abs().mean())
        rolled = decode_periodic(vae, torch.roll(z, (3, -5), dims=(-2, -1)))
        assert torch.allclose(rolled, torch.roll(one, (24, -40), dims=(-2, -1)), atol=1e-4)
        # the plain decode is not periodic: its borders see zeros
        assert not torch.allclose(decode(vae, z), one, atol=1e-3)
    # the padding modes are restored, also after an error
    convs = [m for m in vae.modules() if isinstance(m, torch.nn.Conv2d)]
    assert all(m.padding_mode == "zeros" for m in convs)
    with pytest.raises(RuntimeError):
        decode_periodic(vae, torch.zeros(1, 3, 4, 4))
    assert all(m.padding_mode == "zeros" for m in convs)
