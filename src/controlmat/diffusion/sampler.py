"""DDIM (Song et al. 2021) as a plain loop over a ``denoise(x, t) -> output`` callable,
the output being what the networks predict (the noise, or v: ``NoiseSchedule.prediction``).

Guidance, noise rolling and patching are wrappers of that callable (diffusion/patching.py),
so the sampler never changes for them (k-diffusion's design).
"""

from __future__ import annotations

from collections.abc import Callable

import torch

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
