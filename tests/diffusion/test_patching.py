import pytest
import torch
import torch.nn.functional as F
from torch import nn

from controlmat.diffusion.patching import (
    Condition,
    PatchStats,
    PhotoCondition,
    bind,
    grid_patches,
    grid_unpatches,
    guided,
    patched,
    rolled,
)
from controlmat.diffusion.sampler import ddim_sample
from controlmat.diffusion.schedule import NoiseSchedule

D = 4  # token width of the fake condition


def cond_for(b, h, w, spatial=True, seed=0):
    g = torch.Generator().manual_seed(seed)
    return Condition(torch.randn(b, 2, D, generator=g), torch.zeros(b, 2, D),
                     torch.randn(b, 4, 8 * h, 8 * w, generator=g) if spatial else None)


class Pointwise(nn.Module):
    """A 1x1-convolution denoiser that also reads the spatial condition at its own pixel
    (average-pooled to latent size) and the tokens: rolled patches must equal the full result."""

    def __init__(self):
        super().__init__()
        g = torch.Generator().manual_seed(0)
        self.w = nn.Parameter(torch.randn(6, 6 + 4, generator=g) * 0.3)

    def forward(self, x, t, cond):
        feats = [x]
        feats.append(F.avg_pool2d(cond.spatial, 8) if cond.spatial is not None else torch.zeros(x.shape[0], 4, *x.shape[-2:]))
        y = torch.einsum("oc,bchw->bohw", self.w, torch.cat(feats, 1))
        return y + cond.tokens.mean(dim=(1, 2))[:, None, None, None] + 0.001 * t


class CircularConv(nn.Module):
    """A circular-padded convolutional denoiser (translation-equivariant on the torus)."""

    def __init__(self):
        super().__init__()
        torch.manual_seed(0)
        self.conv = nn.Conv2d(6, 6, 3, padding=1, padding_mode="circular")

    def forward(self, x, t, cond):
        return self.conv(x)


def test_patch_unpatch_is_identity():
    x = torch.randn(2, 6, 16, 24)
    p = grid_patches(x, 8)
    assert p.shape == (2 * 2 * 3, 6, 8, 8)
    assert torch.equal(grid_unpatches(p, 2, 16, 24), x)
    assert torch.equal(p[1], x[0, :, 0:8, 8:16])  # row-major order


def test_roll_unroll_is_identity():
    x = torch.randn(1, 6, 12, 12)
    fn = rolled(lambda x, t, c: x, torch.Generator().manual_seed(0), max_roll=12)
    assert torch.equal(fn(x, 0, cond_for(1, 12, 12)), x)


def test_one_patch_equals_no_patching():
    model = Pointwise()
    x, c = torch.randn(1, 6, 8, 8), cond_for(1, 8, 8)
    full = model(x, 5, c)
    assert torch.equal(patched(model, 8, mode="grid")(x, 5, c), full)
    assert torch.equal(patched(model, 8, mode="full")(x, 5, c), full)


def test_every_latent_pixel_is_denoised_exactly_once_per_step():
    seen = []

    def spy(x, t, c):
        seen.append(x.clone())
        return x

    h, w, p = 16, 24, 8
    index = torch.arange(h * w, dtype=torch.float32).reshape(1, 1, h, w)
    out = patched(spy, p, mode="grid", max_batch=3)(index, 0, cond_for(1, h, w))
    assert torch.equal(out, index)
    values = torch.cat([s.reshape(-1) for s in seen])
    assert torch.equal(values.sort().values, torch.arange(h * w, dtype=torch.float32))


def test_patch_batch_cap_holds():
    stats = PatchStats()
    model = Pointwise()
    fn = guided(patched(model, 4, mode="grid", max_batch=3, stats=stats), 1.0)
    fn(torch.randn(2, 6, 12, 8), 1, cond_for(2, 12, 8))
    assert stats.patches == 2 * 3 * 2 and stats.max_batch_seen <= 3 and stats.calls == 4


@pytest.mark.parametrize("mode", ["grid", "overlap"])
def test_pointwise_rolled_patches_equal_the_full_result(mode):
    model = Pointwise()
    x, c = torch.randn(1, 6, 16, 24), cond_for(1, 16, 24)
    full = model(x, 3, c)
    fn = rolled(patched(model, 8, mode=mode, max_batch=5), torch.Generator().manual_seed(1), max_roll=8)
    torch.testing.assert_close(fn(x, 3, c), full, atol=1e-5, rtol=0)


def test_sizes_that_are_not_a_multiple_of_the_patch():
    model = Pointwise()
    x, c = torch.randn(1, 6, 10, 13), cond_for(1, 10, 13)
    torch.testing.assert_close(patched(model, 8)(x, 3, c), model(x, 3, c), atol=1e-6, rtol=0)


def test_circular_denoiser_rolled_result_is_translation_equivariant():
    model = CircularConv()
    x, c = torch.randn(1, 6, 16, 16), cond_for(1, 16, 16)
    fn = rolled(patched(model, 16, mode="full"), torch.Generator().manual_seed(0), max_roll=16)
    with torch.no_grad():
        a = torch.roll(fn(x, 0, c), (3, 5), dims=(-2, -1))
        b = fn(torch.roll(x, (3, 5), dims=(-2, -1)), 0, c)
    torch.testing.assert_close(a, b, atol=1e-6, rtol=0)


