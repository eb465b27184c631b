"""The noise schedules and what the networks predict (diffusion/schedule.py): the zero-SNR
rescaling, the v parameterisation, and DDIM over both."""

import pytest
import torch

from controlmat.diffusion.sampler import ddim_sample
from controlmat.diffusion.schedule import NoiseSchedule

CONVENTIONS = [("scaled_linear", "epsilon"), ("scaled_linear", "v"), ("zero_snr", "v")]


def test_zero_snr_ends_in_pure_noise_and_keeps_the_first_step():
    """Lin et al. 2024, Sec. 3.1: sqrt(alpha_bar) shifted to 0 at T and scaled to keep its
    first value; it still falls at every step, and keeps less of the data than before."""
    old, new = NoiseSchedule.scaled_linear(), NoiseSchedule.zero_snr()
    assert float(new.alphas_cumprod[-1]) == 0.0 and float(old.alphas_cumprod[-1]) > 0.004
    assert float(new.alphas_cumprod[0]) == pytest.approx(float(old.alphas_cumprod[0]), abs=1e-12)
    assert bool((new.alphas_cumprod[1:] < new.alphas_cumprod[:-1]).all())
    assert bool((new.alphas_cumprod[1:] <= old.alphas_cumprod[1:]).all())
    x0, noise = torch.randn(2, 3, 4, 4), torch.randn(2, 3, 4, 4)
    assert torch.equal(new.add_noise(x0, noise, 999), noise)  # nothing of x0 is left in x_T


def test_add_noise_per_sample_is_each_sample_at_its_own_timestep():
    """A batch noised at one timestep per sample (training) equals each sample noised alone."""
    sch = NoiseSchedule.zero_snr()
    g = torch.Generator().manual_seed(1)
    x0, noise = torch.randn(4, 2, 3, 3, generator=g), torch.randn(4, 2, 3, 3, generator=g)
    t = torch.tensor([0, 250, 998, 999])
    got = sch.add_noise(x0, noise, t)
    for i, ti in enumerate(t.tolist()):
        torch.testing.assert_close(got[i], sch.add_noise(x0[i], noise[i], ti), atol=1e-6, rtol=0)
    torch.testing.assert_close(got[3], noise[3])  # a = 0 at T


@pytest.mark.parametrize(("schedule", "prediction"), CONVENTIONS)
def test_split_inverts_the_training_target(schedule, prediction):
    """The x_0 and noise estimates of the exact target are x_0 and the noise, at every t
    (for v at t = T too, where a = 0)."""
    sch = NoiseSchedule.named(schedule, prediction)
    g = torch.Generator().manual_seed(0)
    x0, noise = torch.randn(3, 2, 4, 4, generator=g), torch.randn(3, 2, 4, 4, generator=g)
    for t in (0, 400, 999):
        out = sch.target(x0, noise, torch.full((3,), t))
        x0_hat, eps_hat = sch.split(sch.add_noise(x0, noise, t), out, t)
        torch.testing.assert_close(x0_hat, x0, atol=1e-5, rtol=0)
        torch.testing.assert_close(eps_hat, noise, atol=1e-5, rtol=0)
    if prediction == "v":  # v = sqrt(a) eps - sqrt(1 - a) x0: -x0 where a = 0, eps at a = 1
        v = sch.target(x0, noise, torch.full((3,), 999))
        a = float(sch.alphas_cumprod[999])
        torch.testing.assert_close(v, a**0.5 * noise - (1 - a) ** 0.5 * x0)


@pytest.mark.parametrize(("schedule", "prediction"), CONVENTIONS)
def test_split_at_a_timestep_per_sample_is_split_at_each_one(schedule, prediction):
    """split with a (B,) tensor of timesteps (a training batch) gives, sample by sample,
    what split gives at that one timestep; so does the x_0 estimate."""
    sch = NoiseSchedule.named(schedule, prediction)
    g = torch.Generator().manual_seed(1)
    xt, out = torch.randn(4, 2, 4, 4, generator=g), torch.randn(4, 2, 4, 4, generator=g)
    t = torch.tensor([0, 250, 600, 999])
    x0, eps = sch.split(xt, out, t)
    for i, ti in enumerate(t.tolist()):
        one = sch.split(xt[i], out[i], ti)
        torch.testing.assert_close(x0[i], one[0], atol=1e-6, rtol=1e-6)
        torch.testing.assert_close(eps[i], one[1], atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(sch.predict_x0(xt, out, t), x0, atol=0, rtol=0)


@pytest.mark.parametrize(("schedule", "prediction"), CONVENTIONS)
def test_ddim_lands_on_the_signal_with_an_oracle_of_either_kind(schedule, prediction):
    """An oracle that outputs the exact target for a known x_0 takes DDIM from x_T (pure noise
    under zero_snr) to that x_0, whatever the number of steps."""
    sch = NoiseSchedule.named(schedule, prediction)
    g = torch.Generator().manual_seed(1)
    x0 = torch.randn(1, 3, 4, 4, generator=g)
    x = torch.randn(1, 3, 4, 4, generator=g)

    def oracle(xt, t):
        a = sch.alpha_bar(t)
        eps = (xt - a**0.5 * x0) / (1 - a) ** 0.5
        return sch.target(x0, eps, torch.tensor([t]))

    for steps in (1, 5, 20):
        out = ddim_sample(oracle, sch.add_noise(x0, x, 999), sch, sch.timesteps(steps))
        torch.testing.assert_close(out, x0, atol=1e-4, rtol=0)


def test_the_conventions_are_checked():
    with pytest.raises(ValueError, match="needs v-prediction"):
        NoiseSchedule.named("zero_snr", "epsilon")
    with pytest.raises(ValueError, match="schedule must be one of"):
        NoiseSchedule.named("cosine")
    with pytest.raises(ValueError, match="prediction must be one of"):
        NoiseSchedule.scaled_linear(prediction="x0")
    assert NoiseSchedule.of(None).prediction == "epsilon"
    assert NoiseSchedule.of({"schedule": "zero_snr", "prediction": "v"}).prediction == "v"
