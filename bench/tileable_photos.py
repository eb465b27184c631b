"""Tileable captures of real photographs: for each photo in ../shared/data/photos, a
`capture --tileable` at the model's default settings, and per map (basecolor, normal,
height) the 2x2 tiling's seam score (1.0 = no step at the tile border) and the border
band's sharpness (material.seams.band_sharpness: the detail in the regenerated 1/16 band
against the rest; 1.0 = as much, a blurred band 0.5-0.6). A seam score alone calls a
blurred band seamless; the two together say whether the border is both continuous and
textured. Goal: seam at most 1.1, band at least 0.85 on each map.
Run: .venv/bin/python bench/tileable_photos.py [--size 512] [--model DIR] [--photos DIR]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch

PHOTOS = Path(__file__).resolve().parents[2] / "shared" / "data" / "photos"
MAPS = ("basecolor", "normal", "height")


def main() -> None:
    from controlmat.material.io import load_photo
    from controlmat.models.bundle import load_bundle
    from controlmat.models.shipped import default_model_dir
    from controlmat.pipeline import SamplingOptions, capture

    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--model", default=None)
    ap.add_argument("--photos", default=str(PHOTOS))
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    files = sorted(p for p in Path(a.photos).glob("*") if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
    if not files:
        raise SystemExit(f"{a.photos}: no photos (../shared/data is absent?); nothing measured")
    torch.set_grad_enabled(False)
    bundle = load_bundle(a.model or default_model_dir())
    print(f"Model: {a.model or 'shipped'}; `capture --tileable` at {a.size} px, the model's default sampling, "
          f"seed {a.seed}; {len(files)} photos from {a.photos}.\n")
    print("| photo | seam basecolor | seam normal | seam height | band basecolor | band normal | band height | s |")
    print("|---|---|---|---|---|---|---|---|")
    seams, bands = {m: [] for m in MAPS}, {m: [] for m in MAPS}
    for f in files:
        t = time.perf_counter()
        r = capture(load_photo(f), bundle, SamplingOptions(size=(a.size, a.size), seed=a.seed, tileable=True))[0]
        scores = r.meta["tiling"]
        for m in MAPS:
            seams[m].append(scores["seam"][m])
            bands[m].append(scores["band"][m])
        cells = [f"{scores['seam'][m]:.2f}" for m in MAPS] + [f"{scores['band'][m]:.2f}" for m in MAPS]
        print(f"| {f.stem} | {' | '.join(cells)} | {time.perf_counter() - t:.0f} |", flush=True)
    print(f"| **mean** | {' | '.join(f'{statistics.mean(seams[m]):.2f}' for m in MAPS)} | "
          f"{' | '.join(f'{statistics.mean(bands[m]):.2f}' for m in MAPS)} | |")
    print(f"| **worst** | {' | '.join(f'{max(seams[m]):.2f}' for m in MAPS)} | "
          f"{' | '.join(f'{min(bands[m]):.2f}' for m in MAPS)} | |")


if __name__ == "__main__":
    main()
