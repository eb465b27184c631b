"""Which map's error costs the renderings most, and is it the level or the layout?

For each real material (../shared/data/materials) the model (the shipped one, or --model
DIR) captures the photo `controlmat eval` renders; then the renderings RMSE (the same lights
and exposure as `controlmat eval`) is measured again with one predicted map at a time
replaced:

- "true X": the ground truth's X (for the normal, the truth's normal and height together);
  the drop from the capture's RMSE is what X's error costs.
- "X level": the predicted X shifted so its mean is the truth's (clamped to the map's
  range), its layout kept; the drop is the share of X's cost that is the overall level.
- "trivial, true basecolor": the trivial baseline (flat normal, roughness 0.5, no metal)
  with the truth's basecolor, against "true basecolor": do the captured normal, roughness
  and metalness beat those constants once the basecolor is right?

One table per capture colour anchoring (--colours; all from the same captures), then the
mean roughness and metalness of the captures and the truths.
Run: .venv/bin/python bench/studies/attribution.py [--model DIR] [--size 512] [--steps 50] [--colours off,mean]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[2]
MATERIALS = ROOT.parent / "shared" / "data" / "materials"
SWAPPED = ("basecolor", "normal", "roughness", "metallic")


def with_true(pred, target, name: str):
    """``pred`` with its ``name`` map taken from ``target`` (normal: normal and height)."""
    if name == "normal":
        return dataclasses.replace(pred, normal=target.normal, height=target.height)
    return dataclasses.replace(pred, **{name: getattr(target, name)})


def with_true_level(pred, target, name: str):
    """``pred`` with its ``name`` map shifted to the truth's mean, its layout kept."""
    p, t = getattr(pred, name), getattr(target, name)
    shift = t.mean(dim=(-2, -1), keepdim=True) - p.mean(dim=(-2, -1), keepdim=True)
    return dataclasses.replace(pred, **{name: (p + shift).clamp(0, 1)})


def main() -> int:
    from controlmat.eval.metrics import rerender_rmse
    from controlmat.eval.report import eval_lights, input_photo, load_target, method_fn
    from controlmat.models.shipped import SHIPPED

    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default=None)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--colours", default="off,mean",
                    help="capture colour anchorings (off|mean|local), each a table from the same captures")
    a = ap.parse_args()
    if not MATERIALS.is_dir():
        print(f"{MATERIALS} is absent: no attribution table (the real materials are not in this checkout)")
        return 0
    model = a.model or str(SHIPPED)
    colours = [c.strip() for c in a.colours.split(",")]
    runs = {c: method_fn(f"{model}@{c}", a.steps, 0) for c in colours}  # one capture per photo, shared
    trivial = method_fn("trivial", a.steps, 0)
    input_light, setups, _ = eval_lights()
    cols = ["capture", *(f"true {n}" for n in SWAPPED), "basecolor level", "roughness level", "trivial",
            "trivial, true basecolor"]
    rows: dict[str, dict[str, list[float]]] = {c: {} for c in colours}
    levels = {}
    for folder in sorted(p for p in MATERIALS.iterdir() if p.is_dir()):
        target = load_target(folder, a.size)
        photo = input_photo(target, input_light)
        with torch.no_grad():
            plain = trivial(photo)  # the same for every colour anchoring: rendered once
            baseline = [rerender_rmse(v, target, setups)["mean"] for v in (plain, with_true(plain, target, "basecolor"))]
            for c, run in runs.items():
                pred = run(photo)  # the anchorings share one capture and differ in the basecolor only
                variants = [pred, *(with_true(pred, target, n) for n in SWAPPED),
                            with_true_level(pred, target, "basecolor"), with_true_level(pred, target, "roughness")]
                rows[c][folder.name] = [rerender_rmse(v, target, setups)["mean"] for v in variants] + baseline
                print(f"  {folder.name} ({c}): " + " ".join(f"{x:.3f}" for x in rows[c][folder.name]),
                      file=sys.stderr, flush=True)
        levels[folder.name] = [float(x.mean()) for x in (pred.roughness, target.roughness, pred.metallic, target.metallic)]
    for c in colours:
        n = len(rows[c])
        print(f"Renderings RMSE of {'the shipped model' if a.model is None else Path(model).name} (colour {c}) on {n} real materials at {a.size} px, "
              f"{a.steps} steps, seed 0, with one predicted map replaced:\n")
        print("| material | " + " | ".join(cols) + " |")
        print("|---" * (len(cols) + 1) + "|")
        for name, r in rows[c].items():
            print(f"| {name} | " + " | ".join(f"{x:.3f}" for x in r) + " |")
        means = [sum(r[i] for r in rows[c].values()) / n for i in range(len(cols))]
        print("| **mean** | " + " | ".join(f"**{x:.3f}**" for x in means) + " |\n")
    print("Mean levels of the captures and the truths:\n")
    print("| material | roughness (capture) | roughness (truth) | metallic (capture) | metallic (truth) |")
    print("|---|---|---|---|---|")
    for name, v in levels.items():
        print(f"| {name} | " + " | ".join(f"{x:.2f}" for x in v) + " |")
    return 0

if __name__ == "__main__":
    sys.exit(main())
