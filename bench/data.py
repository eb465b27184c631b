"""Training data: generation speed, and statistics of the procedural materials (per category,
and over the datasets of each mix, `dataset synth --mix`; how relief is spread among them
as well as its mean; whether the raised parts are the lighter or the darker) beside the real ones of
../shared/data/materials (the gap between them is the point). A table.
Run: .venv/bin/python bench/data.py
"""

from __future__ import annotations

import time
from pathlib import Path

import torch

from controlmat.data.procedural.mixes import MIXES
from controlmat.data.procedural.recipes import ALL_CATEGORIES, CATEGORIES, make
from controlmat.data.shards import make_material, make_sample
from controlmat.eval.metrics import correlation

MIX_SAMPLES = 130
SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def stats(m) -> dict:
    lum = (0.2126 * m.basecolor[0] + 0.7152 * m.basecolor[1] + 0.0722 * m.basecolor[2])
    return {"albedo": float(lum.mean()), "albedo_sd": float(lum.std()), "rough": float(m.roughness.mean()),
            "rough_sd": float(m.roughness.std()), "metal": float((m.metallic > 0.5).float().mean()),
            "slope": float(m.normal[:2].abs().mean()), "lum_height": correlation(lum, m.height[0])}


#: A material whose mean normal slope is below this is "nearly flat" (seven of the twelve
#: real materials at 256 px; the flat normal's cosine error on each of them is at most 0.002).
FLAT_SLOPE = 0.03


def row(name: str, items: list[dict]) -> str:
    """Means over the materials, then how relief is spread among them: the median slope and
    the share of nearly flat materials (a mean slope can hide that most are flat); then the
    mean correlation of the albedo's luminance with the height, and the share of materials
    whose raised parts are the darker (a negative correlation)."""
    keys = ["albedo", "albedo_sd", "rough", "rough_sd", "metal", "slope"]
    vals = [sum(i[k] for i in items) / len(items) for k in keys]
    slopes = torch.tensor([i["slope"] for i in items])
    vals += [float(slopes.median()), float((slopes < FLAT_SLOPE).float().mean())]
    corr = [i["lum_height"] for i in items]
    vals += [sum(corr) / len(corr), sum(c < 0 for c in corr) / len(corr)]
    return f"| {name} | " + " | ".join(f"{v:+.2f}" if k == len(vals) - 2 else f"{v:.2f}" for k, v in enumerate(vals)) + " |"


def main() -> None:
    torch.set_grad_enabled(False)
    envmaps = str(SHARED / "envmaps") if (SHARED / "envmaps").is_dir() else None
    from controlmat.data.photos import PhotoConfig

    config = PhotoConfig(envmap_dir=envmaps)
    from controlmat.data.photos import warm_up

    t = time.perf_counter()
    n = warm_up(config)  # every environment is prefiltered once per process
    print(f"(one-off: {n} environments prefiltered in {time.perf_counter() - t:.1f} s)\n")
    print("| size | samples/s (material + photo) |")
    print("|---|---|")
    for size, n in ((256, 40), (512, 12)):
        t = time.perf_counter()
        for k in range(n):
            make_sample(1, k, size, config)
        print(f"| {size} | {n / (time.perf_counter() - t):.2f} |", flush=True)
    print("\nper category (8 samples at 256) against the real materials (1024 px resized to 256)")
    print("| set | albedo (lum) | albedo spread | roughness | roughness spread | metal fraction | mean normal slope "
          f"| median slope | share nearly flat (slope < {FLAT_SLOPE}) | albedo-height corr. | share raised darker |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    everything = []
    for c in ALL_CATEGORIES:
        items = [stats(make(c, 256, torch.Generator().manual_seed(k))[0]) for k in range(8)]
        shared = c in CATEGORIES  # the rock is mix 4's alone
        everything += items if shared else []
        print(row(c if shared else f"{c} (mix 4 only)", items))
    print(row("**all procedural** (mixes 1-3's categories)", everything))
    for mix in MIXES[1:]:  # the dataset's own category draws, so the metal share shows
        print(row(f"**all procedural, mix {mix}** ({MIX_SAMPLES} samples)",
                  [stats(make_material(2, k, 256, mix=mix)[2]) for k in range(MIX_SAMPLES)]))
    if (SHARED / "materials").is_dir():
        # the height the right way up, as eval reads it
        from controlmat.eval.report import load_target

        real = [stats(load_target(folder, 256)) for folder in sorted((SHARED / "materials").iterdir())
                if folder.is_dir()]
        print(row("**real (shared/data)**", real))


if __name__ == "__main__":
    main()
