"""Quality of the shipped model (or --model DIR) against the trivial and heuristic
baselines on the real materials of ../shared/data/materials, with `controlmat eval`:
photos rendered under an environment map held out from training, re-renders under four
lights training never saw, at --size (512 by default, the paper's). Prints the table of
means with the paper's Table 1 beside it, and the per-material renderings RMSE.
With --colours off,mean the model is scored with each capture colour anchoring (from the
same captures; material.colour), each also in the ratios to the trivial and heuristic baselines,
with 95% paired bootstrap intervals over the materials (eval.metrics.ratio_ci95).
Run: .venv/bin/python bench/quality.py [--size 512] [--steps 50] [--model DIR] [--colours off,mean] [--out DIR]
     [--tables-from DIR: the tables of an earlier --out, nothing run]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MATERIALS = ROOT.parent / "shared" / "data" / "materials"
KEYS = ("renderings", "basecolor", "normal", "height", "roughness", "metallic", "ssim_renderings", "flip_renderings")


def main() -> int:
    from controlmat.eval.metrics import ratio_verdict
    from controlmat.eval.report import (
        PAPER_TABLE1,
        RATIO_KEYS,
        baseline_ratios,
        compare,
        method_label,
        ratio_cell,
    )
    from controlmat.models.shipped import SHIPPED

    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--model", default=None)
    ap.add_argument("--out", default=None, help="keep the reports here (default: a temporary folder)")
    ap.add_argument("--colours", default=None,
                    help="capture colour anchorings to score, e.g. off,mean,local (default: the model's recommended)")
    ap.add_argument("--tables-from", default=None, metavar="DIR",
                    help="print the tables of an earlier run's --out folder (same --model and --colours), running nothing")
    a = ap.parse_args()
    if not MATERIALS.is_dir():
        print(f"{MATERIALS} is absent: no quality table (the real materials are not in this checkout)")
        return 0
    model = a.model or str(SHIPPED)
    variants = [f"{model}@{c.strip()}" for c in a.colours.split(",")] if a.colours else [model]
    methods = [*variants, "trivial", "heuristic"]
    if a.tables_from:  # the reports of an earlier run with the same methods: its tables again, nothing run
        folder = Path(a.tables_from)
        missing = [m for m in methods if not (folder / method_label(m) / "metrics.json").is_file()]
        if missing:
            ap.error(f"{folder}: no report of {', '.join(missing)} (give the --model and --colours of that run)")
        rs = {method_label(m): json.loads((folder / method_label(m) / "metrics.json").read_text()) for m in methods}
    else:
        with tempfile.TemporaryDirectory() as d:
            out = Path(a.out) if a.out else Path(d) / "cmp"
            rs = compare(MATERIALS, methods, out, size=a.size, steps=a.steps, seed=0, overwrite=True,
                         progress=lambda name, s: print(f"  {name}: renderings {s['renderings']:.3f}", file=sys.stderr,
                                                        flush=True))
    label = method_label(variants[0])
    print(f"{len(rs[label]['materials'])} materials at {a.size} px, {a.steps} DDIM steps, seed 0; lights: "
          + ", ".join(rs[label]["lights"]) + "; input photos under the first, rotated 45 degrees, the relief "
          "shadowing itself (since 2026-12-20).\n")
    print("| method | " + " | ".join(KEYS) + " |")
    print("|---" * (len(KEYS) + 1) + "|")
    who = "shipped" if a.model is None else method_label(model)
    names = {method_label(v): f"controlmat ({who}{', colour ' + v.rpartition('@')[2] if '@' in v else ''})"
             for v in variants}
    names.update(trivial="trivial", heuristic="heuristic")
    for k, r in rs.items():
        print(f"| {names.get(k, k)} | " + " | ".join(f"{r['mean'][key]:.3f}" for key in KEYS) + " |")
    print("| paper (Table 1, its synthetic test set; scale only) | "
          + " | ".join(f"{PAPER_TABLE1[k]:.3f}" if k in PAPER_TABLE1 else "" for k in KEYS) + " |")
    ratios = baseline_ratios(rs)
    for v in variants:
        for base, cells in ratios[method_label(v)].items():
            print(f"\n{names[method_label(v)]} against the {base} baseline (ratio of the means, lower is better; "
                  "95% paired bootstrap interval over the materials; materials where it is the lower): "
                  + "; ".join(f"{k} {ratio_cell(cells[k])} ({ratio_verdict(cells[k])})" for k in RATIO_KEYS))
    print("\n| material | " + " | ".join(names.get(k, k) for k in rs) + " |  (renderings RMSE)")
    print("|---" * (len(rs) + 1) + "|")
    for mat in rs[label]["materials"]:
        print(f"| {mat} | " + " | ".join(f"{rs[k]['materials'][mat]['renderings']:.3f}" for k in rs) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
