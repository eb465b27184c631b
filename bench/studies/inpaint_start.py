"""Tileable captures from a first guess on the validation materials: the seam score and
the border band's sharpness (material.seams) for each `--inpaint-start` (what the capture
inpaints, the tile border band, drawn first from that start), at the model's other
defaults. A capture from a guess at a low start (`--init estimator --start 0.2`) leaves the
band, which the guess hides, too little noise to grow texture; the band's sharpness says
how much of it comes back (about 1 for a texture). Goal: seam at most 1.1, band at least
0.85 on basecolor, normal and height.
Run: .venv/bin/python bench/studies/inpaint_start.py MODEL [--starts none,0.6,1.0] [--limit N]
     [--config key=value,...] (other sampling options for every start, as bench/studies/blend.py takes them)
The validation photos (rendered as `controlmat eval` renders them), never the evaluation set's.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

from controlmat.eval.report import eval_lights, input_photo, load_target
from controlmat.models.bundle import load_bundle
from controlmat.pipeline import SamplingOptions, capture

sys.path.insert(0, str(Path(__file__).parent))
from blend import parse_config, validation_args, validation_or_exit  # noqa: E402 (the studies' shared pieces)

MAPS = ("basecolor", "normal", "height")
ONE_PASS = 1e-6  # an inpaint start at or below --start: one pass


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("model")
    ap.add_argument("--starts", default="none,0.6,1.0")
    ap.add_argument("--config", default="", help="other sampling options, key=value,...")
    ap.add_argument("--size", type=int, default=512)
    validation_args(ap)
    args = ap.parse_args(argv)
    folders = validation_or_exit(args)
    extra = parse_config(args.config)
    bundle = load_bundle(Path(args.model)).channels_last()
    input_light, _, _ = eval_lights()
    starts = [None if s == "none" else float(s) for s in args.starts.split(",")]
    rows: dict = {s: {"seam": {m: [] for m in MAPS}, "band": {m: [] for m in MAPS}, "s": []} for s in starts}
    for folder in folders:
        photo = input_photo(load_target(folder, args.size), input_light)
        for s in starts:
            t0 = time.perf_counter()
            opts = SamplingOptions(size=(args.size, args.size), seed=0, tileable=True,
                                   inpaint_start=s if s is not None else ONE_PASS, **extra)
            tiling = capture(photo, bundle, opts)[0].meta["tiling"]
            for kind in ("seam", "band"):
                for m in MAPS:
                    rows[s][kind][m].append(tiling[kind][m])
            rows[s]["s"].append(time.perf_counter() - t0)
        print(folder.name, flush=True)
    print(f"\nModel: {args.model}; `capture --tileable` at {args.size} px, seed 0, the model's defaults but "
          f"--inpaint-start{' and ' + args.config if args.config else ''}; {len(folders)} validation materials. "
          "Means (worst).\n")
    print("| --inpaint-start | " + " | ".join(f"seam {m}" for m in MAPS) + " | "
          + " | ".join(f"band {m}" for m in MAPS) + " | s |")
    print("|---" * (2 * len(MAPS) + 2) + "|")
    for s, r in rows.items():
        seams = [f"{statistics.mean(r['seam'][m]):.2f} ({max(r['seam'][m]):.2f})" for m in MAPS]
        bands = [f"{statistics.mean(r['band'][m]):.2f} ({min(r['band'][m]):.2f})" for m in MAPS]
        print(f"| {s if s is not None else 'one pass'} | " + " | ".join(seams + bands)
              + f" | {statistics.mean(r['s']):.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
