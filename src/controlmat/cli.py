"""The ``controlmat`` command: thin subcommands over the package's functions.

Exit codes: 0 success, 2 bad input (a message on stderr says which file and what to do),
1 an internal error (a bug: the traceback is shown with ``--debug``).
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

from controlmat.choices import COLOUR_MODES as COLOUR_CHOICES
from controlmat.choices import DECODE_MODES, INIT_MODES, PATCH_MODES, STAGES, TONEMAPS
from controlmat.errors import InputError
from controlmat.progress import ProgressBar, install_warnings

EXIT_OK, EXIT_INTERNAL, EXIT_INPUT = 0, 1, 2


# --------------------------------------------------------------------------- info
def cmd_info(args: argparse.Namespace) -> int:
    from controlmat.material.info import describe

    print(describe(Path(args.folder), preset=args.preset, normal=args.normal,
                   resize=args.resize, as_json=args.json))
    return EXIT_OK


# --------------------------------------------------------------------------- convert
def cmd_convert(args: argparse.Namespace) -> int:
    from controlmat.material.export import parse_exports, write_exports
    from controlmat.material.io import read_material, write_material

    formats = parse_exports(args.export)
    maps = read_material(args.src, preset=args.from_preset, normal=args.normal, resize=args.resize)
    dst = Path(args.dst)
    name = args.name or dst.name
    out_normal = args.out_normal

    def hook(tmp: Path, files: dict[str, str]) -> None:
        write_exports(maps, tmp, files, formats, name=name, normal=out_normal)

    write_material(maps, dst, preset=args.preset, bits=args.bits, normal=out_normal,
                   height_exr=args.height_exr, overwrite=args.overwrite, name=name, hook=hook)
    if not args.quiet:
        written = sorted(p.name for p in dst.iterdir())
        print(f"wrote {dst} ({args.preset} preset): {', '.join(written)}")
    return EXIT_OK


# --------------------------------------------------------------------------- render
def cmd_render(args: argparse.Namespace) -> int:
    import os

    from controlmat.material.images import write_image
    from controlmat.material.io import read_material
    from controlmat.render.previews import preview
    from controlmat.render.shading import Camera
    from controlmat.render.tonemap import to_display

    out = Path(args.output)
    if out.suffix.lower() not in (".png", ".jpg", ".jpeg", ".exr"):
        raise InputError(f"{out}: the output must be .png, .jpg or .exr (linear HDR)")
    if args.size is not None and not 16 <= args.size <= 8192:
        raise InputError(f"--size must be between 16 and 8192, got {args.size}")
    if args.tile < 1 or args.tile > 16:
        raise InputError(f"--tile must be between 1 and 16, got {args.tile}")
    maps = read_material(args.folder, normal=args.normal, resize=args.resize)
    camera = Camera(fov=args.fov) if args.fov else None
    rgb = preview(maps, args.light, rotate=args.rotate, size=args.size, clay_render=args.clay,
                  tile=args.tile, sphere=args.sphere, camera=camera, self_occlusion=args.shadows)
    if out.suffix.lower() == ".exr":
        pixels = rgb.float().numpy().transpose(1, 2, 0)
    else:
        pixels = to_display(rgb, ev=args.ev, method=args.tonemap).float().numpy().transpose(1, 2, 0)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.stem}.tmp{out.suffix}")
    try:
        write_image(tmp, pixels, bits=8)
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    if not args.quiet:
        print(f"wrote {out} ({rgb.shape[-1]}x{rgb.shape[-2]}, light {args.light})")
    return EXIT_OK


# --------------------------------------------------------------------------- capture / generate
def check_output(out: Path) -> None:
    """Refuse an output path that cannot become a folder, before anything heavy runs."""
    import os

    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder; give -o a folder (new or existing)")
    parent = out
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise InputError(f"{out}: cannot make the folder, {parent} is a file")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{out}: cannot write in {parent} (permission denied)")


def check_photo(path: Path) -> tuple[int, int]:
    """A photo's (W, H) as it will be read (EXIF orientation applied), from its header alone;
    InputError naming the file when it is missing, not an image, or too small."""
    from controlmat.choices import MIN_PHOTO
    from controlmat.material.images import oriented_size

    w, h = oriented_size(path)
    if min(w, h) < MIN_PHOTO:
        raise InputError(f"{path}: {w}x{h} is too small to capture; a photo needs at least {MIN_PHOTO} px on its "
                         "shorter side")
    return w, h


def planned_size(args: argparse.Namespace, photo_wh: tuple[int, int] | None, label: str) -> tuple[int, int]:
    """The output size for one photo (or none: generate), saying so when --size (or the
    default 512 on the longer side) had to be rounded to the model's multiples."""
    from controlmat.choices import SIZE_UNIT, output_size, parse_size

    square = getattr(args, "square", False)
    if photo_wh is not None and square:
        photo_wh = (min(photo_wh),) * 2
    (w, h), (aw, ah) = output_size(parse_size(args.size), photo_wh, square)
    if (abs(w - aw) > 0.5 or abs(h - ah) > 0.5) and not args.quiet:
        print(f"{label}: size {aw:.0f}x{ah:.0f} rounded to {w}x{h} (sides are multiples of {SIZE_UNIT} px)",
              file=sys.stderr)
    return w, h


