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

from controlmat.errors import InputError
from controlmat.eval.metrics import ratio_ci95
from controlmat.eval.report import eval_lights, input_photo, load_target, method_fn, only_listed

sys.path.insert(0, str(Path(__file__).parent))
from blend import scores  # noqa: E402 (the studies' shared scoring: map RMSE and the renderings)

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
    folders = sorted(p for p in args.materials.iterdir() if p.is_dir()) if args.materials.is_dir() else []
    try:
        if args.only_file:
            folders = only_listed(folders, args.only_file)
        if not folders:
            raise InputError(f"{args.materials}: no material folders")
    except InputError as e:
        print(e, file=sys.stderr)
        return 2
    names = [f.name for f in folders]
    torch.set_grad_enabled(False)
    light, setups, _ = eval_lights()
    runs = {"default": None, f"steps {args.steps}": args.steps}
    means: dict[str, dict[str, dict]] = {label: {} for label in runs}
    for name, folder in zip(names, folders, strict=True):
        t0 = time.perf_counter()
        target = load_target(folder, args.size)
        photo = input_photo(target, light)
        for label, steps in runs.items():
            per = []
            for seed in range(args.seeds):
                per.append(scores(method_fn("default", steps, seed)(photo), target, setups))
            means[label][name] = {k: sum(float(p[k]) for p in per) / len(per) for k in KEYS}
        print(f"{name}: {time.perf_counter() - t0:.0f} s", flush=True)
        if args.out:
            args.out.write_text(json.dumps(means, indent=1) + "\n")
    (short, long_) = runs
    print(f"\n{len(names)} materials of {args.materials}, {args.size} px, seeds 0-{args.seeds - 1}: the default "
          f"against `--steps {args.steps}` (ratio of the means, 95% paired bootstrap, materials lower)\n")
    print("| map | default | " + f"--steps {args.steps} | ratio |")
    print("|---|---|---|---|")
    for k in KEYS:
        a = [means[short][n][k] for n in names]
        b = [means[long_][n][k] for n in names]
        ci = ratio_ci95(a, b)
        print(f"| {k} | {sum(a) / len(a):.4f} | {sum(b) / len(b):.4f} | {ci['ratio']:.3f} [{ci['lo']:.3f}, "
              f"{ci['hi']:.3f}] {ci['wins']}/{ci['n']} |")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
