"""The conditioning gain logged at validation and measured by bench/studies/conditioning.py: it must
read zero for a network that cannot see its condition and not for one that can."""

from __future__ import annotations

import torch

from controlmat.models.bundle import build_bundle
from controlmat.train.validate import condition_errors, condition_gain


def _batch(n: int = 3, size: int = 32) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    materials = torch.rand(n, 9, size, size, generator=g) * 2 - 1
    photos = torch.rand(n, 3, size, size, generator=g)
    return materials, photos


def _errors(b, materials, photos):
    return condition_errors(b.unet, b.controlnet, b.encoder, b.vae, materials, photos, timesteps=(300, 700))


def test_a_fresh_controlnet_has_no_photo_gain_and_a_trained_one_has():
    b = build_bundle("tiny", prior=False)
    materials, photos = _batch()
    fresh = condition_gain(_errors(b, materials, photos), "photo")
    tokens = condition_gain(_errors(b, materials, photos), "tokens")
    # zero convolutions: the photo changes nothing but the tokens, which MatGen sees
    assert all(abs(fresh[t] - tokens[t]) < 1e-6 for t in fresh)
    with torch.no_grad():
        for name, p in b.controlnet.named_parameters():
            if name.startswith(("controlnet_cond_embedding.conv_out", "controlnet_down_blocks", "controlnet_mid_block")):
                p.normal_(0, 0.05, generator=torch.Generator().manual_seed(1))
    seeing = condition_gain(_errors(b, materials, photos), "photo")
    assert any(abs(seeing[t] - tokens[t]) > 1e-4 for t in seeing)


def test_identical_photos_give_zero_gain_and_the_same_noise_for_every_condition():
    b = build_bundle("tiny", prior=False)
    materials, photos = _batch()
    same = photos[:1].expand_as(photos).contiguous()
    errors = _errors(b, materials, same)
    for kind in ("tokens", "photo"):
        assert all(abs(v) < 1e-6 for v in condition_gain(errors, kind).values())
    # deterministic: the same call gives the same errors
    assert _errors(b, materials, photos) == _errors(b, materials, photos)


def test_an_encoder_with_zeroed_output_gives_no_token_gain():
    b = build_bundle("tiny", controlnet=False, prior=False)
    materials, photos = _batch()
    with torch.no_grad():
        for p in b.encoder.parameters():
            p.zero_()
    errors = _errors(b, materials, photos)
    assert set(errors) == {"empty", "own tokens", "other tokens"}
    assert all(abs(v) < 1e-6 for v in condition_gain(errors, "tokens").values())


def test_the_channel_mean_floor_is_the_closed_form():
    """eps from x0 = mu: eps_hat - eps = sqrt(a / (1 - a)) (z0 - mu), whatever the noise."""
    from controlmat.diffusion.schedule import NoiseSchedule
    from controlmat.models.vae import encode

    b = build_bundle("tiny", controlnet=False, prior=False)
    materials, photos = _batch()
    mu = [0.1 * c for c in range(b.vae.config.latent_channels)]
    errors = condition_errors(b.unet, None, b.encoder, b.vae, materials, photos, timesteps=(300, 700), latent_mean=mu)
    with torch.no_grad():
        z0 = encode(b.vae, materials, sample=False)
    gap = (z0 - torch.tensor(mu).view(1, -1, 1, 1)).pow(2).mean()
    sch = NoiseSchedule.scaled_linear()
    for t in (300, 700):
        a = sch.alpha_bar(t)
        assert abs(errors["channel means (no network)"][t] - float(a / (1 - a) * gap)) < 1e-4 * float(gap)
    assert "channel means (no network)" not in _errors(b, materials, photos)
