"""Tileability of the shipped model's outputs (or --model DIR): the seam score of DESIGN.md
(1.0 = no seam; periodic noise scores about 1.04) at the tile borders of `generate`
outputs (unconditional, and from a reference image) and of `capture --tileable`, beside a
plain `capture` of the same (non-tileable) photos; means over basecolor, normal, height
and roughness, and over the samples. Photos: procedural materials under a sky, each cut
off-centre from a larger render so that the photo itself does not tile. The VAE decoder
(f = 8) draws a slightly larger step at every 8-pixel block boundary, and the tile border
is always one, so the score is also given against the other block boundaries only
(`seam_score(x, period=8)`): 1.0 there means the border is no worse than any block edge.
Run: .venv/bin/python bench/tileability.py [--size 512] [--steps 20] [--samples 4] [--model DIR]
"""

from __future__ import annotations

import argparse
import statistics

import torch


def nontileable_photo(category: str, size: int, seed: int) -> torch.Tensor:
    from controlmat.data.procedural.recipes import make
    from controlmat.demo import _photo

    maps, _, _ = make(category, size * 2, torch.Generator().manual_seed(seed))
    big = _photo(maps)
    off = size // 3
    return big[:, off : off + size, off : off + size].contiguous()


def seams(m, period: int = 1) -> float:
    from controlmat.eval.metrics import seam_score

    return statistics.mean(seam_score(x, period) for x in (m.basecolor, m.unit_normal(), m.height, m.roughness))


def main() -> None:
    from controlmat.models.bundle import load_bundle
    from controlmat.models.shipped import default_model_dir
    from controlmat.pipeline import SamplingOptions, capture, generate

    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--samples", type=int, default=4)
    ap.add_argument("--model", default=None)
    a = ap.parse_args()
    torch.set_grad_enabled(False)
    bundle = load_bundle(a.model or default_model_dir())
    cats = ("brick", "stone_wall", "wood_planks", "ground", "tiles", "marble", "metal", "fabric")[: a.samples]
    photos = [nontileable_photo(c, a.size, 40 + k) for k, c in enumerate(cats)]
    opts = SamplingOptions(size=(a.size, a.size), steps=a.steps, seed=0)
    rows = {
        "generate, unconditional": [generate(bundle, SamplingOptions(size=(a.size, a.size), steps=a.steps, seed=k))[0]
                                    for k in range(a.samples)],
        "generate, from a reference image": [generate(bundle, opts, image=p)[0] for p in photos],
        "capture --tileable": [capture(p, bundle, SamplingOptions(size=(a.size, a.size), steps=a.steps, seed=0,
                                                                  tileable=True))[0] for p in photos],
        "capture (not tileable, for scale)": [capture(p, bundle, opts)[0] for p in photos],
    }
    from controlmat.eval.metrics import seam_score

    print(f"Model: {a.model or 'shipped'}; {a.size} px, {a.steps} DDIM steps, {a.samples} samples per row; "
          f"photos: {', '.join(cats)} (off-centre crops, not tileable).\n")
    print("| output | tile-border seam score (mean of 4 maps) | worst sample | against the other 8-px block "
          "boundaries | worst sample | the photos themselves |")
    print("|---|---|---|---|---|---|")
    photo_seam = statistics.mean(seam_score(p) for p in photos)
    for name, results in rows.items():
        s = [seams(r.maps) for r in results]
        s8 = [seams(r.maps, 8) for r in results]
        ref = f"{photo_seam:.2f}" if "capture" in name or "image" in name else ""
        print(f"| {name} | {statistics.mean(s):.3f} | {max(s):.3f} | {statistics.mean(s8):.3f} | {max(s8):.3f} | {ref} |")


if __name__ == "__main__":
    main()
