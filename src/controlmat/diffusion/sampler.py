"""Samplers as plain loops over a ``denoise(x, t) -> output`` callable, the output being what
the networks predict (the noise, or v: ``NoiseSchedule.prediction``): DDIM (Song et al.
2021, the paper's), and the multistep ODE solvers DPM-Solver++ (2M; Lu et al. 2022) and UniPC
(Zhao et al. 2023) from diffusers' schedulers, which reach DDIM's result in fewer steps.

Guidance, noise rolling and patching are wrappers of that callable (diffusion/patching.py),
so the samplers never change for them (k-diffusion's design). Every sampler takes the same
descending timesteps (``NoiseSchedule.timesteps``), so a start below T and the multiscale
re-noising work alike for all of them.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable

import torch

from controlmat.choices import SAMPLERS
from controlmat.diffusion.schedule import NoiseSchedule

Denoise = Callable[[torch.Tensor, int], torch.Tensor]


def ddim_sample(
    denoise: Denoise,
    x: torch.Tensor,
    schedule: NoiseSchedule,
    timesteps: list[int],
    *,
    eta: float = 0.0,
    generator: torch.Generator | None = None,
    on_step: Callable[[int, int], None] | None = None,
) -> torch.Tensor:
    """Run DDIM from ``x`` = x_{timesteps[0]} down to the clean x_0 estimate.

    x_{t'} = sqrt(a') x0_hat + sqrt(1 - a' - sigma²) eps + sigma z, with
    sigma = eta sqrt((1 - a') / (1 - a)) sqrt(1 - a / a'); ``eta`` 0 is deterministic.
    x0_hat and eps come from the output by ``schedule.split`` (for v also at a = 0).
    Noise for eta > 0 comes from ``generator`` (fresh when None).
    """
    g = generator if generator is not None else torch.Generator(device="cpu").manual_seed(torch.seed())
    for i, t in enumerate(timesteps):
        t_prev = timesteps[i + 1] if i + 1 < len(timesteps) else -1
        a, a_prev = schedule.alpha_bar(t), schedule.alpha_bar(t_prev)
        x0, eps = schedule.split(x, denoise(x, t), t)
        sigma = eta * ((1 - a_prev) / (1 - a)) ** 0.5 * (1 - a / a_prev) ** 0.5 if t_prev >= 0 else 0.0
        x = a_prev**0.5 * x0 + max(1 - a_prev - sigma**2, 0.0) ** 0.5 * eps
        if sigma > 0:
            noise = torch.randn(x.shape, generator=g, dtype=x.dtype, device="cpu").to(x.device)
            x = x + sigma * noise
        if on_step is not None:
            on_step(i, t)
    return x


#: The smallest alpha_bar the solvers see: a zero-SNR schedule's a_T = 0 is an infinite
#: sigma, which diffusers' schedulers clamp to this (their ``rescale_betas_zero_snr``).
MIN_ALPHA_BAR = 2.0**-24


def solver(name: str, schedule: NoiseSchedule, timesteps: list[int]):
    """A diffusers multistep scheduler (``"dpm"``: DPM-Solver++ 2M; ``"unipc"``: UniPC with
    its corrector) set to ``schedule`` and to exactly these timesteps, ending at the clean
    sample (final sigma 0)."""
    from diffusers import DPMSolverMultistepScheduler, UniPCMultistepScheduler

    a = schedule.alphas_cumprod.clamp_min(MIN_ALPHA_BAR)
    betas = 1 - a / torch.cat([a.new_ones(1), a[:-1]])
    common = dict(num_train_timesteps=schedule.num_train_timesteps, trained_betas=betas.tolist(), solver_order=2,
                  prediction_type="v_prediction" if schedule.prediction == "v" else "epsilon",
                  final_sigmas_type="zero", lower_order_final=True)
    if name == "dpm":
        sch = DPMSolverMultistepScheduler(algorithm_type="dpmsolver++", **common)
    elif name == "unipc":
        sch = UniPCMultistepScheduler(**common)
    else:
        raise ValueError(f"solver must be dpm or unipc, got {name!r}")
    with warnings.catch_warnings():  # diffusers' own np.array(tensor) call, harmless
        warnings.simplefilter("ignore", DeprecationWarning)
        sch.set_timesteps(len(timesteps))  # the scheduler's state; then its steps are ours
    t = torch.tensor(timesteps, dtype=torch.long)
    ab = a[t]
    sch.timesteps = t
    sch.sigmas = torch.cat([((1 - ab) / ab).sqrt(), torch.zeros(1, dtype=ab.dtype)]).float()
    sch.num_inference_steps = len(timesteps)
    return sch


def solver_sample(
    name: str,
    denoise: Denoise,
    x: torch.Tensor,
    schedule: NoiseSchedule,
    timesteps: list[int],
    *,
    on_step: Callable[[int, int], None] | None = None,
) -> torch.Tensor:
    """Run a multistep solver (:func:`solver`) from ``x`` = x_{timesteps[0]} to x_0: one
    network call a step, as DDIM; deterministic."""
    sch = solver(name, schedule, timesteps)
    for i, t in enumerate(timesteps):
        x = sch.step(denoise(x, t), t, x).prev_sample
        if on_step is not None:
            on_step(i, t)
    return x


def sample(
    name: str,
    denoise: Denoise,
    x: torch.Tensor,
    schedule: NoiseSchedule,
    timesteps: list[int],
    *,
    eta: float = 0.0,
    generator: torch.Generator | None = None,
    on_step: Callable[[int, int], None] | None = None,
) -> torch.Tensor:
    """The sampler ``name`` (SAMPLERS: ddim | dpm | unipc) over these timesteps; ``eta`` and
    ``generator`` are DDIM's (the solvers are deterministic)."""
    if name not in SAMPLERS:
        raise ValueError(f"sampler must be one of {', '.join(SAMPLERS)}, got {name!r}")
    if name == "ddim":
        return ddim_sample(denoise, x, schedule, timesteps, eta=eta, generator=generator, on_step=on_step)
    if eta:
        raise ValueError(f"eta is DDIM's; the {name} solver is deterministic")
    return solver_sample(name, denoise, x, schedule, timesteps, on_step=on_step)
