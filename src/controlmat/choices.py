"""The names and bounds of the options that the command line offers, in a module without
torch, so that `controlmat --help` builds its parser at once and bad options are refused
before anything heavy loads; the modules that implement them import them from here."""

from controlmat.errors import InputError

#: Capture colour anchoring (material.colour).
COLOUR_MODES = ("off", "mean", "local", "detail", "photo")
#: Evening a photo's broad lighting before a capture (material.lighting): never, always, or
#: only for a photo lit as unevenly as by a flash.
EVEN_LIGHT_MODES = ("off", "on", "auto")
#: Samplers (diffusion.sampler): DDIM (the paper's), DPM-Solver++ 2M, UniPC.
SAMPLERS = ("ddim", "dpm", "unipc")
#: The denoiser's arithmetic (pipeline): float32, or bfloat16 autocast (for CPUs and GPUs
#: with bfloat16 units; on an AVX2 CPU without them it is several times slower).
PRECISIONS = ("fp32", "bf16")
#: What the denoising starts from (pipeline).
INIT_MODES = ("mean", "noise", "photo", "heuristic", "levels", "estimate", "estimator")
#: What a tileable capture starts its border band from (pipeline, diffusion.blend):
#: - mean: the latents' channel means (the photo's own border does not tile), the band
#:   masked for the model to redraw (Sec. 5.2);
#: - offset: the first guess and the blended estimate made to tile by the offset fill
#:   (material.tiling: a quiet line from the middle rolled onto the border, cross-faded), the
#:   band still masked: the model redraws it from the estimate's texture;
#: - photo: as offset, and the model sees the photo made to tile in the band, not a mask:
#:   the band is captured from the filled photo as the rest is from the photo.
BORDER_FILLS = ("mean", "offset", "photo")
#: Patched diffusion (diffusion.patching).
PATCH_MODES = ("grid", "overlap", "full")
#: Patched VAE decoding (diffusion.decode).
DECODE_MODES = ("full", "naive", "overlap", "mean-match")
#: Noise schedules and network outputs (diffusion.schedule).
SCHEDULES = ("scaled_linear", "zero_snr")
PREDICTIONS = ("epsilon", "v")
#: Training stages (train.config).
STAGES = ("vae", "matgen", "controlnet", "prior", "levels", "estimator")
#: The estimator's height loss (train.config.TrainConfig.height_loss).
HEIGHT_LOSSES = ("absolute", "stretched", "correlation")
#: Tone mappings of the renders (render.tonemap).
TONEMAPS = ("clip", "reinhard", "aces")
#: Export formats (material.export).
EXPORT_FORMATS = ("glb", "mtlx", "usda", "zip")
#: Output sides in pixels, and the multiple they are rounded to (8 x 8: three halvings of
#: multiscale stay on the latent grid; deeper ladders round each scale to 8).
MIN_SIZE, MAX_SIZE = 64, 8192
SIZE_UNIT = 64
#: A photo's short side must have at least this many pixels to be captured.
MIN_PHOTO = 64


def parse_exports(value: str | None) -> list[str]:
    """'glb,mtlx' -> ['glb', 'mtlx'], refusing unknown formats."""
    if not value:
        return []
    formats = [v.strip().lower() for v in value.split(",") if v.strip()]
    bad = [f for f in formats if f not in EXPORT_FORMATS]
    if bad:
        raise InputError(f"unknown export format {', '.join(bad)}; choose from {', '.join(EXPORT_FORMATS)}")
    return formats


def round_size(w: float, h: float) -> tuple[int, int]:
    """Each side rounded to a multiple of SIZE_UNIT (at least one unit)."""
    return tuple(max(SIZE_UNIT, int(round(v / SIZE_UNIT)) * SIZE_UNIT) for v in (w, h))


def parse_size(value: str | None) -> tuple[str, tuple[int, int]] | None:
    """``--size``: ``N`` -> ("long", (N, N)), the longer side (the photo's aspect kept);
    ``WxH`` -> ("exact", (W, H)); each side within MIN_SIZE .. MAX_SIZE."""
    if value is None:
        return None
    try:
        if "x" in value.lower():
            w, h = value.lower().split("x")
            kind, wh = "exact", (int(w), int(h))
        else:
            kind, wh = "long", (int(value), int(value))
    except ValueError:
        raise InputError(f"--size must be N or WxH (e.g. 1024 or 1024x768), got {value!r}") from None
    for side in wh:
        if not MIN_SIZE <= side <= MAX_SIZE:
            raise InputError(f"--size must be between {MIN_SIZE} and {MAX_SIZE} pixels per side, got {value}")
    return kind, wh


def output_size(size: tuple[str, tuple[int, int]] | None, photo_wh: tuple[int, int] | None,
                square: bool = False) -> tuple[tuple[int, int], tuple[float, float]]:
    """The output (W, H), rounded to SIZE_UNIT, and the size asked for before rounding: an
    exact ``WxH``; ``N`` (default 512) on the longer side of the photo (``photo_wh``, after
    any ``square`` crop), or N x N without a photo."""
    kind, (w, h) = size or ("long", (512, 512))
    if kind == "long" and photo_wh is not None and not square:
        pw, ph = photo_wh
        scale = w / max(pw, ph)
        w, h = pw * scale, ph * scale
    return round_size(w, h), (w, h)
