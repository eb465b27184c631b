"""The shipped capture against the same capture with more sampler steps, under `controlmat
eval`'s photos, lights and metrics: does the default's short schedule (DDIM's last 10 of 50
steps from 0.2 T) lose anything against 50 steps over the same interval (`--steps 250`)?
Each material is captured at seeds 0 .. N - 1 by both, scored by the mean over the seeds,
and the means over the materials are compared, with the paired bootstrap interval of
`controlmat eval`. Goal (issue "interactive captures"): within 2% of the longer schedule.
Run: .venv/bin/python bench/studies/steps.py MATERIALS [--only-file val.txt] [--steps 250]
     [--seeds 3] [--size 512] [--out FILE.json]
For example the validation materials (../shared/data/train_materials --only-file val.txt)
and the evaluation set (../shared/data/materials): this study chooses nothing, it checks.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

from controlmat.eval.metrics import map_rmse, ratio_ci95, rerender_rmse
from controlmat.eval.report import eval_lights, input_photo, load_target, method_fn

KEYS = ("renderings", "basecolor", "normal", "height", "roughness")


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("materials", type=Path)
    ap.add_argument("--only-file", default=None, help="the materials to use, one a line (beside MATERIALS)")
    ap.add_argument("--steps", type=int, default=250, help="the longer schedule's --steps (default 250: 50 steps from 0.2 T)")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--out", type=Path, default=None, help="write the per-material scores here (JSON)")
    args = ap.parse_args(argv)
    if args.only_file:
        listed = Path(args.only_file) if Path(args.only_file).exists() else args.materials / args.only_file
        names = [line.strip() for line in listed.read_text().splitlines() if line.strip()]
    else:
        names = sorted(p.name for p in args.materials.iterdir() if p.is_dir())
    if not names:
        print(f"{args.materials}: no materials", file=sys.stderr)
        return 2
    torch.set_grad_enabled(False)
    light, setups, _ = eval_lights()
    runs = {"default": None, f"steps {args.steps}": args.steps}
    scores: dict[str, dict[str, dict]] = {label: {} for label in runs}
    for name in names:
        t0 = time.perf_counter()
        target = load_target(args.materials / name, args.size)
        photo = input_photo(target, light)
        for label, steps in runs.items():
            per = []
            for seed in range(args.seeds):
                maps = method_fn("default", steps, seed)(photo)
                s = map_rmse(maps, target)
                s["renderings"] = rerender_rmse(maps, target, setups)["mean"]
                per.append(s)
            scores[label][name] = {k: sum(float(p[k]) for p in per) / len(per) for k in KEYS}
        print(f"{name}: {time.perf_counter() - t0:.0f} s", flush=True)
        if args.out:
            args.out.write_text(json.dumps(scores, indent=1) + "\n")
    (short, long_) = runs
    print(f"\n{len(names)} materials of {args.materials}, {args.size} px, seeds 0-{args.seeds - 1}: the default "
          f"against `--steps {args.steps}` (ratio of the means, 95% paired bootstrap, materials lower)\n")
    print("| map | default | " + f"--steps {args.steps} | ratio |")
    print("|---|---|---|---|")
    for k in KEYS:
        a = [scores[short][n][k] for n in names]
        b = [scores[long_][n][k] for n in names]
        ci = ratio_ci95(a, b)
        print(f"| {k} | {sum(a) / len(a):.4f} | {sum(b) / len(b):.4f} | {ci['ratio']:.3f} [{ci['lo']:.3f}, "
              f"{ci['hi']:.3f}] {ci['wins']}/{ci['n']} |")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
