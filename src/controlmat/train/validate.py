"""Validation during training: a sheet of the fixed validation batch and its metrics.

- vae: per row pair, the ground truth then its reconstruction (photo | maps | clay | renders);
  RMSE per map of the reconstruction.
- matgen: the photo, then a material generated from its global condition alone; the gain
  of the right condition (:func:`condition_errors`) at t = 300 and 700.
- controlnet: the photo and ground truth, then the captured material (DDIM, guidance 3, at
  the training size); RMSE per map, and the gain of the right photo at t = 300 and 700.
- prior: cosine similarity of the predicted image embedding to the photo's (no sheet).
- levels: RMSE of the predicted latent channel means, and of the training means (no sheet).
- estimator: the photo and ground truth, then the estimated maps; RMSE per map, and the
  normal error of a flat normal (the bar the estimate must clear).
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
import torch

from controlmat.material.maps import MaterialMaps

VAL_GUIDANCE = 3.0


@lru_cache(maxsize=1)
def _lights():
    """Made once: an environment's prefiltering costs seconds."""
    from controlmat.render.lights import FlashLight, procedural_sky

    return [[FlashLight()], [procedural_sky(64, sun_elevation=40, sun_azimuth=120)]]


def _rows(photo: torch.Tensor, m: MaterialMaps) -> np.ndarray:
    from controlmat.eval.report import figure_row
    from controlmat.render.shading import render
    from controlmat.render.tonemap import to_display

    renders = [to_display(render(m, s)) for s in _lights()]
    return figure_row(photo, m, renders)


def _sheet(path: Path, photos: torch.Tensor, targets: torch.Tensor | None, preds: torch.Tensor) -> None:
    from controlmat.material.images import write_image

    rows = []
    for i in range(preds.shape[0]):
        p = photos[i].float().cpu()
        if targets is not None:
            rows.append(_rows(p, MaterialMaps.from_tensor(targets[i].float().cpu())))
        rows.append(_rows(p, MaterialMaps.from_tensor(preds[i].float().cpu())))
    path.parent.mkdir(parents=True, exist_ok=True)
    write_image(path, np.concatenate(rows, axis=0))


def batch_rmse(preds: torch.Tensor, targets: torch.Tensor) -> dict[str, float]:
    from controlmat.eval.metrics import map_rmse

    out: dict[str, float] = {}
    for p, t in zip(preds, targets, strict=True):
        for k, v in map_rmse(MaterialMaps.from_tensor(p.float().cpu()), MaterialMaps.from_tensor(t.float().cpu())).items():
            out[k] = out.get(k, 0.0) + v / preds.shape[0]
    return out


def unmasked_condition(photo: torch.Tensor) -> torch.Tensor:
    """(B, 4, H, W) ControlNet condition of whole photos (B, 3, H, W): RGB in [-1, 1] and an
    empty inpainting mask."""
    return torch.cat([photo * 2 - 1, torch.zeros_like(photo[:, :1])], 1)


#: Timesteps of the conditioning gain logged at each validation.
GAIN_TIMESTEPS = (300, 700)


@torch.no_grad()
def condition_errors(unet, controlnet, encoder, vae, materials: torch.Tensor, photos: torch.Tensor,
                     timesteps=GAIN_TIMESTEPS, seed: int = 0, latent_mean: list[float] | None = None,
                     schedule=None) -> dict[str, dict[int, float]]:
    """Mean epsilon MSE of the materials (B, 9, H, W) noised to each timestep, by condition:
    "empty", "own tokens" / "other tokens" (MatGen with the global condition of the sample's
    own photo or of another's: the batch shifted by one) and, with a ControlNet, "own photo" /
    "other photo" (tokens and spatial condition of the own or another photo). The same noise
    for every condition. A network that ignores its condition scores own = other. A network
    that predicts v (``schedule``; default the paper's, epsilon) is scored on the noise its
    output implies, so that both kinds of model read the same.

    ``latent_mean`` (the latents' channel means) adds "channel means (no network)": the
    error of predicting x0 as those means everywhere, the floor any denoiser should beat."""
    from controlmat.diffusion.schedule import NoiseSchedule
    from controlmat.models.controlnet import predict_noise
    from controlmat.models.vae import encode
    from controlmat.pipeline import mean_latent

    b = materials.shape[0]
    other = torch.roll(torch.arange(b), 1)
    z0 = encode(vae, materials, sample=False)
    emb = encoder.embed(photos)
    own, oth = encoder.tokens(emb), encoder.tokens(emb[other])
    runs = {"empty": (encoder.null_tokens(b), None), "own tokens": (own, None), "other tokens": (oth, None)}
    if controlnet is not None:
        spatial = unmasked_condition(photos)
        runs |= {"own photo": (own, spatial), "other photo": (oth, spatial[other])}
    schedule = schedule or NoiseSchedule.scaled_linear()
    g = torch.Generator().manual_seed(seed)
    out: dict[str, dict[int, float]] = {k: {} for k in runs}
    for t in timesteps:
        noise = torch.randn(z0.shape, generator=g).to(z0)
        xt = schedule.add_noise(z0, noise, t)
        tt = torch.full((b,), t, dtype=torch.long, device=z0.device)
        for name, (tokens, sp) in runs.items():
            _, eps = schedule.split(xt, predict_noise(unet, controlnet if sp is not None else None, xt, tt, tokens, sp), t)
            out[name][t] = float((eps.float() - noise.float()).pow(2).mean())
        if latent_mean is not None:
            a = schedule.alpha_bar(t)
            eps = (xt - a**0.5 * mean_latent(latent_mean, xt)) / (1 - a) ** 0.5
            out.setdefault("channel means (no network)", {})[t] = float((eps.float() - noise.float()).pow(2).mean())
    return out


