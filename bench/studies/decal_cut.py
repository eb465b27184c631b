"""Where a tileable capture cuts a photo whose middle holds an object: the validation
photos (rendered as `controlmat eval` renders them) with a decal painted over their middle
(a saturated triangle with a dark outline, like a warning sign on a plate), and for each
the share of the tile border band that is decal, in the photo fill the capture starts its
band from (diffusion.blend.photo_cut, material.tiling.offset_fill) and, with --captures, in
the capture's basecolor (a pixel counts as decal where its colour is nearer the decal's than
the material's median colour), beside the band's sharpness on basecolor, normal and height
(material.seams.band_sharpness). The decal covers about 13% of the photo and none of its
border band: a cut through the middle brings a strip of it to the tile border, a blob
between the repeats. Goal: no decal in the band; the captures of the plain photos must
keep their seams and bands (bench/studies/inpaint_start.py).
Run: .venv/bin/python bench/studies/decal_cut.py [MODEL] [--captures] [--size 512] [--limit N]
First measured 2026-12-25 on v0.7 (docs/experiments.md): the photo fill's band was a quarter decal
(0.251), the capture's 0.040; with the colour-typical cuts (material.tiling.typical_lines)
0.079 and 0.008 (worst 0.039).
Only the validation materials (../shared/data/train_materials/val.txt).
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

import torch

from controlmat.diffusion.blend import cut_at, hidden_pixels, photo_cut
from controlmat.eval.report import eval_lights, input_photo, load_target
from controlmat.material.tiling import offset_fill
from controlmat.pipeline import SamplingOptions

sys.path.insert(0, str(Path(__file__).parent))
from blend import validation_args, validation_or_exit  # noqa: E402 (the studies' shared pieces)

DECAL = torch.tensor([0.85, 0.35, 0.05])  # sRGB orange
OUTLINE = torch.tensor([0.05, 0.05, 0.05])


def decal_mask(h: int, w: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(inside, outline) bool masks of an upright triangle centred a little above the middle,
    its side 0.45 of the shorter side, outlined by 3% of it."""
    yy, xx = torch.meshgrid(torch.linspace(0, 1, h), torch.linspace(0, 1, w), indexing="ij")
    side = 0.45
    top, bottom = 0.2, 0.2 + side * 0.866
    half = (yy - top) / (bottom - top) * side / 2  # the half-width at each row
    inside = (yy >= top) & (yy <= bottom) & ((xx - 0.5).abs() <= half)
    grown = (yy >= top - 0.03) & (yy <= bottom + 0.03) & ((xx - 0.5).abs() <= half + 0.035)
    return inside, grown & ~inside


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("model", nargs="?", default=None)
    ap.add_argument("--captures", action="store_true", help="capture each photo --tileable too (needs MODEL)")
    ap.add_argument("--size", type=int, default=512)
    validation_args(ap)
    args = ap.parse_args(argv)
    folders = validation_or_exit(args)
    options = SamplingOptions(size=(args.size, args.size), seed=0, tileable=True)
    bundle = None
    if args.captures:
        from controlmat.models.bundle import load_bundle
        from controlmat.models.shipped import default_model_dir
        from controlmat.pipeline import capture

        bundle = load_bundle(Path(args.model) if args.model else default_model_dir())
    torch.set_grad_enabled(False)
    light = eval_lights()[0]
    fills, caps, sharp = [], [], {m: [] for m in ("basecolor", "normal", "height")}
    print("| material | decal in the photo fill's band | decal in the capture's band | band basecolor / normal / height |")
    print("|---|---|---|---|")
    for folder in folders:
        photo = input_photo(load_target(folder, args.size), light)
        h, w = photo.shape[-2:]
        inside, outline = decal_mask(h, w)
        photo = torch.where(inside, DECAL[:, None, None], torch.where(outline, OUTLINE[:, None, None], photo))
        decal = (inside | outline).float()[None]
        band = hidden_pixels(w, h, True, options.border, None)  # the band the capture inpaints
        fill = offset_fill(decal, options.border, lo=None, hi=None, cut=cut_at(photo_cut(photo, options), h, w))
        fills.append(float(fill[0][band].mean()))
        cells = [f"{fills[-1]:.3f}", "", ""]
        if bundle is not None:
            r = capture(photo, bundle, options)[0]
            bc = r.maps.basecolor
            plain = photo[:, ~(inside | outline)].median(dim=-1).values[:, None, None]
            near = ((bc - DECAL[:, None, None]).norm(dim=0) < (bc - plain).norm(dim=0)) | \
                   ((bc - OUTLINE[:, None, None]).norm(dim=0) < 0.5 * (bc - plain).norm(dim=0))
            caps.append(float(near[band].float().mean()))
            for m in sharp:
                sharp[m].append(r.meta["tiling"]["band"][m])
            cells[1:] = [f"{caps[-1]:.3f}", " / ".join(f"{sharp[m][-1]:.2f}" for m in sharp)]
        print(f"| {folder.name} | {' | '.join(cells)} |", flush=True)
    line = [f"{statistics.mean(fills):.3f} (worst {max(fills):.3f})", "", ""]
    if caps:
        line[1:] = [f"{statistics.mean(caps):.3f} (worst {max(caps):.3f})",
                    " / ".join(f"{statistics.mean(sharp[m]):.2f}" for m in sharp)]
    print(f"| **mean** | {' | '.join(line)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
