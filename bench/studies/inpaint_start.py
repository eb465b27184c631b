"""Tileable captures from a first guess on the validation materials: the seam score and
the border band's sharpness (material.seams) for each `--inpaint-start` (what the capture
inpaints, the tile border band, drawn first from that start), at the model's other
defaults. A capture from a guess at a low start (`--init estimator --start 0.2`) leaves the
band, which the guess hides, too little noise to grow texture; the band's sharpness says
how much of it comes back (about 1 for a texture). Goal: seam at most 1.1, band at least
0.85 on basecolor, normal and height.
Run: .venv/bin/python bench/studies/inpaint_start.py MODEL [--starts none,0.6,1.0] [--limit N]
     [--config key=value,... ...] (other sampling options for every start, as bench/studies/blend.py
     takes them; one row per configuration and start) [--per-material] (each material's seams and
     bands too, to find the ones that fall short) [--input-light env|flash] (the photos lit as
     `controlmat eval` lights them, or by a phone's flash: a point light at a perspective camera
     of 45 degrees, whose hot spot at the photo's centre is where a photo fill puts the border)
The validation photos (rendered as `controlmat eval` renders them), never the evaluation set's.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

from controlmat.eval.metrics import map_rmse
from controlmat.eval.report import eval_lights, input_photo, load_target
from controlmat.models.bundle import load_bundle
from controlmat.pipeline import SamplingOptions, capture
from controlmat.render.lights import FlashLight

sys.path.insert(0, str(Path(__file__).parent))
from blend import parse_config, validation_args, validation_or_exit  # noqa: E402 (the studies' shared pieces)

MAPS = ("basecolor", "normal", "height")
RMSE_MAPS = ("basecolor", "normal", "height", "roughness")
FLASH_FOV = 45.0  # degrees: --input-light flash, a phone's camera
ONE_PASS = 1e-6  # an inpaint start at or below --start: one pass


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("model")
    ap.add_argument("--starts", default="none,0.6,1.0")
    ap.add_argument("--config", action="append", default=None,
                    help="other sampling options, key=value,...; again for another configuration")
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--per-material", action="store_true",
                    help="print each material's seams and bands as it is captured")
    ap.add_argument("--input-light", choices=("env", "flash"), default="env")
    validation_args(ap)
    args = ap.parse_args(argv)
    folders = validation_or_exit(args)
    configs = [parse_config(c) for c in (args.config or [""])]
    bundle = load_bundle(Path(args.model)).channels_last()
    input_light, fov = (eval_lights()[0], None) if args.input_light == "env" else ([FlashLight()], FLASH_FOV)
    starts = [None if s == "none" else float(s) for s in args.starts.split(",")]
    rows: dict = {}
    for folder in folders:
        target = load_target(folder, args.size)
        photo = input_photo(target, input_light, fov=fov)
        for cfg in configs:
            for s in starts:
                named = {"inpaint_start": s if s is not None else "none", **cfg}
                label = ",".join(f"{k}={v}" for k, v in named.items())
                r = rows.setdefault(label, {"seam": {m: [] for m in MAPS}, "band": {m: [] for m in MAPS},
                                            "rmse": {m: [] for m in RMSE_MAPS}, "s": []})
                t0 = time.perf_counter()
                opts = SamplingOptions(**{"size": (args.size, args.size), "seed": 0, "tileable": True,
                                          "inpaint_start": s if s is not None else ONE_PASS, **cfg})
                result = capture(photo, bundle, opts)[0]
                for kind in ("seam", "band"):
                    for m in MAPS:
                        r[kind][m].append(result.meta["tiling"][kind][m])
                err = map_rmse(result.maps, target)
                for m in RMSE_MAPS:
                    r["rmse"][m].append(err[m])
                r["s"].append(time.perf_counter() - t0)
                if args.per_material:
                    t = result.meta["tiling"]
                    print(f"{folder.name} [{label}]: seams " + " / ".join(f"{t['seam'][m]:.2f}" for m in MAPS)
                          + ", bands " + " / ".join(f"{t['band'][m]:.2f}" for m in MAPS), flush=True)
        print(folder.name, flush=True)
    print(f"\nModel: {args.model}; `capture --tileable` at {args.size} px, seed 0, the model's defaults but "
          f"what each row names; {len(folders)} validation materials, lit by {args.input_light}. Seams and bands: means (worst); RMSE "
          "against the material's maps (the whole map, the band included): means.\n")
    print("| configuration | " + " | ".join(f"seam {m}" for m in MAPS) + " | "
          + " | ".join(f"band {m}" for m in MAPS) + " | " + " | ".join(f"RMSE {m}" for m in RMSE_MAPS) + " | s |")
    print("|---" * (2 * len(MAPS) + len(RMSE_MAPS) + 2) + "|")
    for label, r in rows.items():
        seams = [f"{statistics.mean(r['seam'][m]):.2f} ({max(r['seam'][m]):.2f})" for m in MAPS]
        bands = [f"{statistics.mean(r['band'][m]):.2f} ({min(r['band'][m]):.2f})" for m in MAPS]
        errs = [f"{statistics.mean(r['rmse'][m]):.3f}" for m in RMSE_MAPS]
        print(f"| {label} | " + " | ".join(seams + bands + errs) + f" | {statistics.mean(r['s']):.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
