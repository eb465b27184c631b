"""How strongly a capture should draw its relief and its roughness, on the validation
materials: one capture per material with the model's recommended sampling, then its relief
flattened (normal slopes and height spread scaled by a factor, material.strength) and its
roughness pulled towards the constant 0.5 of the trivial baseline, at several factors, each
scored with `controlmat eval`'s photos, lights and metrics. Each variant is written as
OUT/NAME/metrics.json for bench/ratios.py (the trivial baseline beside them as
OUT/trivial); the captures are kept as OUT/maps/NAME.safetensors, so a second run with
other factors captures nothing.

A map that is only weakly correlated with the truth scores better drawn fainter: the
least-squares factor of a guess g around a constant c is cov(g - c, t - c) / var(g - c).
The height is scored after stretching to [0, 1], so its spread cannot be hedged this way:
it is reported, for the record, with its correlation to the truth and the correlation it
would need to tie the constant (eval.metrics.height_correlation_needed).

Run: .venv/bin/python bench/studies/strength.py MODEL OUT [--relief 1,0.75,0.5,0.25]
     [--roughness 1,0.75,0.5,0.25] [--size 512] [--seed 0] [--input-light flash]
Only the validation materials (../shared/data/train_materials/val.txt): a choice made here
becomes a default, and defaults are never chosen on the evaluation set.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

sys.path.insert(0, str(Path(__file__).resolve().parent))

from blend import Runs, scores, validation_args, validation_or_exit  # noqa: E402

from controlmat.baselines import trivial  # noqa: E402
from controlmat.eval.metrics import correlation, height_correlation_needed  # noqa: E402
from controlmat.eval.report import eval_lights, input_photo, load_target  # noqa: E402
from controlmat.material.maps import MaterialMaps  # noqa: E402
from controlmat.material.strength import photo_height, with_strength  # noqa: E402
from controlmat.models.bundle import load_bundle  # noqa: E402
from controlmat.pipeline import SamplingOptions, capture  # noqa: E402
from controlmat.render.lights import FlashLight  # noqa: E402


def cached_capture(path: Path, photo: torch.Tensor, bundle, size: int, seed: int) -> MaterialMaps:
    """The capture of ``photo`` with the model's recommended sampling, at neutral strength
    (relief 1, roughness 1), from ``path`` when it is there."""
    if path.is_file():
        return MaterialMaps.from_tensor(load_file(path)["maps"])
    opts = SamplingOptions(size=(size, size), seed=seed, relief=1.0, roughness_strength=1.0)
    maps = capture(photo, bundle, opts)[0].maps
    path.parent.mkdir(parents=True, exist_ok=True)
    save_file({"maps": maps.to_tensor().contiguous()}, str(path))
    return maps


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("model")
    ap.add_argument("out")
    ap.add_argument("--relief", default="1,0.75,0.5,0.25")
    ap.add_argument("--roughness", default="1,0.75,0.5,0.25")
    ap.add_argument("--photo-height", default="0", help="weights of the photo's brightness in the height")
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--input-light", choices=["eval", "flash"], default="eval")
    validation_args(ap)
    args = ap.parse_args(argv)
    folders = validation_or_exit(args)
    bundle = load_bundle(Path(args.model)).channels_last()
    reliefs = [float(x) for x in args.relief.split(",")]
    roughs = [float(x) for x in args.roughness.split(",")]
    lums = [float(x) for x in args.photo_height.split(",")]
    input_light, setups, names = eval_lights()
    fov = None
    if args.input_light == "flash":
        input_light, fov = [FlashLight()], 50.0
    out = Path(args.out)
    runs = Runs(size=args.size, lights=names, self_occlusion=True, input_light=args.input_light, input_fov=fov)
    record = runs.record
    heights: list[tuple[float, float]] = []

    for folder in folders:
        t0 = time.perf_counter()
        target = load_target(folder, args.size)
        photo = input_photo(target, input_light, fov=fov)
        record("trivial", folder.name, scores(trivial(photo), target, setups))
        maps = cached_capture(out / "maps" / f"{folder.name}-{args.input_light}-s{args.seed}.safetensors",
                              photo, bundle, args.size, args.seed)
        heights.append((correlation(maps.height, target.height),
                        height_correlation_needed(maps.height, target.height)))
        for w in lums:
            lifted = replace(maps, height=photo_height(maps.height, photo, w))
            for a in reliefs:
                for b in roughs:
                    name = f"relief={a};roughness={b}" + (f";photo_height={w}" if len(lums) > 1 or w else "")
                    record(name, folder.name, scores(with_strength(lifted, relief=a, roughness=b), target, setups))
        print(f"{folder.name}: {time.perf_counter() - t0:.0f} s; height correlation {heights[-1][0]:.2f}, "
              f"needed {heights[-1][1]:.2f}", flush=True)
    runs.write(out)
    r = [h[0] for h in heights]
    need = [h[1] for h in heights if h[1] != float("inf")]
    print(f"height correlation with the truth: median {statistics.median(r):.2f}; needed to tie the "
          f"constant: median {statistics.median(need):.2f}; above it on {sum(a > b for a, b in heights)} "
          f"of {len(heights)}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
