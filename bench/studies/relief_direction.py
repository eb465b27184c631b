"""Can a photo tell a raised relief from a sunk one? Each real material of
../shared/data/materials is photographed as `controlmat eval` photographs it (the
evaluation's input light), then with its relief turned inside out (data.datasets.
flip_relief), under the same light and under the light turned 180 degrees about the plane's
normal; RMS differences of the displayed photos, with and without the relief's own shadows
(render/occlusion.py). Shaded by its normals alone, the inside-out relief under the turned
light is the same photo: with training's lights drawn at any azimuth, the direction is then
not in the photos at all.
Run: .venv/bin/python bench/studies/relief_direction.py [--size 256]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
MATERIALS = ROOT.parent / "shared" / "data" / "materials"


def main() -> int:
    from controlmat.data.datasets import flip_relief
    from controlmat.eval.report import eval_lights, input_photo, load_target

    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=256)
    a = ap.parse_args()
    if not MATERIALS.is_dir():
        print(f"{MATERIALS} is absent: no table (the real materials are not in this checkout)")
        return 0
    (light,), _, names = eval_lights()
    turned = light.rotated(180)
    cols = ("flipped", "flipped, light turned 180")

    def rms(x, y) -> float:
        return float(((x - y) ** 2).mean().sqrt())

    rows = {}
    for folder in sorted(p for p in MATERIALS.iterdir() if p.is_dir()):
        target = load_target(folder, a.size)
        inside_out = flip_relief(target)
        row = []
        for occluded in (False, True):
            photo = input_photo(target, [light], self_occlusion=occluded)
            row += [rms(photo, input_photo(inside_out, [light], self_occlusion=occluded)),
                    rms(photo, input_photo(inside_out, [turned], self_occlusion=occluded))]
        rows[folder.name] = row
    print(f"{len(rows)} materials at {a.size} px under {names[0]} (rotated 45 degrees, the evaluation's input light); "
          "RMS difference of the displayed photos from the material's own photo\n")
    print("| material | " + " | ".join(f"{c}, normals only" for c in cols) + " | "
          + " | ".join(f"{c}, self-occlusion" for c in cols) + " |")
    print("|---" * 5 + "|")
    for name, row in [*rows.items(), ("**mean**", [sum(c) / len(rows) for c in zip(*rows.values(), strict=True)])]:
        print(f"| {name} | " + " | ".join(f"{v:.4f}" for v in row) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
