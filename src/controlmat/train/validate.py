"""Validation during training: a sheet of the fixed validation batch and its metrics.

- vae: per row pair, the ground truth then its reconstruction (photo | maps | clay | renders);
  RMSE per map of the reconstruction.
- matgen: the photo, then a material generated from its global condition alone.
- controlnet: the photo and ground truth, then the captured material (DDIM, guidance 3, at
  the training size); RMSE per map and of renderings.
- prior: cosine similarity of the predicted image embedding to the photo's (no sheet).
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


def _rmse(preds: torch.Tensor, targets: torch.Tensor) -> dict[str, float]:
    from controlmat.eval.metrics import map_rmse

    out: dict[str, float] = {}
    for p, t in zip(preds, targets, strict=True):
        for k, v in map_rmse(MaterialMaps.from_tensor(p.float().cpu()), MaterialMaps.from_tensor(t.float().cpu())).items():
            out[k] = out.get(k, 0.0) + v / preds.shape[0]
    return out


def sample_latents(stage, photo: torch.Tensor, spatial: bool, steps: int, seed: int = 0) -> torch.Tensor:
    """DDIM samples (B, 9, H, W) conditioned on the photos' global condition and, with
    ``spatial``, on the photos through the ControlNet."""
    from controlmat.diffusion.patching import Condition, guided
    from controlmat.diffusion.sampler import ddim_sample
    from controlmat.models.controlnet import predict_noise
    from controlmat.models.vae import decode

    b, _, h, w = photo.shape
    tokens = stage.encoder(photo)
    cond = Condition(tokens, stage.encoder.null_tokens(b),
                     torch.cat([photo * 2 - 1, torch.zeros_like(photo[:, :1])], 1) if spatial else None)
    cn = stage.controlnet if spatial else None

    def fn(x, t, c):
        tt = torch.full((x.shape[0],), t, dtype=torch.long, device=x.device)
        return predict_noise(stage.unet, cn, x, tt, c.tokens, c.spatial)

    den = guided(fn, VAL_GUIDANCE)
    g = torch.Generator().manual_seed(seed)
    x = torch.randn((b, stage.unet.config.in_channels, h // 8, w // 8), generator=g).to(photo)
    z = ddim_sample(lambda x, t: den(x, t, cond), x, stage.schedule, stage.schedule.timesteps(steps), generator=g)
    return decode(stage.vae, z)


def validate(stage, batch: dict, path: Path, cfg) -> dict[str, float]:
    x, photo = batch["material"], batch["photo"]
    if stage.name == "vae":
        y = stage.vae.decode(stage.vae.encode(x).latent_dist.mode()).sample
        _sheet(path, photo, x, y)
        return _rmse(y, x)
    if stage.name == "matgen":
        y = sample_latents(stage, photo, False, cfg.val_steps)
        _sheet(path, photo, None, y)
        return {}
    if stage.name == "controlnet":
        y = sample_latents(stage, photo, True, cfg.val_steps)
        _sheet(path, photo, x, y)
        return _rmse(y, x)
    if stage.name == "prior":
        import torch.nn.functional as F

        target = stage.encoder.embed(photo)
        pred = stage.prior(stage.text_embeddings(list(batch["caption"]), photo.device))
        return {"cosine": float(F.cosine_similarity(pred, target, dim=-1).mean())}
    raise ValueError(stage.name)
