"""How unevenly lit are the validation photos (material.lighting.light_unevenness), under the
evaluation's environment light (orthographic, as `controlmat eval` photographs them) and
under a flash at a 50-degree perspective camera (as `bench/studies/blend.py --input-light
flash`)? ``--even-light auto`` evens a photo at or above material.lighting.AUTO_UNEVENNESS;
the threshold is chosen here, between the two. ``--photos DIR`` also lists a folder's photos
(for information: a default is never chosen on the evaluation photos).
What evening does to a capture's maps is measured by
`bench/studies/blend.py MODEL OUT --weights 0 --config even_light=off --config even_light=on
[--input-light flash]`, then bench/ratios.py.
Run: .venv/bin/python bench/studies/even_light.py [--photos DIR] [--size 512] [--limit N]
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from blend import validation_args, validation_or_exit  # noqa: E402

from controlmat.eval.report import eval_lights, input_photo, load_target  # noqa: E402
from controlmat.material.io import load_photo  # noqa: E402
from controlmat.material.lighting import AUTO_UNEVENNESS, light_unevenness  # noqa: E402
from controlmat.render.lights import FlashLight  # noqa: E402


def summary(name: str, values: list[float]) -> str:
    above = sum(v >= AUTO_UNEVENNESS for v in values)
    return (f"| {name} | {len(values)} | {min(values):.3f} | {statistics.median(values):.3f} | {max(values):.3f} "
            f"| {above} |")


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--photos", default=None, help="also list the photos of this folder")
    validation_args(ap)
    args = ap.parse_args(argv)
    folders = validation_or_exit(args)
    light, _, _ = eval_lights()
    rows: dict[str, list[float]] = {"validation, environment light": [], "validation, flash (50 deg)": []}
    for folder in folders:
        target = load_target(folder, args.size)
        env = light_unevenness(input_photo(target, light))
        flash = light_unevenness(input_photo(target, [FlashLight()], fov=50.0))
        rows["validation, environment light"].append(env)
        rows["validation, flash (50 deg)"].append(flash)
        print(f"{folder.name}: environment {env:.3f}, flash {flash:.3f}", flush=True)
    if args.photos:
        files = sorted(p for p in Path(args.photos).glob("*") if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
        rows[args.photos] = []
        for f in files:
            rows[args.photos].append(light_unevenness(load_photo(f)))
            print(f"{f.name}: {rows[args.photos][-1]:.3f}")
    print(f"\nbroad log-luminance sd (material.lighting.light_unevenness); auto evens at >= {AUTO_UNEVENNESS}\n")
    print("| photos | n | min | median | max | evened by auto |")
    print("|---|---|---|---|---|---|")
    for name, values in rows.items():
        if values:
            print(summary(name, values))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
