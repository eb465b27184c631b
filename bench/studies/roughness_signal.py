"""Can a photo tell the roughness? Each real material of ../shared/data/materials is
photographed under the evaluation's input light with its roughness set to 0.2 and to 0.8
(all else kept), by the evaluation's orthographic camera and by perspective cameras like
those of training's photos (data/photos.py draws fields of view of 25-60 degrees). Two
figures per camera:

- change: RMS difference of the two displayed photos, in 8-bit levels;
- unexplained: the share of the linear photos' difference that is left once the best
  basecolor change the same at every pixel has been allowed for (per channel, the linear
  photo at 0.8 fitted as an affine function of the one at 0.2); 0 when a uniform recolouring
  makes the same photo, 1 when none helps.

Why: seen straight down by an orthographic camera, every point of a flat plane looks in
the same direction, so under an environment light roughness only adds a constant to each
channel of the linear photo; a basecolor change makes that exact same photo (the physics
test tests/render/test_roughness_identity.py). There, no method can read the roughness from
the photo: the least-squares guess is the prior's mean. A perspective camera sees the
environment's reflection move across the image, sharp on a smooth material and blurred on
a rough one, as a phone's or a DSLR's photo does.
Run: .venv/bin/python bench/studies/roughness_signal.py [--size 256] [--fovs 25,40,60]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[2]
MATERIALS = ROOT.parent / "shared" / "data" / "materials"
LEVELS = (0.2, 0.8)


def affine_residual(y: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """y (3, H, W) less its least-squares fit s_c x_c + o_c, channel by channel."""
    xc = x - x.mean(dim=(-2, -1), keepdim=True)
    yc = y - y.mean(dim=(-2, -1), keepdim=True)
    s = (xc * yc).sum(dim=(-2, -1), keepdim=True) / (xc * xc).sum(dim=(-2, -1), keepdim=True).clamp_min(1e-20)
    return yc - s * xc


def signal(target, light, camera) -> tuple[float, float]:
    """(change in 8-bit levels of the displayed photo, unexplained share of the linear one)."""
    from controlmat.render.shading import render
    from controlmat.render.tonemap import to_display

    lin = [render(dataclasses.replace(target, roughness=torch.full_like(target.roughness, r)), [light],
                  camera, self_occlusion=True) for r in LEVELS]
    shown = [to_display(x) for x in lin]
    change = float(((shown[1] - shown[0]) ** 2).mean().sqrt()) * 255
    diff = float(((lin[1] - lin[0]) ** 2).mean().sqrt())
    left = float((affine_residual(lin[1], lin[0]) ** 2).mean().sqrt())
    return change, left / diff if diff > 0 else 0.0


def main() -> int:
    from controlmat.eval.report import eval_lights, input_camera, load_target

    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--fovs", default="25,40,60", help="perspective fields of view, degrees")
    a = ap.parse_args()
    if not MATERIALS.is_dir():
        print(f"{MATERIALS} is absent: no table (the real materials are not in this checkout)")
        return 0
    (light,), _, names = eval_lights()
    cameras = {"orthographic (eval)": input_camera(None)}  # the cameras of `controlmat eval [--input-fov F]`
    cameras.update({f"fov {f}": input_camera(float(f)) for f in a.fovs.split(",")})
    rows = {}
    with torch.no_grad():
        for folder in sorted(p for p in MATERIALS.iterdir() if p.is_dir()):
            target = load_target(folder, a.size)
            rows[folder.name] = [v for cam in cameras.values() for v in signal(target, light, cam)]
    print(f"{len(rows)} materials at {a.size} px under {names[0]} (rotated 45 degrees, the evaluation's input light), "
          f"self-occlusion; roughness {LEVELS[0]} against {LEVELS[1]}: the RMS change of the displayed photo in 8-bit "
          "levels, and the share of the linear change that no uniform recolouring explains\n")
    print("| material | " + " | ".join(f"{c}: change | {c}: unexplained" for c in cameras) + " |")
    print("|---" * (1 + 2 * len(cameras)) + "|")
    mean = [sum(c) / len(rows) for c in zip(*rows.values(), strict=True)]
    for name, row in [*rows.items(), ("**mean**", mean)]:
        print(f"| {name} | " + " | ".join(f"{v:.2f}" for v in row) + " |")
    ortho = [r[1] for r in rows.values()]
    print(f"\northographic: the unexplained share is below 0.1 on {sum(v < 0.1 for v in ortho)} of {len(ortho)} materials")
    return 0


if __name__ == "__main__":
    sys.exit(main())
