"""``controlmat dataset synth | real | preview`` (training shards) and ``controlmat eval``."""

from __future__ import annotations

import argparse
from pathlib import Path

from controlmat.cli.common import EXIT_OK
from controlmat.errors import InputError


def _shard_arg(text: str) -> tuple[int, int]:
    try:
        i, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise InputError(f"--shard must be I/N (e.g. 0/4), got {text!r}") from None
    return i, n


def _shard_progress(args: argparse.Namespace):
    def progress(j: int, seconds: float) -> None:
        if not args.quiet:
            print(f"shard {j}: {args.per_shard / seconds:.2f} samples/s", flush=True)

    return progress


def cmd_dataset_synth(args: argparse.Namespace) -> int:
    from controlmat.data.shards import synth

    written = synth(args.out, args.count, args.size, args.seed, shard=_shard_arg(args.shard),
                    per_shard=args.per_shard, envmap_dir=args.envmaps, photo_format=args.photo_format,
                    progress=_shard_progress(args), mix=args.mix, jobs=args.jobs,
                    self_occlusion=not args.no_self_occlusion)
    return _shards_written(args, written)


def cmd_dataset_real(args: argparse.Namespace) -> int:
    from controlmat.data.shards import real

    written = real(args.materials, args.out, args.count, args.size, args.seed, split=args.split,
                   balance=args.balance, shard=_shard_arg(args.shard), per_shard=args.per_shard,
                   envmap_dir=args.envmaps, photo_format=args.photo_format, progress=_shard_progress(args),
                   jobs=args.jobs, self_occlusion=not args.no_self_occlusion)
    return _shards_written(args, written)


def _shards_written(args: argparse.Namespace, written: list) -> int:
    if not args.quiet:
        print(f"{args.out}: {len(written)} shards written (finished ones are kept and skipped)")
    return EXIT_OK


def cmd_dataset_preview(args: argparse.Namespace) -> int:
    import numpy as np

    from controlmat.data.shards import decode_sample, iter_shard
    from controlmat.material.images import write_image

    shards = sorted(Path(args.folder).glob("shard-*.tar"))
    if not shards:
        raise InputError(f"{args.folder}: no shard-*.tar files")
    rows = []
    for path in shards:
        for files in iter_shard(path):
            m, photo, _ = decode_sample(files)
            tiles = [photo, m.basecolor, m.normal * 0.5 + 0.5, m.height.expand(3, -1, -1),
                     m.roughness.expand(3, -1, -1), m.metallic.expand(3, -1, -1)]
            rows.append(np.concatenate([t.numpy().transpose(1, 2, 0) for t in tiles], axis=1))
            if len(rows) >= args.rows:
                break
        if len(rows) >= args.rows:
            break
    write_image(args.output, np.concatenate(rows, axis=0))
    if not args.quiet:
        print(f"wrote {args.output}: {len(rows)} samples (photo | basecolor | normal | height | roughness | metallic)")
    return EXIT_OK



def cmd_eval(args: argparse.Namespace) -> int:
    from controlmat.eval.report import evaluate

    def progress(name: str, scores: dict) -> None:
        if not args.quiet:
            print(f"{name}: renderings {scores['renderings']:.3f}, basecolor {scores['basecolor']:.3f}, "
                  f"normal {scores['normal']:.3f}, roughness {scores['roughness']:.3f}", flush=True)

    methods = [m.strip() for m in args.method.split(",") if m.strip()]
    common = dict(size=args.size, photos=args.photos, steps=args.steps, seed=args.seed, seeds=args.seeds,
                  overwrite=args.overwrite,
                  progress=progress, lpips=args.lpips, envmaps=args.envmaps, guidance=args.guidance,
                  self_occlusion=not args.no_self_occlusion, input_fov=args.input_fov, only=args.only_file)
    if len(methods) > 1:
        from controlmat.eval.report import compare

        rs = compare(args.materials, methods, args.output, **common)
        if not args.quiet:
            for label, r in rs.items():
                m = r["mean"]
                print(f"{label}: renderings {m['renderings']:.3f}, basecolor {m['basecolor']:.3f}, normal "
                      f"{m['normal']:.3f}, height {m['height']:.3f}, roughness {m['roughness']:.3f}")
            print(f"wrote {args.output}/comparison.md and side_by_side/")
        return EXIT_OK
    r = evaluate(args.materials, args.method, args.output, **common)
    if not args.quiet:
        m = r["mean"]
        print(f"mean: renderings {m['renderings']:.3f}, basecolor {m['basecolor']:.3f}, normal {m['normal']:.3f}, "
              f"height {m['height']:.3f}, roughness {m['roughness']:.3f}, metallic {m['metallic']:.3f}; "
              f"wrote {args.output}/report.md")
    return EXIT_OK



