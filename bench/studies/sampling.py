"""Capture error of sampling settings on held-out procedural samples (a shard folder made
with another seed than the training data): the place to choose sampling defaults, so that
the real materials of bench/quality.py stay a test set nobody tuned on.

Each variant is a set of SamplingOptions fields (``steps`` among them overrides --steps); the table gives the mean RMSE per map
(normal: cosine distance) and of re-renderings under the evaluation lights, beside the
trivial baseline (basecolor = photo, flat, roughness 0.5, no metal) and the heuristic one on
the same photos, and
how much of the basecolors' colour the estimates keep (eval.metrics.chroma_kept).
With --tints the photos are seen under light of other colours: sample i's linear photo is
multiplied by the white point of TINTS[i mod 5] (3000 to 8000 K against the renders' 6500 K,
normalised to a mean gain of 1), which tests what a colour anchoring assumes about the light.
With --eval-light they are photographed as bench/quality.py photographs the real materials
(the evaluation's input light, auto-exposed): whether a gap to the real set is the photos'
or the materials'.
With --relief-swap each sample's relief (normal, height) is put under the next sample's
basecolor, roughness and metallic (data.datasets.swap_relief) and photographed as with
--eval-light: how much a model's relief comes from the colour layout rather than the shading.
With --relief-flip each sample's relief is turned inside out (data.datasets.flip_relief) and
photographed the same way: whether a model reads which way the relief goes from the shading.
With --relief-flatten F each sample's relief is made F times as deep (data.datasets.
flatten_relief; F = 0.05: nearly flat) and photographed the same way: whether a model draws
relief where the colours change but the shading does not.
With --estimator the model's direct map estimator (models.estimator) is scored alone, beside
the variants (--variants '{}': the estimator and the baselines only, no captures).
Run: .venv/bin/python bench/studies/sampling.py [--model DIR] [--count 24] [--size 128] [--steps 25]
     [--variants '{"name": {"start": 0.7}, ...}'] [--tints | --eval-light] [--relief-swap] [--relief-flip]
     [--relief-flatten F] [--estimator]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

KEYS = ("renderings", "basecolor", "normal", "height", "roughness", "metallic")
DEFAULT_VARIANTS = {  # explicit: a field left out takes the model's recommended value
    "from noise, control x1, colour off (the paper's)": {"init": "noise", "start": 1.0, "control_scale": 1.0, "colour": "off"},
    "start 0.6, control x3, colour off": {"init": "mean", "start": 0.6, "control_scale": 3.0, "colour": "off"},
    "start 0.6, control x3, colour mean": {"init": "mean", "start": 0.6, "control_scale": 3.0, "colour": "mean"},
    "start 0.6, control x3, colour local": {"init": "mean", "start": 0.6, "control_scale": 3.0, "colour": "local"},
    "start 0.6, control x2, colour local": {"init": "mean", "start": 0.6, "control_scale": 2.0, "colour": "local"},
    "start 0.8, control x3, colour local": {"init": "mean", "start": 0.8, "control_scale": 3.0, "colour": "local"},
    "start 0.4, control x3, colour local": {"init": "mean", "start": 0.4, "control_scale": 3.0, "colour": "local"},
    "photo init, start 0.3, control x3, colour off": {"init": "photo", "start": 0.3, "control_scale": 3.0, "colour": "off"},
    "start 0.6, control x3, colour detail": {"init": "mean", "start": 0.6, "control_scale": 3.0, "colour": "detail"},
    "start 0.6, control x3, colour photo": {"init": "mean", "start": 0.6, "control_scale": 3.0, "colour": "photo"},
    "start 0.6, control x3, colour local, average 4": {"init": "mean", "start": 0.6, "control_scale": 3.0, "colour": "local",
                                                       "average": 4},
}
BASELINES = ("trivial", "heuristic")
#: The held-out set of configs/README.md (self-occluded photos, mix 4).
DEFAULT_VAL = Path.home() / ".cache" / "controlmat" / "data" / "val256-s1-m4o"
VAL_COMMAND = (f"controlmat dataset synth --out {DEFAULT_VAL} --count 64 --size 256 --seed 1 --mix 4 "
               "--envmaps ../shared/data/envmaps --jobs 2")
ESTIMATOR = "estimator (the model's, alone)"
#: White points (linear sRGB, relative to 6500 K) of blackbody light at these temperatures.
TINTS = {"3000 K": (1.0, 0.71, 0.42), "4000 K": (1.0, 0.82, 0.64), "5000 K": (1.0, 0.90, 0.81),
         "6500 K": (1.0, 1.0, 1.0), "8000 K": (0.88, 0.93, 1.0)}


def tinted(photos):
    """The photos (N, 3, H, W sRGB) under the TINTS in turn (see the module)."""
    import torch

    from controlmat.material.maps import linear_to_srgb, srgb_to_linear

    gains = torch.tensor(list(TINTS.values()))
    gains = gains / gains.mean(1, keepdim=True)
    g = gains[torch.arange(len(photos)) % len(gains)].view(-1, 3, 1, 1)
    return linear_to_srgb(srgb_to_linear(photos) * g)


def main() -> int:
    import torch

    from controlmat.baselines import heuristic, trivial
    from controlmat.errors import InputError
    from controlmat.eval.metrics import chroma_kept, map_rmse, rerender_rmse
    from controlmat.eval.report import eval_lights
    from controlmat.material.maps import MaterialMaps
    from controlmat.models.bundle import load_bundle
    from controlmat.models.estimator import estimate_maps
    from controlmat.models.shipped import default_model_dir
    from controlmat.pipeline import SamplingOptions, capture
    from controlmat.train.batches import val_batch

    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default=None)
    ap.add_argument("--val", default=str(DEFAULT_VAL),
                    help=f"held-out shard folder (default {DEFAULT_VAL}; made by: {VAL_COMMAND})")
    ap.add_argument("--count", type=int, default=24)
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--steps", type=int, default=25)
    ap.add_argument("--variants", default=None, help="JSON: name -> SamplingOptions fields")
    ap.add_argument("--tints", action="store_true", help="photos under light of other colours (TINTS)")
    ap.add_argument("--eval-light", action="store_true",
                    help="photograph the held-out materials as the real set is (the evaluation's input light)")
    ap.add_argument("--relief-swap", action="store_true",
                    help="each sample's relief under the next sample's colours, photographed as with --eval-light")
    ap.add_argument("--relief-flip", action="store_true",
                    help="each sample's relief turned inside out, photographed as with --eval-light")
    ap.add_argument("--relief-flatten", type=float, default=None, metavar="F",
                    help="each sample's relief made F times as deep (0-1), photographed as with --eval-light")
    ap.add_argument("--estimator", action="store_true", help="score the model's direct map estimator alone too")
    ap.add_argument("--no-self-occlusion", action="store_true",
                    help="with --eval-light and the relief options: photos without the relief's own shadows "
                         "(as held-out sets made before 2026-12-20)")
    a = ap.parse_args()
    relit = a.eval_light or a.relief_swap or a.relief_flip or a.relief_flatten is not None
    if a.relief_flatten is not None and not 0 <= a.relief_flatten <= 1:
        ap.error(f"--relief-flatten takes a factor in [0, 1], not {a.relief_flatten}")
    if a.tints and relit:
        ap.error("--tints and --eval-light (or --relief-swap/-flip/-flatten) are two different photos of the samples: "
                 "choose one")
    variants = json.loads(a.variants) if a.variants else DEFAULT_VARIANTS
    try:  # before the model loads: without its held-out set the bench has nothing to score
        batch = val_batch(a.val, a.size, a.count)
    except InputError as e:
        print(f"{e}. Make them with\n  {VAL_COMMAND}\nor name another folder with --val.", file=sys.stderr)
        return 2
    bundle = load_bundle(a.model or default_model_dir()).channels_last()
    if a.estimator and bundle.estimator is None:
        ap.error(f"{a.model or 'the shipped model'}: no map estimator (estimator/) to score")
    if a.tints:
        batch["photo"] = tinted(batch["photo"])
    input_light, setups, _ = eval_lights(None)
    targets = [MaterialMaps.from_tensor(x) for x in batch["material"]]
    if a.relief_swap:
        from controlmat.data.datasets import swap_relief

        targets = [swap_relief(t, targets[(i + 1) % len(targets)]) for i, t in enumerate(targets)]
    if a.relief_flip:
        from controlmat.data.datasets import flip_relief

        targets = [flip_relief(t) for t in targets]
    if a.relief_flatten is not None:
        from controlmat.data.datasets import flatten_relief

        targets = [flatten_relief(t, a.relief_flatten) for t in targets]
    if relit:  # as eval.report photographs the real materials: rendered, then auto-exposed
        from controlmat.eval.report import input_photo

        occluded = not a.no_self_occlusion
        batch["photo"] = torch.stack([input_photo(t, input_light, self_occlusion=occluded) for t in targets])
    methods = {**dict.fromkeys(BASELINES), **({ESTIMATOR: None} if a.estimator else {}), **variants}
    print(f"{len(targets)} held-out procedural samples ({Path(a.val).name}), {a.size} px, {a.steps} DDIM steps, seed 0"
          + (", photos under tinted light (" + ", ".join(TINTS) + " in turn)" if a.tints else "")
          + (", each relief under the next sample's colours" if a.relief_swap else "")
          + (", each relief turned inside out" if a.relief_flip else "")
          + (f", each relief {a.relief_flatten:g} times as deep" if a.relief_flatten is not None else "")
          + (", photographed as the real set is (the evaluation's input light"
             + (")" if not a.no_self_occlusion else ", no self-occlusion)") if relit else "") + "\n")
    print("| sampling | " + " | ".join(KEYS) + " | basecolor chroma kept | time (s) |")
    print("|---" * (len(KEYS) + 3) + "|")
    for name, kw in methods.items():
        t0 = time.perf_counter()
        acc = dict.fromkeys(KEYS, 0.0)
        colours = []
        for target, photo in zip(targets, batch["photo"], strict=True):
            with torch.no_grad():
                if name == ESTIMATOR:
                    pred = estimate_maps(bundle.estimator, photo)
                elif kw is None:
                    pred = (trivial if name == "trivial" else heuristic)(photo)
                else:
                    options = SamplingOptions(**{"size": (a.size, a.size), "steps": a.steps, "seed": 0, **kw})
                    pred = capture(photo, bundle, options)[0].maps
            colours.append(pred.basecolor)
            scores = map_rmse(pred, target)
            scores["renderings"] = rerender_rmse(pred, target, setups)["mean"]
            for k in KEYS:
                acc[k] += scores[k] / len(targets)
        chroma = chroma_kept(colours, [t.basecolor for t in targets])
        print(f"| {name} | " + " | ".join(f"{acc[k]:.3f}" for k in KEYS)
              + f" | {chroma:.2f} | {time.perf_counter() - t0:.0f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
