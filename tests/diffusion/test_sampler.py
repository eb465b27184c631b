"""The samplers: DDIM and the multistep solvers (DPM-Solver++ 2M, UniPC) over the same
timesteps. Identities: an oracle denoiser of a known x_0 gives x_0 back through every
sampler, from any start and for both network outputs; on Gaussian data, whose
probability-flow ODE is known in closed form, the solvers at 10 steps are nearer the exact
solution than DDIM at 10; and the sampler wraps the rolled, patched denoisers unchanged."""

import pytest
import torch

from controlmat.choices import SAMPLERS
from controlmat.diffusion.options import SamplingOptions
from controlmat.diffusion.patching import bind, patched, rolled
from controlmat.diffusion.sampler import ddim_sample, sample, solver
from controlmat.diffusion.schedule import NoiseSchedule

from .test_patching import Pointwise, cond_for

SCHEDULES = {"epsilon": NoiseSchedule.scaled_linear(), "v (zero SNR)": NoiseSchedule.zero_snr()}


def _oracle(sched: NoiseSchedule, x0: torch.Tensor):
    """The network output for x_t given that the data is exactly x0 (noise or v)."""

    def out(x, t):
        a = sched.alpha_bar(t)
        eps = (x - a**0.5 * x0) / (1 - a) ** 0.5
        return eps if sched.prediction == "epsilon" else a**0.5 * eps - (1 - a) ** 0.5 * x0

    return out


@pytest.mark.parametrize("name", SAMPLERS)
@pytest.mark.parametrize("kind", SCHEDULES)
@pytest.mark.parametrize("start", [1.0, 0.6])
def test_every_sampler_returns_the_oracles_x0(name, kind, start):
    sched = SCHEDULES[kind]
    g = torch.Generator().manual_seed(0)
    x0, noise = torch.randn(1, 3, 4, 4, generator=g), torch.randn(1, 3, 4, 4, generator=g)
    ts = sched.timesteps(12, start)
    xt = sched.add_noise(x0, noise, ts[0])
    out = sample(name, _oracle(sched, x0), xt, sched, ts)
    torch.testing.assert_close(out, x0, atol=2e-4, rtol=0)


def _gaussian(sched: NoiseSchedule, mu: float, s: float):
    """Data N(mu, s^2) per element: the exact noise prediction E[eps | x_t], and the exact
    probability-flow ODE solution from x_t at t to t = 0 (linear in x_t)."""

    def eps(x, t):
        a = sched.alpha_bar(t)
        var = a * s**2 + 1 - a
        return (1 - a) ** 0.5 * (x - a**0.5 * mu) / var

    def exact(x, t):  # the ODE keeps (x - sqrt(a) mu) / sqrt(var) fixed
        a = sched.alpha_bar(t)
        return mu + s * (x - a**0.5 * mu) / (a * s**2 + 1 - a) ** 0.5

    return eps, exact


@pytest.mark.parametrize("name", ["dpm", "unipc"])
def test_the_solvers_at_ten_steps_beat_ddim_at_ten_on_gaussian_data(name):
    sched = SCHEDULES["epsilon"]
    eps, exact = _gaussian(sched, mu=0.7, s=0.2)
    x = torch.randn(1, 2, 8, 8, generator=torch.Generator().manual_seed(1))
    ts = sched.timesteps(10)
    truth = exact(x, ts[0])
    err = {n: float((sample(n, eps, x, sched, ts) - truth).abs().max()) for n in ("ddim", name)}
    fine = float((ddim_sample(eps, x, sched, sched.timesteps(1000)) - truth).abs().max())
    assert err[name] < err["ddim"] / 3 and fine < err["ddim"], (err, fine)  # measured: 0.031 (dpm), 0.028 (unipc) against 0.287


