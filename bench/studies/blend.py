"""The direct estimate blended into the diffusion's capture (diffusion/blend.py), on the
validation materials: one diffusion capture per material and configuration, blended at
several weights, with the model's recommended colour anchoring and without it, each scored with `controlmat eval`'s photos, lights and metrics. Each
variant is written as OUT/NAME/metrics.json, so that bench/ratios.py compares them with
the trivial baseline (written beside them as OUT/trivial).

Run: .venv/bin/python bench/studies/blend.py MODEL OUT [--weights 0,0.25,0.5,0.75,1]
     [--maps height=1,metallic=0] [--maps ...] [--config start=0.2,base=512] [--config ...]
     [--size 512] [--seed 0] [--input-light flash] [--input-fov DEG]
``--maps``: each weight again with those maps at shares of their own (``--estimate-maps``).
``--input-light flash``: the input photos taken by a flash at the camera instead of the
evaluation's environment light, by a perspective camera of ``--input-fov`` degrees (default
50, a phone's), as flash captures are; the re-render lights are the evaluation's.
The capture itself blends nothing in (estimate_blend 0, whatever the model recommends), so
each weight is the estimate's whole share in the maps, and the photo's brightness
(``--photo-height``: the model's recommended, or the configuration's) is added to the
blended height, as a capture adds it; until 2026-12-24 the capture also
blended in the model's recommended share, and a weight W on a model recommending 0.5 was a
share of 0.5 + 0.5 W.
Only the validation materials (../shared/data/train_materials/val.txt): a choice made
here becomes a default, and defaults are never chosen on the evaluation set.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

from controlmat.baselines import trivial
from controlmat.cli.training import parse_sampling
from controlmat.diffusion.blend import blend_estimate, estimate_at
from controlmat.diffusion.options import parse_estimate_maps
from controlmat.errors import InputError
from controlmat.eval.metrics import map_rmse, rerender_rmse
from controlmat.eval.report import eval_lights, input_photo, load_target, validation_folders
from controlmat.material.colour import match_photo_colour
from controlmat.material.strength import photo_height
from controlmat.models.bundle import load_bundle
from controlmat.pipeline import SamplingOptions, capture, model_defaults
from controlmat.render.lights import FlashLight

SHARED = Path(__file__).resolve().parents[3] / "shared" / "data"


def parse_config(text: str) -> dict:
    """``start=0.2,base=512`` -> sampling options (the parser of export-model's KEY=VALUE lists)."""
    return parse_sampling(text, "--config")


def validation_args(ap: argparse.ArgumentParser) -> None:
    """The studies' --materials and --limit."""
    ap.add_argument("--materials", default=str(SHARED / "train_materials"))
    ap.add_argument("--limit", type=int, default=None, help="only the first N materials (a smoke test)")


def validation_or_exit(args: argparse.Namespace) -> list[Path]:
    """The validation folders the arguments name; exit 2, saying why, when there are none."""
    try:
        return validation_folders(args.materials, args.limit)
    except InputError as e:
        print(f"{e}; this study needs ../shared/data/train_materials", file=sys.stderr)
        sys.exit(2)


class Runs(dict):
    """The studies' runs by name, each a metrics.json document for bench/ratios.py: ``meta``
    (size, lights, input light...) and per material its scores."""

    def __init__(self, **meta) -> None:
        super().__init__()
        self.meta = meta

    def record(self, name: str, material: str, s: dict) -> None:
        self.setdefault(name, {"method": name, **self.meta, "materials": {}})["materials"][material] = s

    def write(self, out: Path) -> None:
        """OUT/NAME/metrics.json for each run (a "/" in a name made "_"), and their folders printed."""
        for name, doc in self.items():
            d = out / name.replace("/", "_")
            d.mkdir(parents=True, exist_ok=True)
            (d / "metrics.json").write_text(json.dumps(doc, indent=2) + "\n")
        print("\n".join(str(out / n.replace("/", "_")) for n in self))


def scores(pred, target, setups) -> dict:
    s = map_rmse(pred, target)
    s["renderings"] = rerender_rmse(pred, target, setups)["mean"]
    return s


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("model")
    ap.add_argument("out")
    ap.add_argument("--weights", default="0,0.25,0.5,0.75")
    ap.add_argument("--maps", action="append", default=[], help="per-map shares over each weight, map=w,...")
    ap.add_argument("--config", action="append", default=None, help="sampling options, key=value,...")
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--input-light", choices=["eval", "flash"], default="eval")
    ap.add_argument("--input-fov", type=float, default=None, help="default: orthographic; 50 with a flash")
    validation_args(ap)
    args = ap.parse_args(argv)
    folders = validation_or_exit(args)
    bundle = load_bundle(Path(args.model)).channels_last()
    weights = [float(w) for w in args.weights.split(",")]
    shares = [None] + [parse_estimate_maps(m, "--maps") for m in args.maps]
    defaults = model_defaults(SamplingOptions(), bundle)
    colours = list(dict.fromkeys([defaults.colour, "off"]))
    default_lum = defaults.photo_height
    configs = [parse_config(c) for c in (args.config or ["init=estimator,start=0.2,base=512"])]
    if any("estimate_blend" in c or "estimate_maps" in c for c in configs):
        ap.error("--config estimate_blend, estimate_maps: the estimate's shares are what --weights and --maps give")
    input_light, setups, names = eval_lights()
    fov = args.input_fov
    if args.input_light == "flash":
        input_light, fov = [FlashLight()], 50.0 if fov is None else fov
    runs = Runs(size=args.size, lights=names, self_occlusion=True, input_light=args.input_light, input_fov=fov)
    record = runs.record

    for folder in folders:
        t0 = time.perf_counter()
        target = load_target(folder, args.size)
        photo = input_photo(target, input_light, fov=fov)
        record("trivial", folder.name, scores(trivial(photo), target, setups))
        estimate = estimate_at(bundle.estimator, photo, args.size, args.size)
        record("estimator", folder.name, scores(estimate, target, setups))
        for cfg in configs:
            label = ",".join(f"{k}={v}" for k, v in cfg.items())
            # the capture blends nothing in itself, whatever the model recommends: the weights are the whole share
            # nor adds the photo's brightness to its height, which the pipeline adds after the blend
            opts = replace(SamplingOptions(size=(args.size, args.size), seed=args.seed, colour="off",
                                           estimate_blend=0.0, estimate_maps={}), **{**cfg, "photo_height": 0.0})
            lum = cfg.get("photo_height", default_lum)
            maps = capture(photo, bundle, opts)[0].maps
            for w in weights:
                for own in shares:
                    blended = blend_estimate(maps, estimate, w, shares=own)
                    blended = replace(blended, height=photo_height(blended.height, photo, lum))
                    name = f"{label};blend={w}" + ("" if own is None else ";maps=" + "/".join(
                        f"{k}:{v:g}" for k, v in own.items()))
                    for colour in colours:
                        anchored = replace(blended, basecolor=match_photo_colour(blended.basecolor, photo, colour))
                        record(f"{name};colour={colour}", folder.name, scores(anchored, target, setups))
        print(f"{folder.name}: {time.perf_counter() - t0:.0f} s", flush=True)
    runs.write(Path(args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