def condition_gain(errors: dict[str, dict[int, float]], kind: str) -> dict[int, float]:
    """1 - MSE(own) / MSE(other) per timestep; ``kind`` "tokens" or "photo"."""
    own, other = errors[f"own {kind}"], errors[f"other {kind}"]
    return {t: 1 - own[t] / other[t] for t in own}


def _gains(stage, batch: dict) -> dict[str, float]:
    cn = getattr(stage, "controlnet", None)
    errors = condition_errors(stage.unet, cn, stage.encoder, stage.vae, batch["material"], batch["photo"],
                              schedule=stage.schedule)
    kind = "photo" if cn is not None else "tokens"
    return {f"gain_{kind}_t{t}": round(v, 5) for t, v in condition_gain(errors, kind).items()}


def sample_latents(stage, photo: torch.Tensor, spatial: bool, steps: int, seed: int = 0) -> torch.Tensor:
    """DDIM samples (B, 9, H, W) conditioned on the photos' global condition and, with
    ``spatial``, on the photos through the ControlNet; from the latents' channel means
    (``stage.latent_mean``, see pipeline.initial_latent) when the stage knows them."""
    from controlmat.diffusion.patching import Condition, guided
    from controlmat.diffusion.sampler import ddim_sample
    from controlmat.models.controlnet import predict_noise
    from controlmat.models.vae import decode
    from controlmat.pipeline import mean_latent

    b, _, h, w = photo.shape
    tokens = stage.encoder(photo)
    cond = Condition(tokens, stage.encoder.null_tokens(b), unmasked_condition(photo) if spatial else None)
    cn = stage.controlnet if spatial else None

    def fn(x, t, c):
        tt = torch.full((x.shape[0],), t, dtype=torch.long, device=x.device)
        return predict_noise(stage.unet, cn, x, tt, c.tokens, c.spatial)

    den = guided(fn, VAL_GUIDANCE)
    g = torch.Generator().manual_seed(seed)
    x = torch.randn((b, stage.unet.config.in_channels, h // 8, w // 8), generator=g).to(photo)
    mean = getattr(stage, "latent_mean", None)
    if mean:
        x = stage.schedule.add_noise(mean_latent(mean, x).expand_as(x), x, stage.schedule.timesteps(steps)[0])
    z = ddim_sample(lambda x, t: den(x, t, cond), x, stage.schedule, stage.schedule.timesteps(steps), generator=g)
    return decode(stage.vae, z)


def validate(stage, batch: dict, path: Path, cfg) -> dict[str, float]:
    x, photo = batch["material"], batch["photo"]
    if stage.name == "vae":
        y = stage.vae.decode(stage.vae.encode(x).latent_dist.mode()).sample
        _sheet(path, photo, x, y)
        return batch_rmse(y, x)
    if stage.name == "matgen":
        y = sample_latents(stage, photo, False, cfg.val_steps)
        _sheet(path, photo, None, y)
        return _gains(stage, batch)
    if stage.name == "controlnet":
        y = sample_latents(stage, photo, True, cfg.val_steps)
        _sheet(path, photo, x, y)
        return batch_rmse(y, x) | _gains(stage, batch)
    if stage.name == "prior":
        import torch.nn.functional as F

        target = stage.encoder.embed(photo)
        pred = stage.prior(stage.text_embeddings(list(batch["caption"]), photo.device))
        return {"cosine": float(F.cosine_similarity(pred, target, dim=-1).mean())}
    if stage.name == "levels":
        from controlmat.train.stages import latent_levels

        target = latent_levels(stage.vae, x)
        rmse = float(((stage.predict(photo) - target) ** 2).mean().sqrt())
        of_mean = float(((stage.levels.base - target) ** 2).mean().sqrt())
        return {"levels_rmse": rmse, "levels_rmse_of_mean": of_mean}
    if stage.name == "estimator":
        y = stage.estimator(photo)
        _sheet(path, photo, x, y)
        from controlmat.train.stages import MAP_SLICES

        flat = x.clone()
        flat[:, MAP_SLICES["normal"]] = 0  # the truth with a flat normal
        return batch_rmse(y, x) | {"normal_flat": batch_rmse(flat, x)["normal"]}
    raise ValueError(stage.name)