def _shard_flags(q: argparse.ArgumentParser) -> None:
    """The flags every dataset command shares: where, how many, and how the photos are made."""
    q.add_argument("--out", required=True, help="dataset folder (resumable)")
    q.add_argument("--count", type=int, required=True, help="number of samples")
    q.add_argument("--size", type=int, default=256)
    q.add_argument("--seed", type=int, default=0)
    q.add_argument("--shard", default="0/1", help="I/N: make only the shards j with j %% N == I")
    q.add_argument("--per-shard", type=int, default=100, help="samples per shard")
    q.add_argument("--envmaps", default=None, help="folder of training HDRs (held-out ones are skipped)")
    q.add_argument("--photo-format", choices=["png", "jpg"], default="png")
    q.add_argument("--jobs", type=int, default=1,
                   help="write this many shards at once, in worker processes of one thread each (e.g. the "
                        "number of cores; default 1); the materials are the same whatever it is, the photos "
                        "within float rounding")
    q.add_argument("--no-self-occlusion", action="store_true",
                   help="photos without the relief's own shadows and ambient occlusion; by default the relief "
                        "shadows itself, as in a photograph")
    q.add_argument("--quiet", action="store_true")


def register(sub) -> None:
    p = sub.add_parser("dataset", help="training data: procedural materials and photos in tar shards")
    dsub = p.add_subparsers(dest="dataset_command", metavar="ACTION", required=True)
    q = dsub.add_parser("synth", help="generate WebDataset shards of procedural (material, photo) pairs")
    _shard_flags(q)
    q.add_argument("--mix", type=int, choices=[1, 2, 3, 4], default=1,
                   help="data mix: 1, the recipes' own levels (default); 2, more metal and overall levels "
                        "(brightness, chroma, roughness, relief) drawn independently of the category; "
                        "3, mix 1 with the relief scaled by a log-uniform draw from 0.5 to 4; "
                        "4, mix 3 with natural rock faces added (a 14th category)")
    q.set_defaults(func=cmd_dataset_synth)
    q = dsub.add_parser("real", help="generate WebDataset shards of views of real materials and their photos")
    q.add_argument("--materials", required=True,
                   help="folder of material folders (ambientCG, Poly Haven, controlmat, ... layouts); a val.txt "
                        "beside them names the validation materials")
    _shard_flags(q)
    q.add_argument("--split", choices=["train", "val", "all"], default="train",
                   help="train: the materials val.txt does not name (default); val: those it names; all")
    q.add_argument("--balance", choices=["none", "category"], default="none",
                   help="category: each sample's category drawn uniformly, then one of its materials "
                        "(meta.json's category); none: every material alike (default)")
    q.set_defaults(func=cmd_dataset_real)
    q = dsub.add_parser("preview", help="contact sheet of a dataset (photo and maps per row)")
    q.add_argument("folder")
    q.add_argument("-o", "--output", required=True)
    q.add_argument("--rows", type=int, default=16)
    q.add_argument("--quiet", action="store_true")
    q.set_defaults(func=cmd_dataset_preview)

    p = sub.add_parser("eval", help="evaluate a method on real materials (the paper's metrics)")
    p.add_argument("--materials", required=True, help="folder of material folders (ground truth)")
    p.add_argument("--only-file", default=None, metavar="LIST",
                   help="evaluate only the materials this file names, one a line (a bare name is looked for "
                        "beside the materials too: --only-file val.txt)")
    p.add_argument("--method", default="default",
                   help="default | trivial | heuristic | MODEL_DIR, a model optionally with @off, @mean or "
                        "@local (capture colour anchoring) | estimator:MODEL_DIR (the model's direct estimate "
                        "alone, no diffusion); several separated by commas (a comparison)")
    p.add_argument("--lpips", default=None, help="LPIPS (AlexNet) weights, .safetensors, for Table 2's LPIPS")
    p.add_argument("--envmaps", default=None,
                   help="folder with the two environment maps to render photos and re-renders under "
                   "(default: the two held out from training, from ../shared/data/envmaps)")
    p.add_argument("--guidance", type=float, default=None, help="guidance scale of model methods (default: the model's)")
    p.add_argument("--photos", default=None, help="real photos named <material>.* (default: rendered)")
    p.add_argument("--no-self-occlusion", action="store_true",
                   help="render the input photos without the relief's own shadows (as the evaluation photos were before 2026-12-20)")
    p.add_argument("--input-fov", type=float, default=None, metavar="DEG",
                   help="render the input photos with a perspective camera of this horizontal field of view, as a "
                   "phone's photo (default: orthographic, straight down, where a flat material's roughness cannot "
                   "be seen; bench/studies/roughness_signal.py)")
    p.add_argument("--size", type=int, default=512)
    p.add_argument("--steps", type=int, default=None, help="sampler steps of model methods (default: each model's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--seeds", type=int, default=1, metavar="N",
                   help="capture each photo N times, at seeds --seed to --seed + N - 1, and score each material by the "
                        "mean over them; the report gives the spread of the means over the seeds (one seed shares "
                        "one draw of the noise's overall levels over every material)")
    p.add_argument("-o", "--output", required=True, help="report folder")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_eval)