def _load_model(args: argparse.Namespace):
    import torch

    from controlmat.models.bundle import load_bundle
    from controlmat.models.shipped import default_model_dir

    folder = Path(args.model) if args.model else default_model_dir()
    device = args.device
    if device == "cuda" and not torch.cuda.is_available():
        raise InputError("--device cuda: no CUDA GPU is available here")
    if device == "mps" and not torch.backends.mps.is_available():
        raise InputError("--device mps: Apple's Metal backend is not available here")
    return load_bundle(folder, device=device).channels_last()


def _options(args: argparse.Namespace):
    from controlmat.pipeline import SamplingOptions

    return SamplingOptions(
        size=None, steps=args.steps, guidance=args.guidance, seed=args.seed,
        samples=args.samples, average=args.average, tileable=getattr(args, "tileable", False), patch_mode=args.patch_mode,
        rolling=not args.no_rolling, max_batch=args.max_batch, multiscale=not args.no_multiscale, base=args.base,
        upsample=args.upsample, decode_mode=args.decode_mode, square=getattr(args, "square", False),
        start=args.start, init=args.init, control_scale=getattr(args, "control_scale", None),
        colour=getattr(args, "colour", None),
    ).check()


def cmd_capture(args: argparse.Namespace) -> int:
    from controlmat.choices import parse_exports, parse_size

    # 1. every input checked from headers and flags alone, before torch and the model load
    exports = parse_exports(args.export)
    parse_size(args.size)
    out = Path(args.output)
    check_output(out)
    failures: list[str] = []
    planned: list[tuple[Path, tuple[int, int]]] = []
    for path in map(Path, args.photos):
        try:
            planned.append((path, planned_size(args, check_photo(path), path.name)))
        except InputError as e:
            failures.append(str(e))
            print(f"controlmat: error: {e}", file=sys.stderr)
    if planned:
        failures += _capture_all(args, planned, out, exports)
    if failures:
        print(f"controlmat: {len(failures)} of {len(args.photos)} photos failed:", file=sys.stderr)
        for f in failures:
            print(f"  - {f}", file=sys.stderr)
        return EXIT_INPUT
    return EXIT_OK


def _capture_all(args: argparse.Namespace, planned: list, out: Path, exports: list[str]) -> list[str]:
    """2. the captures, one photo after another; the failures, each naming its photo."""
    from dataclasses import replace

    from controlmat.material.io import load_photo
    from controlmat.outputs import output_name, write_result
    from controlmat.pipeline import capture, scales, total_units

    base = _options(args)
    bundle = _load_model(args)
    failures: list[str] = []
    for path, size in planned:
        try:
            options = replace(base, size=size).check()
            names = [output_name(path.stem, k, options.samples) for k in range(options.samples)]
            for name in names:
                if (out / name).exists() and not args.overwrite:
                    raise InputError(f"{out / name}: already exists; pass --overwrite to replace it")
            photo = load_photo(path, reduce_to=max(size))
            sizes = scales(bundle, size, options)
            bar = ProgressBar(total_units(bundle, sizes, options) * options.samples, path.name, args.quiet)
            try:
                results = capture(photo, bundle, options, progress=bar)
            finally:
                bar.close()
            for name, result in zip(names, results, strict=True):
                result.meta["photo"] = str(path)
                write_result(result.maps, out / name, meta=result.meta, exports=exports,
                             previews=args.preview, overwrite=args.overwrite)
                if not args.quiet:
                    w, h = result.meta["size"]
                    print(f"{path.name}: wrote {out / name} ({w}x{h}, seed {result.meta['seed']}, "
                          f"{result.meta['seconds']:.1f} s{tiling_note(result.meta)})")
        except InputError as e:
            failures.append(str(e) if str(path) in str(e) else f"{path}: {e}")
            print(f"controlmat: error: {e}", file=sys.stderr)
    return failures