def test_the_dpm_solver_follows_diffusers_own_custom_timesteps():
    """solver() sets its steps by hand (UniPC has no custom timesteps); for DPM-Solver++,
    which has, the two ways give the same steps and the same result."""
    from diffusers import DPMSolverMultistepScheduler

    sched = SCHEDULES["epsilon"]
    ts = sched.timesteps(8, 0.6)
    ours = solver("dpm", sched, ts)
    theirs = DPMSolverMultistepScheduler(beta_schedule="scaled_linear", beta_start=0.00085, beta_end=0.012,
                                         algorithm_type="dpmsolver++", final_sigmas_type="zero", lower_order_final=True)
    theirs.set_timesteps(timesteps=ts)
    assert ours.timesteps.tolist() == theirs.timesteps.tolist() == ts
    torch.testing.assert_close(ours.sigmas, theirs.sigmas.float(), atol=1e-4, rtol=1e-4)
    eps, _ = _gaussian(sched, 0.3, 0.5)
    x = torch.randn(1, 2, 4, 4, generator=torch.Generator().manual_seed(2))
    a, b = x.clone(), x.clone()
    for t in ts:
        a = ours.step(eps(a, t), t, a).prev_sample
        b = theirs.step(eps(b, t), t, b).prev_sample
    torch.testing.assert_close(a, b, atol=1e-4, rtol=1e-4)


@pytest.mark.parametrize("name", SAMPLERS)
def test_rolled_patches_sample_as_the_whole_latent_for_every_sampler(name):
    """A pointwise denoiser: rolled, patched calls equal the whole-latent call, so the whole
    sampling is the same through every sampler (rolling and patching are wrappers)."""
    sched = SCHEDULES["epsilon"]
    model = Pointwise()
    x, c = torch.randn(1, 6, 16, 24, generator=torch.Generator().manual_seed(3)), cond_for(1, 16, 24)
    ts = sched.timesteps(6, 0.6)
    with torch.no_grad():
        whole = sample(name, bind(model, c), x, sched, ts)
        parts = sample(name, bind(rolled(patched(model, 8, max_batch=5), torch.Generator().manual_seed(1), max_roll=8),
                                  c), x, sched, ts)
    torch.testing.assert_close(parts, whole, atol=1e-4, rtol=1e-4)


def test_bad_sampler_requests_are_refused():
    from controlmat.errors import InputError

    sched = SCHEDULES["epsilon"]
    with pytest.raises(ValueError, match="sampler must be one of"):
        sample("euler", lambda x, t: x, torch.zeros(1, 1, 2, 2), sched, [10, 0])
    with pytest.raises(ValueError, match="eta is DDIM's"):
        sample("dpm", lambda x, t: x, torch.zeros(1, 1, 2, 2), sched, [10, 0], eta=0.5)
    with pytest.raises(InputError, match="--sampler must be one of"):
        SamplingOptions(sampler="euler").check()
    with pytest.raises(InputError, match="eta is DDIM's"):
        SamplingOptions(sampler="unipc", eta=1.0).check()


def test_a_model_recommends_its_sampler_with_its_steps():
    """bundle.json "sampling" may name a sampler and its steps; they fill what the caller
    leaves open, and steps recommended for one sampler are not given to another."""
    from controlmat.models.bundle import build_bundle
    from controlmat.pipeline import model_defaults

    bundle = build_bundle("tiny", seed=0)
    assert model_defaults(SamplingOptions(), bundle).sampler == "ddim"
    assert model_defaults(SamplingOptions(), bundle).steps == 50
    bundle.info = {**bundle.info, "sampling": {"sampler": "dpm", "steps": 12, "refine_steps": 6}}
    o = model_defaults(SamplingOptions(), bundle)
    assert (o.sampler, o.steps, o.refine_steps) == ("dpm", 12, 6)
    o = model_defaults(SamplingOptions(sampler="ddim"), bundle)
    assert (o.sampler, o.steps, o.refine_steps) == ("ddim", 50, None)
    o = model_defaults(SamplingOptions(), bundle, photo=False)  # measured on captures: a generation keeps its steps
    assert (o.sampler, o.steps, o.refine_steps) == ("dpm", 12, None)
    o = model_defaults(SamplingOptions(steps=20), bundle)
    assert (o.sampler, o.steps) == ("dpm", 20)
