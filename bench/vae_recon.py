"""Reconstruction RMSE of the shipped model's VAE (or --model DIR), per map: on held-out
procedural samples (a shard folder made with another seed than the training data) and on
the real materials of ../shared/data/materials (resized to --size); and on flat materials of
12 saturated hues. Height is compared
after normalising both to [0, 1] (and given to a VAE trained with normalize_height normalised); normal is the cosine distance. "Chroma kept": the slope of
the reconstructions' mean colour (away from grey) on the originals' (eval.metrics.chroma_kept;
1 = colour kept, 0 = grey). "Block steps": the decoder's 8-px block structure, the mean
over materials of eval.metrics.patch_seam_score(map, 8) on basecolor, height and roughness
(1 = block boundaries no sharper than the rest; the originals' in brackets), over the maps
that are not flat (standard deviation above 0.01).
Run: .venv/bin/python bench/vae_recon.py [--val DIR] [--size 256] [--model DIR | --run RUN]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
MATERIALS = ROOT.parent / "shared" / "data" / "materials"
MAPS = ("basecolor", "normal", "height", "roughness", "metallic")
BLOCK_MAPS = ("basecolor", "height", "roughness")


def recon(bundle, x: torch.Tensor) -> torch.Tensor:
    from controlmat.models.vae import decode, encode

    with torch.no_grad():
        return decode(bundle.vae, encode(bundle.vae, x[None], sample=False))[0]


def flat_colours(n: int = 12, size: int = 64):
    """Uniform materials of ``n`` saturated hues (the plainest test of keeping colour)."""
    import colorsys

    from controlmat.material.maps import MaterialMaps

    out = []
    for k in range(n):
        rgb = torch.tensor(colorsys.hsv_to_rgb(k / n, 0.7, 0.4 + 0.4 * (k % 2)), dtype=torch.float32)
        out.append(MaterialMaps.from_maps(rgb.view(3, 1, 1).expand(3, size, size).contiguous()))  # flat, no metal
    return out


def main() -> int:
    from controlmat.data.shards import decode_sample, iter_shard
    from controlmat.eval.metrics import chroma_kept, map_rmse, patch_seam_score
    from controlmat.eval.report import load_target
    from controlmat.material.maps import MaterialMaps
    from controlmat.models.bundle import load_bundle
    from controlmat.models.shipped import default_model_dir
    from controlmat.train.runs import normalizes_height

    ap = argparse.ArgumentParser()
    ap.add_argument("--val", default=str(Path.home() / ".cache" / "controlmat" / "data" / "val256-s1"))
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--count", type=int, default=64)
    ap.add_argument("--model", default=None)
    ap.add_argument("--run", default=None, help="a VAE training run (its EMA weights) instead of a model")
    a = ap.parse_args()
    if a.run:
        from types import SimpleNamespace

        from controlmat.train.runs import load_components

        bundle = SimpleNamespace(vae=load_components(a.run)[0]["vae"])
    else:
        bundle = load_bundle(a.model or default_model_dir())
    # a VAE trained on normalised heights (normalize_height) is given them, as in training
    stretch = normalizes_height(a.run or a.model or default_model_dir())
    rows = {}
    sets = []
    shards = sorted(Path(a.val).glob("shard-*.tar"))
    if shards:
        mats = []
        for path in shards:
            for files in iter_shard(path):
                mats.append(decode_sample(files)[0])
                if len(mats) >= a.count:
                    break
            if len(mats) >= a.count:
                break
        sets.append((f"held-out procedural ({len(mats)} samples, {mats[0].shape[0]} px)", mats))
    else:
        print(f"({a.val}: no shards; make them with `controlmat dataset synth --seed 1`)", file=sys.stderr)
    sets.append(("flat colours (12 hues, 64 px)", flat_colours()))
    if MATERIALS.is_dir():
        reals = [load_target(p, a.size) for p in sorted(MATERIALS.iterdir()) if p.is_dir()]
        sets.append((f"real materials ({len(reals)}, {a.size} px)", reals))
    for name, mats in sets:
        acc = dict.fromkeys(MAPS, 0.0)
        recons = []
        blocks: list[tuple[float, float]] = []
        for m in mats:
            m = m.normalized_height() if stretch else m
            y = MaterialMaps.from_tensor(recon(bundle, m.to_tensor()))
            recons.append(y.basecolor)
            blocks += [(patch_seam_score(getattr(y, k), 8), patch_seam_score(getattr(m, k), 8))
                       for k in BLOCK_MAPS if float(getattr(m, k).std()) > 0.01]  # a flat map has no steps to compare
            for k, v in map_rmse(y, m).items():
                if k in acc:
                    acc[k] += v / len(mats)
        acc["chroma"] = chroma_kept(recons, [m.basecolor for m in mats])
        acc["blocks"] = [sum(b[j] for b in blocks) / max(1, len(blocks)) for j in (0, 1)]
        rows[name] = acc
    print("| set | " + " | ".join(MAPS) + " | basecolor chroma kept | block steps (originals) |")
    print("|---" * (len(MAPS) + 3) + "|")
    for name, acc in rows.items():
        # a flat height map has no relief to normalise: its height error means nothing
        cells = ["—" if (k == "height" and name.startswith("flat")) else f"{acc[k]:.3f}" for k in MAPS]
        b = "—" if name.startswith("flat") else f"{acc['blocks'][0]:.2f} ({acc['blocks'][1]:.2f})"
        print(f"| {name} | " + " | ".join(cells) + f" | {acc['chroma']:.2f} | {b} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
