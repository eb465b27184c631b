"""Split-sum environment shading against the Monte-Carlo reference (a table).

Relative RMSE over a 12 x 12 bumpy sample for a sweep of roughness and metallic, under
the procedural skies and studio and, where ../shared/data/envmaps exists, its HDRs.
Run: .venv/bin/python bench/render_accuracy.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch

from controlmat.material.maps import MaterialMaps
from controlmat.render.lights import load_environment, procedural_sky, studio
from controlmat.render.shading import render, render_env_reference

ROUGH = (0.1, 0.3, 0.6, 1.0)
METAL = (0.0, 1.0)
ENVMAPS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "envmaps"


def sample(rough: float, metal: float) -> MaterialMaps:
    from controlmat.data.procedural.noise import fbm

    h = fbm(12, 2, 3, generator=torch.Generator().manual_seed(0))[None]
    shape = (1, 12, 12)
    return MaterialMaps.from_maps(torch.full((3, 12, 12), 0.6), height=h,
                                  roughness=torch.full(shape, rough),
                                  metallic=torch.full(shape, metal), depth=0.03)


def main() -> None:
    envs = [("sky, no sun", procedural_sky(64, sun_power=0.0)),
            ("overcast sky, soft sun", procedural_sky(64, sun_elevation=60, overcast=0.9, sun_size=30)),
            ("sky with sun (`sun` rig)", procedural_sky(128, sun_elevation=40, sun_azimuth=200)),
            ("studio rig", studio(128))]
    if ENVMAPS.is_dir():
        envs += [(p.name, load_environment(p)) for p in sorted(ENVMAPS.glob("*.hdr"))]
    else:
        print(f"({ENVMAPS} absent: HDR rows skipped)", file=sys.stderr)
    cols = [f"r{r} {'metal' if m else 'diel.'}" for r in ROUGH for m in METAL]
    print("split-sum vs Monte-Carlo (8192 samples/pixel): relative RMSE")
    print("| environment | " + " | ".join(cols) + " |")
    print("|---" * (len(cols) + 1) + "|")
    for name, env in envs:
        errs = []
        for r in ROUGH:
            for m in METAL:
                mat = sample(r, m)
                fast = render(mat, [env]).double()
                ref = render_env_reference(mat, env, samples=8192, generator=torch.Generator().manual_seed(1))
                errs.append(float(((fast - ref) ** 2).mean().sqrt() / ref.mean()))
        print(f"| {name} | " + " | ".join(f"{100 * e:.1f}%" for e in errs) + " |", flush=True)


if __name__ == "__main__":
    main()
