"""Fixed batches the training runs read besides their stream: the validation samples, and
the latents' channel means measured on them. Below the loop and the run records, which
both use them."""

from __future__ import annotations

from pathlib import Path

import torch

from controlmat.errors import InputError


def val_batch(root: str, size: int, n: int, normalize_height: bool = False) -> dict:
    """The first ``n`` samples of the first shard, centre-cropped: the same every time
    (``normalize_height``: each crop's height stretched to [0, 1], as training saw them)."""
    from controlmat.data.shards import decode_sample, iter_shard

    shards = sorted(Path(root).glob("shard-*.tar"))
    if not shards:
        raise InputError(f"{root}: no shard-*.tar files for validation")
    mats, photos, caps = [], [], []
    for path in shards:
        for files in iter_shard(path):
            m, photo, meta = decode_sample(files)
            h, w = m.shape
            s = min(size, h, w)
            top, left = (h - s) // 2, (w - s) // 2
            m = m.crop(top, left, s, s, wrap=False)
            mats.append((m.normalized_height() if normalize_height else m).to_tensor())
            photos.append(photo[:, top : top + s, left : left + s])
            caps.append(meta.get("caption", ""))
            if len(mats) >= n:
                return {"material": torch.stack(mats), "photo": torch.stack(photos), "caption": caps}
    return {"material": torch.stack(mats), "photo": torch.stack(photos), "caption": caps}


@torch.no_grad()
def latent_mean(vae, materials: torch.Tensor, scaling_factor: float) -> list[float]:
    """Per-channel mean of the scaled latents (the sampler's starting point, see
    pipeline.initial_latent)."""
    z = vae.encode(materials.to(next(vae.parameters()).dtype)).latent_dist.mean.float() * scaling_factor
    return [round(float(v), 5) for v in z.mean(dim=(0, 2, 3))]
