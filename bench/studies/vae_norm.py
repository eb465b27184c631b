"""Can the small VAE learn a flat colour? Fresh VAEs of the `small` architecture with 8, 2
and 1 GroupNorm groups, each trained for --steps on uniform materials of random colours
(batch 8, 32 px, Adam at 3e-4, seed 0): the mean absolute error of the reconstructed mean
basecolor on 6 saturated hues, in the network's [-1, 1] units (0.56 = one constant colour
for all; 0 = exact). With 16 channels at full resolution, 8 groups are pairs of channels,
which GroupNorm reduces to one sign per group on a flat feature map.
Run: .venv/bin/python bench/studies/vae_norm.py [--steps 250] [--groups 8,2,1]
"""

from __future__ import annotations

import argparse
import colorsys
import sys
import time
from dataclasses import replace


def flat(rgb, size: int = 32):
    import torch

    from controlmat.material.maps import MaterialMaps

    colour = torch.tensor(rgb, dtype=torch.float32).view(3, 1, 1).expand(3, size, size).contiguous()
    return MaterialMaps.from_maps(colour).to_tensor()  # flat, roughness 0.5, no metal


def colour_error(vae, test) -> float:
    import torch

    with torch.no_grad():
        y = vae.decode(vae.encode(test).latent_dist.mode()).sample
    return float((y[:, :3].mean((2, 3)) - test[:, :3].mean((2, 3))).abs().mean())


def main() -> int:
    import torch
    import torch.nn.functional as F

    from controlmat.models.presets import get_preset
    from controlmat.models.vae import build_vae

    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=250)
    ap.add_argument("--groups", default="8,2,1")
    a = ap.parse_args()
    test = torch.stack([flat(colorsys.hsv_to_rgb(k / 6, 0.8, 0.7)) for k in range(6)])
    checkpoints = sorted({a.steps // 2, a.steps})
    print(f"fresh `small` VAEs trained on flat colours, {a.steps} steps; mean colour error on 6 hues ([-1, 1] units)\n")
    print("| norm groups | channels per group at full resolution | at start | "
          + " | ".join(f"after {s} steps" for s in checkpoints) + " | time (s) |")
    print("|---" * (len(checkpoints) + 4) + "|")
    base = get_preset("small")
    for groups in (int(x) for x in a.groups.split(",")):
        torch.manual_seed(0)
        vae = build_vae(replace(base, vae=replace(base.vae, norm_num_groups=groups)))
        opt = torch.optim.Adam(vae.parameters(), lr=3e-4)
        g = torch.Generator().manual_seed(0)
        row = [f"{colour_error(vae, test):.3f}"]
        t0 = time.perf_counter()
        for step in range(1, a.steps + 1):
            x = torch.stack([flat(tuple(c.tolist())) for c in torch.rand(8, 3, generator=g)])
            loss = F.mse_loss(vae.decode(vae.encode(x).latent_dist.mode()).sample, x)
            opt.zero_grad()
            loss.backward()
            opt.step()
            if step in checkpoints:
                row.append(f"{colour_error(vae, test):.3f}")
        print(f"| {groups} | {base.vae.block_out_channels[0] // groups} | " + " | ".join(row)
              + f" | {time.perf_counter() - t0:.0f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
