"""What the commands share: input checks made before anything heavy runs, the model
and sampling options from the flags, and the one-line summaries of results."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from controlmat.errors import InputError

EXIT_OK, EXIT_INTERNAL, EXIT_INPUT = 0, 1, 2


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



def load_model(args: argparse.Namespace):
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


def estimate_maps_arg(args: argparse.Namespace) -> dict[str, float] | None:
    """--estimate-maps read (diffusion.options.parse_estimate_maps), or None where not given."""
    from controlmat.diffusion.options import parse_estimate_maps

    text = getattr(args, "estimate_maps", None)
    return None if text is None else parse_estimate_maps(text)


def sampling_options(args: argparse.Namespace):
    from controlmat.pipeline import SamplingOptions

    return SamplingOptions(
        size=None, steps=args.steps, sampler=args.sampler, guidance=args.guidance, seed=args.seed,
        samples=args.samples, average=args.average, tileable=getattr(args, "tileable", False), patch_mode=args.patch_mode,
        rolling=not args.no_rolling, max_batch=args.max_batch, multiscale=not args.no_multiscale, base=args.base,
        upsample=args.upsample, decode_mode=args.decode_mode, square=getattr(args, "square", False),
        start=args.start, init=args.init, control_scale=getattr(args, "control_scale", None),
        colour=getattr(args, "colour", None), estimate_blend=getattr(args, "estimate_blend", None),
        estimate_maps=estimate_maps_arg(args),
        inpaint_start=getattr(args, "inpaint_start", None), border_fill=getattr(args, "border_fill", None),
        mend_seams=getattr(args, "mend_seams", None), even_light=getattr(args, "even_light", None),
        precision=getattr(args, "precision", None), relief=getattr(args, "relief", None),
        roughness_strength=getattr(args, "roughness_strength", None), photo_height=getattr(args, "photo_height", None),
        metal_floor=getattr(args, "metal_floor", None),
    ).check()


def tiling_note(meta: dict) -> str:
    """``, seam 1.02, border band 0.93`` for a tileable result (the worst map of each), else ''."""
    t = meta.get("tiling")
    if not t:
        return ""
    return f", seam {max(t['seam'].values()):.2f}, border band {min(t['band'].values()):.2f}"
