"""``controlmat capture``, ``generate``, ``init-model`` and ``serve``: the model at work."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from controlmat.choices import (
    BORDER_FILLS,
    DECODE_MODES,
    EVEN_LIGHT_MODES,
    INIT_MODES,
    PATCH_MODES,
    PRECISIONS,
    SAMPLERS,
)
from controlmat.choices import COLOUR_MODES as COLOUR_CHOICES
from controlmat.cli.common import (
    EXIT_INPUT,
    EXIT_OK,
    check_output,
    check_photo,
    load_model,
    planned_size,
    sampling_options,
    tiling_note,
)
from controlmat.errors import InputError
from controlmat.progress import ProgressBar


def cmd_capture(args: argparse.Namespace) -> int:
    from controlmat.choices import parse_exports, parse_size

    # 1. every input checked from headers and flags alone, before torch and the model load
    exports = parse_exports(args.export)
    parse_size(args.size)
    out = Path(args.output)
    check_output(out)
    ignored = [flag for flag, value in (("--border-fill", args.border_fill), ("--mend-seams", args.mend_seams)) if value]
    if ignored and not args.tileable:
        raise InputError(f"{' and '.join(ignored)} shape the tile border of a --tileable capture, and this capture "
                         "does not tile: add --tileable, or leave them out")
    if args.mask and len(args.photos) != 1:
        raise InputError(f"--mask {args.mask}: a mask is drawn over one photo; give one photo with it, not "
                         f"{len(args.photos)}")
    failures: list[str] = []
    planned: list[tuple[Path, tuple[int, int]]] = []
    for path in map(Path, args.photos):
        try:
            wh = check_photo(path)
        except InputError as e:
            failures.append(str(e))
            print(f"controlmat: error: {e}", file=sys.stderr)
            continue
        if args.mask:  # a bad mask is an error of the command, not of one photo: it stops here
            from controlmat.material.images import check_mask

            check_mask(Path(args.mask), wh)
        try:
            planned.append((path, planned_size(args, wh, path.name)))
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

    import torch

    from controlmat.material.images import read_mask
    from controlmat.material.io import load_photo
    from controlmat.models.bundle import sha256
    from controlmat.outputs import output_name, write_result
    from controlmat.pipeline import capture, scales, total_units

    base = sampling_options(args)
    bundle = load_model(args)
    failures: list[str] = []
    for path, size in planned:
        try:
            options = replace(base, size=size).check()
            names = [output_name(path.stem, k, options.samples) for k in range(options.samples)]
            for name in names:
                if (out / name).exists() and not args.overwrite:
                    raise InputError(f"{out / name}: already exists; pass --overwrite to replace it")
            photo = load_photo(path, reduce_to=max(size))
            mask = torch.from_numpy(read_mask(args.mask, reduce_to=max(size))) if args.mask else None
            sizes = scales(bundle, size, options)
            bar = ProgressBar(total_units(bundle, sizes, options, masked=mask is not None) * options.samples, path.name,
                              args.quiet)
            try:
                results = capture(photo, bundle, options, mask=mask, progress=bar)
            finally:
                bar.close()
            for name, result in zip(names, results, strict=True):
                result.meta["photo"] = str(path)
                if args.mask:
                    result.meta["mask"] = {**result.meta.get("mask", {}), "file": str(args.mask),
                                           "sha256": sha256(Path(args.mask))}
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

    options = replace(sampling_options(args), size=(w, h)).check()
    names = [output_name(stem, k, options.samples) for k in range(options.samples)]
    for name in names:
        if (out / name).exists() and not args.overwrite:
            raise InputError(f"{out / name}: already exists; pass --overwrite to replace it")
    image = load_photo(args.image) if args.image else None
    bundle = load_model(args)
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


def cmd_serve(args: argparse.Namespace) -> int:
    from controlmat.app.server import serve
    from controlmat.models.bundle import verify_bundle
    from controlmat.models.shipped import default_model_dir

    verify_bundle(args.model or default_model_dir())  # fail now, not at the first job
    serve(args.host, args.port, data_dir=args.data, model_dir=args.model, device=args.device)
    return EXIT_OK



def _sampling_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("-o", "--output", required=True, help="output folder (one subfolder per material)")
    p.add_argument("--size", default=None, help="output size: N or WxH (default: 512 on the longer side)")
    p.add_argument("--steps", type=int, default=None,
                   help="sampler steps at the base scale (default: the model's recommended, else 50 as in the paper)")
    p.add_argument("--sampler", choices=list(SAMPLERS), default=None,
                   help="ddim (the paper's), dpm (DPM-Solver++ 2M) or unipc: the multistep solvers reach DDIM's "
                        "result in fewer --steps (default: the model's recommended, else ddim)")
    p.add_argument("--precision", choices=list(PRECISIONS), default=None,
                   help="the denoiser's arithmetic: fp32, or bf16 (bfloat16 autocast, for a CPU or GPU with "
                        "bfloat16 units; results differ slightly, and without those units it is several times "
                        "slower) (default: the model's recommended, else fp32)")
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
    p.add_argument("--inpaint-start", type=float, default=None, metavar="F",
                   help="capture from a guess: draw what it inpaints (the tile border, the --mask region) first "
                        "from t = F x T, then everything from --start (default: the model's recommended, else "
                        "one pass from --start)")
    p.add_argument("--estimate-blend", type=float, default=None, metavar="W",
                   help="capture: blend the model's direct estimate into the final maps at W (0-1): lower "
                        "error, less detail; never in the tile border or the --mask region (default: the "
                        "model's recommended, else 0)")
    p.add_argument("--estimate-maps", default=None, metavar="MAP=W,...",
                   help="capture: shares of their own for some maps over --estimate-blend, e.g. height=1,metallic=0 "
                        "(maps: basecolor, normal, height, roughness, metallic, opacity; none: no map of its own; "
                        "default: the model's recommended)")
    p.add_argument("--relief", type=float, default=None, metavar="A",
                   help="draw the relief at A (0-1) of its depth, the normals' slopes and the height's spread "
                        "scaled alike: 1 as the model draws it, 0 flat (not in the paper; default: the model's "
                        "recommended for a capture, else 1)")
    p.add_argument("--roughness-strength", type=float, default=None, metavar="B",
                   help="pull the roughness towards 0.5: r -> 0.5 + B (r - 0.5), 1 as the model draws it, 0 the "
                        "constant (not in the paper; default: the model's recommended for a capture, else 1)")
    p.add_argument("--metal-floor", action=argparse.BooleanOptionalAction, default=None,
                   help="make faint metalness 0: below 0.1 none, ramped in smoothly up to 0.3, kept above; a "
                        "non-metal's capture often holds a little (not in the paper; default: the model's "
                        "recommended, else on)")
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
    p.add_argument("--max-batch", type=int, default=None, metavar="N",
                   help="patches per model call (memory; default: sized to the device, 16 per CPU thread)")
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



def register(sub) -> None:
    p = sub.add_parser("capture", help="estimate tileable PBR maps from photos (ControlMat)")
    p.add_argument("photos", nargs="+", help="photos of flat materials")
    _sampling_args(p)
    p.add_argument("--tileable", action="store_true", help="border inpainting + rolling: a material that tiles")
    p.add_argument("--border-fill", choices=list(BORDER_FILLS), default=None,
                   help="--tileable: start the border band from the latents' means, masked for the model to "
                        "redraw (mean, the paper's); from the guess and blended estimate made to tile, their "
                        "middle rolled onto the border and cross-faded, still masked (offset); or as offset, "
                        "with the model seeing the photo made to tile there, not a mask (photo) (default: the "
                        "model's recommended, else mean)")
    p.add_argument("--mend-seams", action=argparse.BooleanOptionalAction, default=None,
                   help="--tileable: make the finished maps tile once more, the border band cut in from the "
                        "maps rolled to a line where every map steps as ordinary neighbours do, along the path "
                        "where the two differ least "
                        "(default: the model's recommended, else off)")
    p.add_argument("--square", action="store_true", help="centre-crop non-square photos")
    p.add_argument("--mask", default=None, metavar="MASK.png",
                   help="inpainting (the paper's): white marks a region to regenerate from the surrounding material "
                        "(a highlight, a stain, a cable); any size of the photo's shape; one photo")
    p.add_argument("--photo-height", type=float, default=None, metavar="W",
                   help="add the photo's brightness to the height, at W (0-1) of the height's own spread: on "
                        "real materials cavities and grooves are darker (not in the paper; not with --tileable, "
                        "the photo does not tile; default: the model's recommended, else 0)")
    p.add_argument("--even-light", choices=EVEN_LIGHT_MODES, default=None,
                   help="divide out the photo's broad lighting first (not in the paper): a flash's falloff "
                        "and highlight, a window's gradient; the texture and the mean brightness are kept, a "
                        "colour change over the whole photo is taken for light; auto: only for a photo lit as "
                        "unevenly as by a flash (default: the model's recommended, else off)")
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

    p = sub.add_parser("serve", help="the local web app: upload a photo, watch it captured, preview it in 3D")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--model", default=None, help="model folder (default: the shipped model)")
    p.add_argument("--device", choices=["cpu", "cuda", "mps"], default="cpu")
    p.add_argument("--data", default=str(Path.home() / ".cache" / "controlmat" / "app"),
                   help="folder of jobs and results (kept across restarts)")
    p.set_defaults(func=cmd_serve)