def test_the_condition_rolls_with_the_latent():
    """A denoiser that copies its spatial condition: the output must be the condition at
    the latent's own pixels, whatever the roll. Rolling the latent alone would fail this."""

    def copy_condition(x, t, c):
        return F.avg_pool2d(c.spatial, 8)[:, : x.shape[1]]

    h = w = 16
    c = cond_for(1, h, w)
    x = torch.zeros(1, 4, h, w)
    expected = F.avg_pool2d(c.spatial, 8)
    shifts = []
    fn = rolled(patched(copy_condition, 8), torch.Generator().manual_seed(3), max_roll=8, shifts=shifts)
    for _ in range(4):
        torch.testing.assert_close(fn(x, 0, c), expected)
    assert any(s != (0, 0) for s in shifts)

    def roll_latent_only(x, t, c):  # the bug the test must catch
        r = torch.roll(x, (3, 2), dims=(-2, -1))
        return torch.roll(copy_condition(r, t, c), (-3, -2), dims=(-2, -1))

    assert not torch.allclose(roll_latent_only(x, 0, c), expected)


def test_naive_patching_without_rolling_differs_for_a_convolutional_denoiser():
    model = CircularConv()
    x, c = torch.randn(1, 6, 16, 16), cond_for(1, 16, 16)
    with torch.no_grad():
        full = model(x, 0, c)
        naive = patched(model, 8, mode="grid")(x, 0, c)
    assert not torch.allclose(full, naive, atol=1e-4)  # seams at patch borders


def test_guidance_combines_conditional_and_empty_predictions():
    def fn(x, t, c):
        return x + c.tokens.mean(dim=(1, 2))[:, None, None, None]

    c = Condition(torch.ones(1, 2, D), torch.zeros(1, 2, D))
    x = torch.zeros(1, 1, 2, 2)
    out = guided(fn, 3.0)(x, 0, c)
    torch.testing.assert_close(out, torch.full_like(x, 3.0))  # 0 + 3 (1 - 0)


def test_ddim_recovers_the_signal_from_an_oracle_denoiser():
    sched = NoiseSchedule.scaled_linear()
    g = torch.Generator().manual_seed(0)
    x0 = torch.randn(1, 3, 4, 4, generator=g)
    noise = torch.randn(1, 3, 4, 4, generator=g)
    ts = sched.timesteps(20)
    xt = sched.add_noise(x0, noise, ts[0])

    def oracle(x, t):  # the true eps for the current x given the known x0
        a = sched.alpha_bar(t)
        return (x - a**0.5 * x0) / (1 - a) ** 0.5

    out = ddim_sample(oracle, xt, sched, ts)
    torch.testing.assert_close(out, x0, atol=1e-5, rtol=0)
    assert ts[0] == 999 and ts[-1] == 0 and len(ts) == 20
    assert sched.timesteps(50, 0.5)[0] == 500 and len(sched.timesteps(50, 0.5)) == 25


def test_ddim_eta_uses_the_generator():
    sched = NoiseSchedule.scaled_linear()
    x = torch.randn(1, 2, 4, 4)
    ts = sched.timesteps(5)
    zero = lambda x, t: torch.zeros_like(x)  # noqa: E731
    a = ddim_sample(zero, x, sched, ts, eta=1.0, generator=torch.Generator().manual_seed(1))
    b = ddim_sample(zero, x, sched, ts, eta=1.0, generator=torch.Generator().manual_seed(1))
    c = ddim_sample(zero, x, sched, ts, eta=1.0, generator=torch.Generator().manual_seed(2))
    assert torch.equal(a, b) and not torch.equal(a, c)


def test_bind_gives_the_sampler_signature():
    model = Pointwise()
    c = cond_for(1, 8, 8)
    x = torch.randn(1, 6, 8, 8)
    assert torch.equal(bind(model, c)(x, 7), model(x, 7, c))


def test_photo_condition_cuts_equal_the_materialised_condition():
    """The lazy condition (cut per patch batch) is the whole tensor, rolled and cropped."""
    from controlmat.diffusion.decode import border_mask

    photo = torch.rand(3, 48, 40, generator=torch.Generator().manual_seed(1))
    for tileable in (True, False):
        lazy = PhotoCondition(photo, tileable, 1 / 16, dtype=torch.float32)
        whole = lazy.materialize()
        mask = border_mask(48, 40) if tileable else torch.zeros(1, 48, 40)
        assert torch.equal(whole[0, 3:], mask)
        assert torch.equal(whole[0, :3], (photo * 2 - 1) * (1 - mask))
        for dy, dx, top, left in [(0, 0, 0, 0), (8, 16, 40, 32), (-5, 3, 17, 2), (48, 40, 5, 39)]:
            rolled_whole = torch.roll(whole, (dy, dx), dims=(-2, -1))
            rows = torch.arange(top, top + 16) % 48
            cols = torch.arange(left, left + 16) % 40
            expected = rolled_whole[..., rows, :][..., cols]
            assert torch.equal(lazy.rolled(dy, dx).crop(top, left, 16, 16), expected)


@pytest.mark.parametrize("mode", ["grid", "overlap", "full"])
def test_lazy_and_materialised_conditions_denoise_alike(mode):
    model = Pointwise()
    photo = torch.rand(3, 8 * 20, 8 * 12, generator=torch.Generator().manual_seed(2))
    lazy = PhotoCondition(photo, True, 1 / 16, dtype=torch.float32)
    tokens = torch.randn(1, 2, D, generator=torch.Generator().manual_seed(3))
    x = torch.randn(1, 6, 20, 12, generator=torch.Generator().manual_seed(4))
    outs = []
    for spatial in (lazy, lazy.materialize()):
        stats = PatchStats()
        fn = rolled(patched(model, 8, mode=mode, max_batch=3, stats=stats), torch.Generator().manual_seed(5), 8)
        with torch.no_grad():
            outs.append(fn(x, 0, Condition(tokens, torch.zeros(1, 2, D), spatial)))
        assert stats.max_batch_seen <= 3
    assert torch.equal(outs[0], outs[1])
