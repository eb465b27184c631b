"""Two questions about the direct estimate (models/estimator.py) on the validation materials,
under `controlmat eval`'s photos, lights and metrics:

1. Does it gain from seeing the photo turned and mirrored? The estimate of each of the
   photo's dihedral views (turns by 90 degrees, mirrored or not) is turned back, its normal
   vectors with it (data.augment), and the views' maps averaged (test-time augmentation):
   1 view (the estimate as the capture uses it), 2 (mirrored), 4 (the turns), 8 (all).
2. Where is its roughness error? Per material, the truth's and the estimate's mean
   roughness, their correlation over the materials, and the ratios to trivial of the
   estimate, of the estimate moved to the truth's mean (an oracle level, the estimate's
   pattern kept) and of the truth's mean as a constant.

And, as a check that a lower height RMSE is not a hedge: the medians over the materials of
the stretched height's spread (standard deviation, the estimate's and the truth's) and of
its correlation with the truth. The metric stretches every height to [0, 1] by its minimum
and maximum, so a few steep pixels that set them squeeze the rest towards mid-grey, which
lowers the RMSE of a relief that barely follows the truth's; such a hedge shows as a spread
well below the truth's with no gain in correlation.

Run: .venv/bin/python bench/studies/estimate_views.py MODEL [--views 1,2,4,8] [--size 512] [--limit N]
Only the validation materials (../shared/data/train_materials/val.txt).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from blend import scores, validation_args, validation_or_exit  # noqa: E402

from controlmat.baselines import trivial  # noqa: E402
from controlmat.data.augment import flip_horizontal, rot90  # noqa: E402
from controlmat.eval.metrics import correlation, ratio_ci95  # noqa: E402
from controlmat.eval.report import eval_lights, input_photo, load_target  # noqa: E402
from controlmat.material.maps import MaterialMaps, renormalize  # noqa: E402
from controlmat.models.bundle import load_bundle  # noqa: E402
from controlmat.models.estimator import estimate_maps  # noqa: E402

#: The dihedral views averaged (view_estimate's numbering): the photo, mirrored, its turns, all.
VIEWS = {1: [0], 2: [0, 4], 4: [0, 1, 2, 3], 8: list(range(8))}
MAPS = ("renderings", "basecolor", "normal", "height", "roughness", "metallic")


def view_estimate(estimator, photo: torch.Tensor, view: int) -> MaterialMaps:
    """The estimate of dihedral view ``view`` (0-7: ``view % 4`` turns, mirrored first if
    ``view >= 4``) of ``photo``, turned back to the photo's frame."""
    k, mirrored = view % 4, view >= 4
    p = torch.flip(photo, dims=(-1,)) if mirrored else photo
    m = rot90(estimate_maps(estimator, torch.rot90(p, k, dims=(-2, -1)).contiguous()), -k)
    return flip_horizontal(m) if mirrored else m


def averaged(maps: list[MaterialMaps]) -> MaterialMaps:
    """The views' maps averaged, the normals renormalised."""
    mean = {name: torch.stack([getattr(m, name) for m in maps]).mean(0) for name in maps[0].maps()}
    mean["normal"] = renormalize(mean["normal"])
    return dataclasses.replace(maps[0], **mean)


def ratio(runs: dict, name: str, key: str) -> str:
    r = ratio_ci95([s[key] for s in runs[name]], [s[key] for s in runs["trivial"]])
    return f"{r['ratio']:.3f}" if r else "-"


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("model")
    ap.add_argument("--views", default="1,2,4,8")
    ap.add_argument("--size", type=int, default=512)
    validation_args(ap)
    args = ap.parse_args(argv)
    folders = validation_or_exit(args)
    counts = [int(v) for v in args.views.split(",")]
    if not set(counts) <= set(VIEWS):
        ap.error(f"--views: each of {', '.join(map(str, VIEWS))}, not {args.views}")
    views = {n: VIEWS[n] for n in counts}
    estimator = load_bundle(Path(args.model)).estimator
    if estimator is None:
        print(f"{args.model}: this model has no estimator (estimator/)", file=sys.stderr)
        return 2
    light, setups, _ = eval_lights()
    runs: dict[str, list[dict]] = {"trivial": [], **{f"{n} views": [] for n in counts}, "oracle level": [],
                                   "truth's mean": []}
    levels, reliefs = [], []
    torch.set_grad_enabled(False)
    for folder in folders:
        target = load_target(folder, args.size)
        photo = input_photo(target, light)
        runs["trivial"].append(scores(trivial(photo), target, setups))
        by_view = {v: view_estimate(estimator, photo, v) for v in sorted({v for vs in views.values() for v in vs})}
        for n, vs in views.items():
            runs[f"{n} views"].append(scores(averaged([by_view[v] for v in vs]), target, setups))
        est, truth = by_view[0], float(target.roughness.mean())
        runs["oracle level"].append(scores(dataclasses.replace(
            est, roughness=(est.roughness - est.roughness.mean() + truth).clamp(0, 1)), target, setups))
        runs["truth's mean"].append(scores(dataclasses.replace(
            est, roughness=torch.full_like(est.roughness, truth)), target, setups))
        levels.append((folder.name, truth, float(est.roughness.mean())))
        h, h_true = est.normalized_height().height, target.normalized_height().height
        reliefs.append((float(h.std()), float(h_true.std()), correlation(h, h_true)))
        print(f"{folder.name}: roughness {truth:.2f}, estimate {levels[-1][2]:.2f}", flush=True)
    print(f"\nratios to trivial, {len(folders)} validation materials at {args.size} px\n")
    print("| estimate | " + " | ".join(MAPS) + " |")
    print("|---|" + "---|" * len(MAPS))
    for name in runs:
        if name != "trivial":
            keys = MAPS if name.endswith("views") else ("roughness",)
            cells = [ratio(runs, name, k) if k in keys else "" for k in MAPS]
            print(f"| {name} | " + " | ".join(cells) + " |")
    truths, guesses = torch.tensor([t for _, t, _ in levels]), torch.tensor([g for _, _, g in levels])
    print(f"\nmean roughness: truths {truths.mean():.2f} (sd {truths.std():.2f}), estimates {guesses.mean():.2f} "
          f"(sd {guesses.std():.2f}), correlation {correlation(truths, guesses):+.2f}")
    spread, spread_true, corr = torch.tensor(reliefs).median(dim=0).values.tolist()
    print(f"stretched height (medians, 1 view): spread {spread:.3f} (the truths' {spread_true:.3f}), "
          f"correlation with the truth {corr:+.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
