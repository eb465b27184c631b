"""A contact sheet of the procedural training data: one row per category, 4 samples each
(photo under a sky | basecolor | normal | roughness), 128 px tiles, written to
docs/img/categories.png (the category order is printed; the last, the rock, is mix 4's
alone). Look at it before trusting the data.
Run: .venv/bin/python bench/studies/categories.py [--size 128] [--out docs/img/categories.png]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]


def main() -> None:
    from controlmat.data.procedural.recipes import ALL_CATEGORIES, make
    from controlmat.demo import _photo
    from controlmat.material.images import write_image

    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--samples", type=int, default=4)
    ap.add_argument("--out", default=str(ROOT / "docs" / "img" / "categories.png"))
    a = ap.parse_args()
    rows = []
    for ci, cat in enumerate(ALL_CATEGORIES):
        tiles = []
        for k in range(a.samples):
            m, caption, _ = make(cat, a.size, torch.Generator().manual_seed(1000 * ci + k))
            tiles += [_photo(m), m.basecolor, m.normal * 0.5 + 0.5, m.roughness.expand(3, -1, -1)]
            if k == 0:
                print(f"- row {ci + 1}, {cat}: e.g. \"{caption}\"")
        rows.append(np.concatenate([t.clamp(0, 1).numpy().transpose(1, 2, 0) for t in tiles], axis=1))
    write_image(a.out, np.concatenate(rows, axis=0))
    print(f"\nwrote {Path(a.out).relative_to(ROOT) if Path(a.out).is_relative_to(ROOT) else a.out}: "
          f"{len(ALL_CATEGORIES)} categories x {a.samples} samples (photo | basecolor | normal | roughness)")


if __name__ == "__main__":
    main()
