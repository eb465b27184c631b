"""Is a method's relief signal or noise? On each real material of ../shared/data/materials,
photographed as `controlmat eval` photographs it, the normal error (cosine distance, as
eval.metrics) of the method's normals with their slopes scaled by a (0 is the flat normal,
1 the method's own), the correlation of its height with the truth's, and of each with the
photo's luminance (does the height follow the colours?), and the correlation with the truth
its height would need to tie the constant 0.5 (eval.metrics.height_correlation_needed: the
metric stretches every height to [0, 1], so a faint relief cannot hedge).

Why: for small slopes the cosine distance is about half the squared slope error, so scaling
a relief whose slopes correlate with the truth's by a small enough a always beats the flat
normal; if no a > 0 does on the mean, the relief's errors outweigh what it gets right (false
relief on flat materials, or relief in the wrong places), not merely its strength. Earlier
measurements (docs/experiments.md) used one-off scripts; this is that measurement.
Run: .venv/bin/python bench/studies/relief_signal.py --method estimator:DIR[,DIR@off,...] [--size 256] [--steps 50]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[2]
MATERIALS = ROOT.parent / "shared" / "data" / "materials"
SCALES = (0.0, 0.25, 0.5, 1.0, 2.0)


def relief_rows(pred, target, photo) -> dict:
    from controlmat.data.procedural.mixes import scale_relief
    from controlmat.eval.metrics import correlation, height_correlation_needed, normal_cosine
    from controlmat.render.tonemap import luminance

    lum = luminance(photo)
    return {"normal": [normal_cosine(dataclasses.replace(pred, normal=scale_relief(pred.normal, a)), target)
                       for a in SCALES],
            "height_truth": correlation(pred.height, target.height),
            "height_needed": height_correlation_needed(pred.height, target.height),
            "height_photo": correlation(pred.height, lum),
            "truth_photo": correlation(target.height, lum)}


def main() -> int:
    from controlmat.eval import report

    ap = argparse.ArgumentParser()
    ap.add_argument("--method", default="heuristic", help="comma-separated, as `controlmat eval --method`")
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--steps", type=int, default=50, help="DDIM steps of a model's captures")
    a = ap.parse_args()
    if not MATERIALS.is_dir():
        print(f"{MATERIALS} is absent: no table (the real materials are not in this checkout)")
        return 0
    (light,), _, names = report.eval_lights()
    folders = sorted(p for p in MATERIALS.iterdir() if p.is_dir())
    targets = {f.name: report.load_target(f, a.size) for f in folders}
    photos = {n: report.input_photo(t, [light]) for n, t in targets.items()}
    print(f"{len(folders)} materials at {a.size} px, photographed under {names[0]} (rotated 45 degrees) with "
          "self-occlusion, as `controlmat eval` does\n")
    for method in a.method.split(","):
        run = report.method_fn(method, a.steps, 0)
        rows = {}
        for n, t in targets.items():
            with torch.no_grad():
                rows[n] = relief_rows(run(photos[n]), t, photos[n])
        print(f"### {report.method_label(method)}\n")
        print("| material | " + " | ".join(f"normal, slopes x {s:g}" for s in SCALES)
              + " | height corr. truth | height corr. needed | height corr. photo | truth corr. photo |")
        print("|---" * (len(SCALES) + 5) + "|")
        for n, r in rows.items():
            print(f"| {n} | " + " | ".join(f"{v:.4f}" for v in r["normal"])
                  + f" | {r['height_truth']:+.2f} | {r['height_needed']:+.2f} | {r['height_photo']:+.2f}"
                  f" | {r['truth_photo']:+.2f} |")
        mean = [sum(r["normal"][i] for r in rows.values()) / len(rows) for i in range(len(SCALES))]
        avg = {k: sum(r[k] for r in rows.values()) / len(rows) for k in ("height_truth", "height_photo", "truth_photo")}
        # the correlation needed is a ratio that runs far past +-1 where the truth's stretched
        # height is lopsided (a mean far from 0.5): the median, not the mean
        avg["height_needed"] = statistics.median(r["height_needed"] for r in rows.values())
        print("| **mean** | " + " | ".join(f"**{v:.4f}**" for v in mean)
              + f" | {avg['height_truth']:+.2f} | median {avg['height_needed']:+.2f} | {avg['height_photo']:+.2f}"
                  f" | {avg['truth_photo']:+.2f} |\n")
        best = min(range(len(SCALES)), key=mean.__getitem__)
        print(f"Best slope scale on the mean: x {SCALES[best]:g} ({mean[best]:.4f}; the flat normal {mean[0]:.4f}).")
        above = sum(r["height_truth"] > r["height_needed"] for r in rows.values())
        print(f"Height: correlated with the truth above what it needs to beat the constant 0.5 on {above} of "
              f"{len(rows)} materials.\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