def cmd_generate(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from controlmat.choices import parse_exports, parse_size

    exports = parse_exports(args.export)
    parse_size(args.size)
    out = Path(args.output)
    check_output(out)
    if args.image:
        check_photo(Path(args.image))
    w, h = planned_size(args, None, "generate")
    stem = args.name or (Path(args.image).stem if args.image else "material")

    from controlmat.material.io import load_photo
    from controlmat.outputs import output_name, write_result
    from controlmat.pipeline import generate, scales, total_units

    options = replace(_options(args), size=(w, h)).check()
    names = [output_name(stem, k, options.samples) for k in range(options.samples)]
    for name in names:
        if (out / name).exists() and not args.overwrite:
            raise InputError(f"{out / name}: already exists; pass --overwrite to replace it")
    image = load_photo(args.image) if args.image else None
    bundle = _load_model(args)
    sizes = scales(bundle, (w, h), options, photo=False)
    bar = ProgressBar(total_units(bundle, sizes, options, photo=False) * options.samples, "generate", args.quiet)
    try:
        results = generate(bundle, options, prompt=args.prompt, image=image, progress=bar)
    finally:
        bar.close()
    for name, result in zip(names, results, strict=True):
        write_result(result.maps, out / name, meta=result.meta, exports=exports, previews=args.preview,
                     overwrite=args.overwrite)
        if not args.quiet:
            print(f"wrote {out / name} (seed {result.meta['seed']}, {result.meta['seconds']:.1f} s{tiling_note(result.meta)})")
    return EXIT_OK


def cmd_init_model(args: argparse.Namespace) -> int:
    from controlmat.models.bundle import build_bundle, save_bundle

    bundle = build_bundle(args.preset, seed=args.seed)
    save_bundle(bundle, args.output, overwrite=args.overwrite,
                training={"data": "none: random initialisation", "steps": 0})
    if not args.quiet:
        print(f"wrote {args.output}: an UNTRAINED {args.preset} model with random weights "
              "(for tests and for starting training; its materials are noise)")
    return EXIT_OK


def _sampling_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("-o", "--output", required=True, help="output folder (one subfolder per material)")
    p.add_argument("--size", default=None, help="output size: N or WxH (default: 512 on the longer side)")
    p.add_argument("--steps", type=int, default=50, help="DDIM steps (default 50, as in the paper)")
    p.add_argument("--guidance", type=float, default=None,
                   help="classifier-free guidance scale (default: the model's recommended, else 3.0)")
    p.add_argument("--start", type=float, default=None,
                   help="start the denoising at t = START x T (default: the model's recommended, else 1: pure noise)")
    p.add_argument("--init", choices=list(INIT_MODES), default=None,
                   help="what the denoising starts from, noised to t = START x T: the latents' channel means, "
                        "pure noise, (capture) a first guess from the photo: the photo as basecolor with "
                        "flat maps, or the classical heuristic, or the channel means the model's levels head "
                        "predicts from the photo or --image, or the networks' own x0 estimate at t = T "
                        "(estimate; for a zero_snr model, read from the photo alone), or (capture) the maps the "
                        "model's direct estimator reads from the photo (estimator) (default: the model's "
                        "recommended, else mean)")
    p.add_argument("--control-scale", type=float, default=None,
                   help="capture: scale of the ControlNet's residuals, how strongly the photo steers "
                        "(default: the model's recommended, else 1)")
    p.add_argument("--seed", type=int, default=None, help="random seed (same seed, same result)")
    p.add_argument("--samples", type=int, default=1, help="number of variations")
    p.add_argument("--average", type=int, default=1, metavar="N",
                   help="make each result the per-pixel mean of N draws: an estimate of the posterior mean, "
                        "with lower expected error and less detail, N times the time (default: 1)")
    p.add_argument("--model", default=None, help="model folder (default: the shipped model)")
    p.add_argument("--device", choices=["cpu", "cuda", "mps"], default="cpu")
    p.add_argument("--export", default=None, metavar="FORMATS", help="glb,mtlx,usda,zip")
    p.add_argument("--preview", action=argparse.BooleanOptionalAction, default=True,
                   help="write render.png, clay.png and tiled.png (default: on)")
    p.add_argument("--patch-mode", choices=list(PATCH_MODES), default="grid",
                   help="patched diffusion: grid (default), overlap (MultiDiffusion), full")
    p.add_argument("--no-rolling", action="store_true", help="turn noise rolling off (ablation)")
    p.add_argument("--max-batch", type=int, default=8, help="patches per model call (memory)")
    p.add_argument("--no-multiscale", action="store_true", help="denoise at the target size directly")
    p.add_argument("--base", type=int, default=None, metavar="PX",
                   help="multiscale: start at the first halving of the output whose longer side is at most PX "
                        "(default: the model's training size, or for a capture the size it recommends)")
    p.add_argument("--upsample", choices=["latent", "decode"], default="latent",
                   help="multiscale upsampling of latents or of decoded maps")
    p.add_argument("--decode-mode", choices=list(DECODE_MODES), default="mean-match",
                   help="patched decoding (default: mean-match, the paper's)")
    p.add_argument("--overwrite", action="store_true", help="replace existing output folders")
    p.add_argument("--quiet", action="store_true", help="no progress bar or messages")



# --------------------------------------------------------------------------- training
#: The training augmentations, each a share of the samples (0-1): flag -> help.
AUGMENTATION_FLAGS = {
    "hue-aug": "share of samples whose basecolor and photo are turned by a random hue (0-1)",
    "zoom-aug": "share of samples (material and photo together) halved in size before the crop, for "
                "structures as small as in real photos (0-1; data at least twice the crop)",
    "relief-swap": "share of samples whose relief (normal, height) is put under another sample's basecolor, "
                   "roughness and metallic and photographed anew, so the relief must be read from the shading, "
                   "not the colour layout (0-1; 0 = off; the shards' recorded environment maps)",
    "relief-flip": "share of samples whose relief is turned inside out (height 1 - h, slopes negated) and "
                   "photographed anew, so which way it goes must be read from the shading (0-1; 0 = off)",
    "relief-flatten": "share of samples whose relief is made nearly flat (slopes times 0-0.1, colours kept) and "
                      "photographed anew, so that colour edges without shading are not taken for relief "
                      "(0-1; 0 = off)",
    "level-redraw": "share of samples whose overall levels (albedo brightness and chroma, roughness, relief "
                    "depth) are redrawn as --mix 2 draws them and photographed anew, so that the levels must be "
                    "read from the photo, not guessed from the category (0-1; 0 = off)",
    "albedo-invert": "share of samples whose basecolor's brightness is turned over (light parts dark, dark parts "
                     "light, hue and relief kept) and photographed anew, so that the low parts are not taken to be "
                     "the dark ones (0-1; 0 = off)",
}


TRAIN_FLAGS = ("preset", "init", "val_data", "max_steps", "max_minutes", "batch_size", "grad_accum", "lr", "warmup", "size",
               "mixed_precision", "seed", "save_every", "val_every", "log_every", "ema_decay", "gan_start",
               "lpips", "perceptual", "num_workers", "warm_start", "noise_offset", "level_swap", "map_weight",
               "schedule", "prediction", *(flag.replace("-", "_") for flag in AUGMENTATION_FLAGS))


def cmd_train(args: argparse.Namespace) -> int:
    from controlmat.train.config import make_config
    from controlmat.train.loop import TrainingStopped, train

    overrides = {k: getattr(args, k) for k in TRAIN_FLAGS}
    if args.gradient_checkpointing:
        overrides["gradient_checkpointing"] = True
    if args.deterministic:
        overrides["deterministic"] = True
    if args.decoder_only:
        overrides["train_encoder"] = False
    if args.measure_latent_mean:
        overrides["measure_latent_mean"] = True
    if args.normalize_height:
        overrides["normalize_height"] = True
    cfg = make_config(args.stage, args.data, args.out, args.config, **overrides)
    from controlmat.data.datasets import parse_data_mix

    for root, _ in parse_data_mix(cfg.data):
        if not Path(root).is_dir():
            raise InputError(f"{root}: no such data folder (make shards with `controlmat dataset synth` "
                             "or `controlmat dataset real`)")
    try:
        run = train(cfg, resume=args.resume, quiet=args.quiet)
    except TrainingStopped as e:  # SIGTERM / Ctrl-C: the state is saved; the shell's code for the signal
        print(f"controlmat: {e}", file=sys.stderr)
        return 128 + e.signum
    if not args.quiet:
        print(f"run folder: {run}")
    return EXIT_OK


def cmd_export_model(args: argparse.Namespace) -> int:
    import torch

    from controlmat.train.config import run_dir
    from controlmat.train.runs import export_model, replace_decoder

    card = Path(args.card).read_text(encoding="utf-8") if args.card else None
    dtype = {"fp16": torch.float16, "fp32": None}[args.dtype]
    sampling = {k: v for k, v in (("guidance", args.guidance), ("start", args.start), ("init", args.init),
                                  ("control_scale", args.control_scale), ("colour", args.colour),
                                  ("base", args.base))
                if v is not None} or None
    if args.start is not None and not 0 < args.start <= 1:
        raise InputError(f"--start must be in (0, 1], got {args.start}")
    if len(args.runs) == 1 and (Path(args.runs[0]) / "bundle.json").is_file():  # an exported model
        if not args.vae:
            raise InputError(f"{args.runs[0]} is an exported model: export-model MODEL takes --vae RUN, a decoder "
                             "fine-tuning run whose decoder replaces the model's (or give training runs)")
        dst = replace_decoder(args.runs[0], str(run_dir(args.vae)), args.output, dtype=dtype, card=card,
                              overwrite=args.overwrite, sampling=sampling)
    else:
        dst = export_model([str(run_dir(r)) for r in args.runs], args.output, dtype=dtype, card=card,
                           overwrite=args.overwrite, sampling=sampling,
                           vae=str(run_dir(args.vae)) if args.vae else None)
    if not args.quiet:
        print(f"wrote {dst}")
    return EXIT_OK



# --------------------------------------------------------------------------- serve
def cmd_serve(args: argparse.Namespace) -> int:
    from controlmat.app.server import serve
    from controlmat.models.bundle import verify_bundle
    from controlmat.models.shipped import default_model_dir

    verify_bundle(args.model or default_model_dir())  # fail now, not at the first job
    serve(args.host, args.port, data_dir=args.data, model_dir=args.model, device=args.device)
    return EXIT_OK


def tiling_note(meta: dict) -> str:
    """``, seam 1.02, border band 0.93`` for a tileable result (the worst map of each), else ''."""
    t = meta.get("tiling")
    if not t:
        return ""
    return f", seam {max(t['seam'].values()):.2f}, border band {min(t['band'].values()):.2f}"


# --------------------------------------------------------------------------- dataset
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


# --------------------------------------------------------------------------- eval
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


# --------------------------------------------------------------------------- parser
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


def build_parser() -> argparse.ArgumentParser:
    from controlmat import __version__
    from controlmat.material.presets import PRESETS, WRITE_PRESETS

    parser = argparse.ArgumentParser(
        prog="controlmat",
        description="ControlMat: tileable PBR materials from one photograph.",
    )
    parser.add_argument("--version", action="version", version=f"controlmat {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    def common_read(p: argparse.ArgumentParser, flag: str = "--preset") -> None:
        p.add_argument(flag, dest="from_preset" if flag != "--preset" else "preset",
                       choices=list(PRESETS), default=None,
                       help="naming preset of the source folder (default: detected)")
        p.add_argument("--normal", choices=["gl", "dx", "auto"], default=None,
                       help="normal convention of the source maps where detection is wrong; "
                       "auto: measured from the map's curl")
        p.add_argument("--resize", action="store_true",
                       help="resample maps whose size differs from the basecolor's")

    p = sub.add_parser("info", help="describe a material folder: maps, preset, sizes, "
                       "conventions, warnings")
    p.add_argument("folder", help="folder of maps")
    common_read(p)
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("convert", help="rewrite a material folder in another naming preset, "
                       "bit depth or normal convention, with exports")
    p.add_argument("src", help="source folder of maps")
    p.add_argument("dst", help="destination folder (must not exist unless --overwrite)")
    p.add_argument("--preset", choices=list(WRITE_PRESETS), default="controlmat",
                   help="naming preset to write (default: controlmat)")
    common_read(p, "--from-preset")
    p.add_argument("--out-normal", choices=["gl", "dx"], default="gl",
                   help="normal convention to write (default: gl)")
    p.add_argument("--bits", type=int, choices=[8, 16], default=None,
                   help="bits per channel of every map (default: 8, height 16)")
    p.add_argument("--height-exr", action="store_true", help="write height as 32-bit float EXR")
    p.add_argument("--export", default=None, metavar="FORMATS",
                   help="also write exports: comma-separated glb,mtlx,usda,zip")
    p.add_argument("--name", default=None, help="material name in file names (default: DST's name)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing destination")
    p.add_argument("--quiet", action="store_true", help="print nothing on success")
    p.set_defaults(func=cmd_convert)


    p = sub.add_parser("render", help="render a material folder: named light rigs or an HDR, "
                       "clay, tiling, sphere")
    p.add_argument("folder", help="folder of maps")
    p.add_argument("-o", "--output", required=True, help="output image: .png/.jpg (sRGB) or "
                   ".exr (linear HDR)")
    p.add_argument("--light", default="studio",
                   help="flash, sun, overcast, studio, or an environment map (.hdr/.exr)")
    p.add_argument("--rotate", type=float, default=0.0, help="rotate the environment (degrees)")
    p.add_argument("--size", type=int, default=None, help="longer side of the output (pixels)")
    p.add_argument("--clay", action="store_true", help="grey clay: the geometry only")
    p.add_argument("--tile", type=int, default=1, help="show an N x N tiling (seams show)")
    p.add_argument("--sphere", action="store_true", help="render on a sphere")
    p.add_argument("--shadows", action="store_true",
                   help="the relief shadows itself (ambient occlusion and sun shadows from the height, scaled "
                        "to match the normals), as in the training and evaluation photos; plane only")
    p.add_argument("--fov", type=float, default=None,
                   help="perspective camera field of view in degrees (default: orthographic)")
    p.add_argument("--ev", type=float, default=None, help="fixed exposure (default: automatic)")
    p.add_argument("--tonemap", choices=list(TONEMAPS), default="aces")
    p.add_argument("--normal", choices=["gl", "dx", "auto"], default=None,
                   help="normal convention of the maps where detection is wrong")
    p.add_argument("--resize", action="store_true", help="resample maps of other sizes")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("capture", help="estimate tileable PBR maps from photos (ControlMat)")
    p.add_argument("photos", nargs="+", help="photos of flat materials")
    _sampling_args(p)
    p.add_argument("--tileable", action="store_true", help="border inpainting + rolling: a material that tiles")
    p.add_argument("--square", action="store_true", help="centre-crop non-square photos")
    p.add_argument("--colour", choices=COLOUR_CHOICES, default=None,
                   help="anchor the basecolor to the photo (a post-process, not in the paper): its colour, by "
                        "one gain per channel (mean) or a smooth gain field (local); or its pixels, at the "
                        "capture's colour (detail) or brightness (photo), not with --tileable; for evenly lit "
                        "photos (default: the model's recommended, else off)")
    p.set_defaults(func=cmd_capture)

    p = sub.add_parser("generate", help="generate a tileable material from text, an image, or nothing")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--prompt", default=None, help="text description")
    group.add_argument("--image", default=None, help="reference image (global condition)")
    p.add_argument("--name", default=None, help="output subfolder name")
    _sampling_args(p)
    p.set_defaults(func=cmd_generate)

    p = sub.add_parser("init-model", help="write an untrained model bundle of a preset (random weights)")
    p.add_argument("-o", "--output", required=True)
    p.add_argument("--preset", default="tiny", choices=["tiny", "small"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_init_model)

    p = sub.add_parser("train", help="train a stage: vae | matgen | controlnet | prior | levels | estimator (Accelerate; "
                       "run under `accelerate launch` for several processes)")
    p.add_argument("stage", choices=list(STAGES))
    p.add_argument("--data", required=True,
                   help="folder of training shards, or several weighted as DIR@W,DIR@W (e.g. real@0.8,proc@0.2: "
                        "that share of the samples from each; no @W weighs 1)")
    p.add_argument("--out", required=True, help="run folder (a bare name goes under ~/.cache/controlmat/runs)")
    p.add_argument("--config", default=None, help="JSON or TOML file of settings (flags override it)")
    p.add_argument("--resume", action="store_true", help="continue the run from its latest state")
    p.add_argument("--preset", default=None, choices=["tiny", "small", "paper"])
    p.add_argument("--init", default=None, help="parent run (vae for matgen; matgen for controlnet, prior, levels; optional for estimator, "
                        "whose export then carries the parent's networks), or an exported model folder (its networks)")
    p.add_argument("--warm-start", default=None,
                   help="a run of the same stage, or a model folder, whose trained weights this new run starts from")
    p.add_argument("--measure-latent-mean", action="store_true",
                   help="matgen --init MODEL_DIR: measure the latents' channel means (where sampling starts) on "
                        "this run's validation data, not the model's (for new training data)")
    p.add_argument("--normalize-height", action="store_true",
                   help="stretch each training crop's height to [0, 1] (the paper's normalised height); set on "
                        "the VAE run, and every run over that VAE must set it too")
    p.add_argument("--noise-offset", type=float, default=None,
                   help="matgen/controlnet: std of a per-sample, per-channel constant added to the training noise "
                        "(offset noise; 0 = the paper's)")
    for flag, text in AUGMENTATION_FLAGS.items():  # shares of the training samples, 0-1
        p.add_argument(f"--{flag}", type=float, default=None, help=text)
    p.add_argument("--schedule", choices=("scaled_linear", "zero_snr"), default=None,
                   help="matgen: the noise schedule (default: the warm start's, else scaled_linear, the paper's); "
                        "zero_snr makes x_T pure noise (Lin et al. 2024) and implies --prediction v. A controlnet or "
                        "prior run takes its MatGen's")
    p.add_argument("--prediction", choices=("epsilon", "v"), default=None,
                   help="matgen: what the networks output, the noise (the paper's) or v (default: see --schedule)")
    p.add_argument("--level-swap", type=float, default=None,
                   help="controlnet: share of the timesteps, from the top, where x_t is moved to the training "
                        "means' levels and the target kept, so the levels are read from the photo (0-1; 0 = off)")
    p.add_argument("--map-weight", type=float, default=None,
                   help="controlnet: weight of a loss on the maps decoded from the x_0 estimate (the metrics' "
                        "terms: basecolor, roughness, metallic L1, normal cosine, height correlation; 0 = off)")
    p.add_argument("--val-data", default=None, help="held-out shards for validation")
    p.add_argument("--max-steps", type=int, default=None)
    p.add_argument("--max-minutes", type=float, default=None, metavar="MIN",
                   help="stop after this many minutes of wall clock (at the last step that fits, by the mean step "
                        "time), save the state and exit 0; --resume continues. SIGTERM and Ctrl-C also stop at the "
                        "end of the step in progress and save (exit 143 and 130)")
    p.add_argument("--batch-size", type=int, default=None)
    p.add_argument("--grad-accum", type=int, default=None)
    p.add_argument("--lr", type=float, default=None)
    p.add_argument("--warmup", type=int, default=None)
    p.add_argument("--size", type=int, default=None, help="training crop in pixels (default: the preset's)")
    p.add_argument("--mixed-precision", choices=["no", "fp16", "bf16"], default=None)
    p.add_argument("--gradient-checkpointing", action="store_true")
    p.add_argument("--deterministic", action="store_true", help="deterministic algorithms only")
    p.add_argument("--decoder-only", action="store_true",
                   help="VAE: fine-tune the decoder of the --init vae run only (the latent space stays valid)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--save-every", type=int, default=None)
    p.add_argument("--val-every", type=int, default=None)
    p.add_argument("--log-every", type=int, default=None)
    p.add_argument("--ema-decay", type=float, default=None)
    p.add_argument("--gan-start", type=int, default=None, help="VAE: step that switches the patch GAN on")
    p.add_argument("--perceptual", choices=["auto", "lpips", "render", "none"], default=None)
    p.add_argument("--lpips", default=None, help="LPIPS weights (safetensors) for the VAE's perceptual loss")
    p.add_argument("--num-workers", type=int, default=None, help="DataLoader workers")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("export-model", help="write a model bundle from training runs (and their parents)")
    p.add_argument("runs", nargs="+", help="run folders or names, e.g. the controlnet and prior runs; or one exported "
                                           "model folder, whose decoder --vae replaces")
    p.add_argument("-o", "--output", required=True)
    p.add_argument("--dtype", choices=["fp16", "fp32"], default="fp16")
    p.add_argument("--card", default=None, help="model card (markdown) to ship as README.md")
    p.add_argument("--guidance", type=float, default=None, help="the guidance scale to recommend in bundle.json")
    p.add_argument("--start", type=float, default=None,
                   help="the start (fraction of T) to recommend in bundle.json (bench/studies/sampling.py measures it)")
    p.add_argument("--init", choices=list(INIT_MODES), default=None,
                   help="the capture init to recommend in bundle.json (bench/studies/sampling.py measures it)")
    p.add_argument("--control-scale", type=float, default=None,
                   help="the ControlNet scale to recommend in bundle.json (bench/studies/sampling.py measures it)")
    p.add_argument("--colour", choices=COLOUR_CHOICES, default=None,
                   help="the capture colour anchoring to recommend in bundle.json (bench/studies/sampling.py measures it)")
    p.add_argument("--base", type=int, default=None, metavar="PX",
                   help="the multiscale ladder's base size to recommend in bundle.json (bench/studies/sampling.py measures it)")
    p.add_argument("--vae", default=None, help="a decoder fine-tuning run whose decoder replaces the runs' own")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_export_model)

    p = sub.add_parser("serve", help="the local web app: upload a photo, watch it captured, preview it in 3D")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--model", default=None, help="model folder (default: the shipped model)")
    p.add_argument("--device", choices=["cpu", "cuda", "mps"], default="cpu")
    p.add_argument("--data", default=str(Path.home() / ".cache" / "controlmat" / "app"),
                   help="folder of jobs and results (kept across restarts)")
    p.set_defaults(func=cmd_serve)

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
    p.add_argument("--steps", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--seeds", type=int, default=1, metavar="N",
                   help="capture each photo N times, at seeds --seed to --seed + N - 1, and score each material by the "
                        "mean over them; the report gives the spread of the means over the seeds (one seed shares "
                        "one draw of the noise's overall levels over every material)")
    p.add_argument("-o", "--output", required=True, help="report folder")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_eval)

    from controlmat import demo

    demo.register(sub)
    return parser


class Terminated(BaseException):
    """SIGTERM, raised where the program is, so that it unwinds as Ctrl-C does: every output
    is written to a temporary name and renamed when complete, so nothing half-written stays."""


def _terminated(signum, frame) -> None:
    raise Terminated()


def main(argv: list[str] | None = None) -> int:
    import signal

    parser = build_parser()
    args = parser.parse_args(argv)
    previous = None
    if signal.getsignal(signal.SIGTERM) in (signal.SIG_DFL, None):  # not where a caller has its own
        import threading

        if threading.current_thread() is threading.main_thread():
            previous = signal.signal(signal.SIGTERM, _terminated)
    try:
        return _run(args)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _run(args: argparse.Namespace) -> int:
    debug = args.debug
    try:
        with warnings.catch_warnings():
            install_warnings()
            return args.func(args)
    except InputError as e:
        if debug:
            raise
        print(f"controlmat: error: {e}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print("controlmat: interrupted", file=sys.stderr)
        return 130
    except Terminated:
        print("controlmat: terminated", file=sys.stderr)
        return 143
    except Exception as e:  # a bug: say so, and how to get the details
        if debug:
            raise
        print(f"controlmat: internal error: {type(e).__name__}: {e}\n"
              "  run again with --debug for the traceback, and please report it",
              file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
