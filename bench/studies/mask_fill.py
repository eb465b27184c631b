"""Inpainting a highlight under a mask on the validation materials: each photo (rendered as
`controlmat eval` renders them) gets a white highlight painted in, a disc of a tenth of the
side at a seeded place, and is captured with that disc as the mask. Scores, per
configuration: the basecolor's RMSE against the material's inside the disc and in the ring
around it (out to three radii), and the step in mean luminance from the ring to the disc
(0 = the disc's basecolor is as bright as the material around it; the highlight itself
steps far above it). Goal: a small step and an inside RMSE near the ring's.
Run: .venv/bin/python bench/studies/mask_fill.py MODEL [--config key=value,... ...] [--size 256]
     [--limit N] (one row per configuration; e.g. --config inpaint_start=0.4 --config inpaint_start=0.8)
The validation photos, never the evaluation set's.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

import torch

from controlmat.eval.report import eval_lights, input_photo, load_target
from controlmat.models.bundle import load_bundle
from controlmat.pipeline import SamplingOptions, capture
from controlmat.render.tonemap import luminance

sys.path.insert(0, str(Path(__file__).parent))
from blend import parse_config, validation_args, validation_or_exit  # noqa: E402 (the studies' shared pieces)

RADIUS = 0.1  # of the side


def disc(h: int, w: int, cy: float, cx: float, r: float) -> torch.Tensor:
    yy, xx = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
    return ((yy - cy) ** 2 + (xx - cx) ** 2) <= r * r


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("model")
    ap.add_argument("--config", action="append", default=None,
                    help="sampling options, key=value,...; again for another configuration")
    ap.add_argument("--size", type=int, default=256)
    validation_args(ap)
    args = ap.parse_args(argv)
    folders = validation_or_exit(args)
    configs = [parse_config(c) for c in (args.config or [""])]
    labels = [",".join(f"{k}={v}" for k, v in c.items()) or "the model's defaults" for c in configs]
    bundle = load_bundle(Path(args.model)).channels_last()
    input_light, _, _ = eval_lights()
    g = torch.Generator().manual_seed(0)
    n = args.size
    rows = {label: {"in": [], "ring": [], "step": []} for label in labels}
    truth_steps = []
    for folder in folders:
        target = load_target(folder, n)
        photo = input_photo(target, input_light)
        r = RADIUS * n
        cy, cx = (r + torch.rand(2, generator=g) * (n - 2 * r)).tolist()
        spot = disc(n, n, cy, cx, r)
        ring = disc(n, n, cy, cx, 3 * r) & ~spot
        painted = torch.where(spot, torch.ones(3, 1, 1), photo)
        truth = target.basecolor
        lum_true = luminance(truth)[0]
        truth_steps.append(abs(float(lum_true[spot].mean() - lum_true[ring].mean())))
        for cfg, label in zip(configs, labels, strict=True):
            opts = SamplingOptions(**{"size": (n, n), "seed": 0, **cfg})
            base = capture(painted, bundle, opts, mask=spot.float())[0].maps.basecolor
            err = (base - truth).pow(2).mean(0)
            row = rows[label]
            row["in"].append(float(err[spot].mean().sqrt()))
            row["ring"].append(float(err[ring].mean().sqrt()))
            lum = luminance(base)[0]
            row["step"].append(abs(float(lum[spot].mean() - lum[ring].mean())))
        print(folder.name, flush=True)
    print(f"\nModel: {args.model}; `capture --mask` of a painted highlight (a disc of {RADIUS:g} of the side) at "
          f"{n} px, seed 0; {len(folders)} validation materials. Means (worst).\n")
    print("| configuration | basecolor RMSE inside | in the ring | luminance step, ring to disc |")
    print("|---|---|---|---|")
    for label, row in rows.items():
        print(f"| {label} | {statistics.mean(row['in']):.3f} ({max(row['in']):.3f}) | "
              f"{statistics.mean(row['ring']):.3f} | {statistics.mean(row['step']):.3f} ({max(row['step']):.3f}) |")
    print(f"\nThe truths' own step from the ring to the disc: {statistics.mean(truth_steps):.3f} "
          f"(at most {max(truth_steps):.3f}).")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
