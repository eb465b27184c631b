"""The sampling's options (:class:`SamplingOptions`, every switch of capture() and generate(),
checked with messages for people), what the model fills in of them (:func:`model_defaults`)
and what a sampling returns (:class:`Result`)."""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

from controlmat.choices import (
    BORDER_FILLS,
    EVEN_LIGHT_MODES,
    INIT_MODES,
    MAX_SIZE,
    MIN_SIZE,
    PRECISIONS,
    SAMPLERS,
)
from controlmat.diffusion.blend import MAP_NAMES, map_shares
from controlmat.diffusion.decode import DECODE_MODES
from controlmat.diffusion.patching import PATCH_MODES
from controlmat.errors import ControlmatError, InputError
from controlmat.material.colour import COLOUR_MODES, PHOTO_MODES, check_tileable
from controlmat.material.maps import MaterialMaps
from controlmat.material.strength import check_strength
from controlmat.models.presets import DOWNSAMPLE

if TYPE_CHECKING:
    from controlmat.models.bundle import Bundle

MAX_AVERAGE = 64
UPSAMPLE_MODES = ("latent", "decode")
#: Where the base scale starts, at t = start x T (INIT_MODES):
#: - mean: q(x_t) around the latents' channel means (see initial_latent);
#: - noise: N(0, I) at t = T (the textbook start; start must be 1);
#: - photo, heuristic (capture only): q(x_t) around the latent of a first guess made from
#:   the photo alone (controlmat.baselines: the photo as basecolor with flat constant maps, or
#:   the classical heuristic), as SDEdit starts from a guide image. The guess keeps the
#:   photo's layout and colour at every pixel, which an undertrained model loses from noise;
#:   the diffusion then only has to correct it, from t = start x T down;
#: - levels: q(x_t) around the channel means that the model's levels head predicts from the
#:   photo (capture) or the reference image (generate --image; the training means without
#:   one). Only the overall levels come from the photo, not its layout (see LevelsHead);
#: - estimate: q(x_t) around the networks' own one-step x_0 estimate at t = T (see
#:   estimate_start; for a zero_snr model, made from the photo and condition alone);
#: - estimator (capture only): q(x_t) around the latent of the maps that the model's direct
#:   estimator (models.estimator, not in the paper) reads from the photo, a guess like photo
#:   and heuristic but learnt.
GUESS_INITS = ("photo", "heuristic", "estimator")


@dataclass(frozen=True)
class SamplingOptions:
    """Every switch of the sampling; defaults follow the paper where it says."""

    size: tuple[int, int] | None = None  # (width, height); None: 512 on the longer side
    steps: int | None = None  # sampler steps at the base scale; None: the model's recommended (50, the paper's, if none)
    sampler: str | None = None  # ddim | dpm | unipc (SAMPLERS); None: the model's recommended (ddim if none)
    guidance: float | None = None  # classifier-free guidance; None: the model's recommended (3.0 if none)
    eta: float = 0.0
    seed: int | None = None
    samples: int = 1
    average: int = 1  # each result is the per-pixel mean of this many draws (controlmat's, not the paper's): see mean_of_draws
    tileable: bool = False  # border inpainting (Sec. 5.2), with rolling
    border: float = 1 / 16
    patch: int | None = None  # latent patch size p; None: the model's training size
    patch_mode: str = "grid"  # grid | overlap | full
    rolling: bool = True  # noise rolling (Alg. 1)
    max_batch: int | None = None  # patches per model call; None: sized to the device (patch_batch)
    multiscale: bool = True  # Sec. 5.3; False: denoise at the target size directly
    base: int | None = None  # px: the ladder starts at the first halving of the target whose longer side is at most this; None: the model's recommended for a capture, else its training size
    upsample: str = "latent"  # latent | decode (decode, upsample the maps, re-encode)
    strength: float = 0.5  # re-noising strength of each doubling (fraction of T)
    refine_steps: int | None = None  # steps of a doubling at strength 1; None: the model's recommended (else steps)
    start: float | None = None  # the base scale starts at t = start x T; None: the model's recommended (1.0 if none)
    init: str | None = None  # the base scale's start: mean | noise | photo | heuristic | levels | estimate (INIT_MODES); None: the model's recommended (mean if none)
    decode_mode: str = "mean-match"  # full | naive | overlap | mean-match
    control_scale: float | None = None  # ControlNet residual scale; None: the model's recommended (1.0 if none)
    square: bool = False  # centre-crop non-square photos instead of keeping the aspect
    inpaint_start: float | None = None  # capture from a guess (GUESS_INITS): what it inpaints (tile border, mask) is first drawn from t = inpaint_start x T, then all goes on from start; None: the model's recommended (else one pass)
    estimate_blend: float | None = None  # capture: the direct estimate's share in the final maps (diffusion/blend.py; controlmat's); None: the model's recommended (0 if none)
    estimate_maps: dict[str, float] | None = None  # capture: shares of their own for some maps, over estimate_blend ({"height": 1.0}; diffusion/blend.py MAP_NAMES); None: the model's recommended ({} if none)
    border_fill: str | None = None  # tileable capture: mean | offset | photo, what the border band starts from (BORDER_FILLS); None: the model's recommended (mean if none)
    mend_seams: bool | None = None  # tileable capture: the finished maps made to tile once more, the band cut in from them rolled to a line chosen in them (material.tiling.mend_seams; controlmat's); None: the model's recommended (off if none)
    precision: str | None = None  # fp32 | bf16 (PRECISIONS): the U-Net and ControlNet under bfloat16 autocast; None: the model's recommended (fp32 if none)
    even_light: str | None = None  # capture: off | on | auto (EVEN_LIGHT_MODES), the photo's broad lighting divided out first (material.lighting; controlmat's); None: the model's recommended (off if none)
    relief: float | None = None  # capture: the relief drawn at this share of its depth, 1 as drawn, 0 flat (material.strength; controlmat's); None: the model's recommended (1 if none)
    roughness_strength: float | None = None  # capture: the roughness pulled towards 0.5, 1 as drawn, 0 the constant (material.strength); None: the model's recommended (1 if none)
    metal_floor: bool | None = None  # capture and generate: faint metalness (below 0.1, ramped in up to 0.3) made 0 (material.strength.floor_metallic; controlmat's); None: the model's recommended (on if none)
    photo_height: float | None = None  # capture, not tileable: the photo's brightness added to the height at this share of its spread (material.strength.photo_height; controlmat's); None: the model's recommended (0 if none)
    colour: str | None = None  # capture: anchor the basecolor to the photo, off | mean | local | detail | photo (material.colour); None: the model's recommended (off if none; local for a tileable capture when it is detail or photo)

    def check(self) -> SamplingOptions:
        if self.guidance is not None and not 0 <= self.guidance <= 50:
            raise InputError(f"--guidance must be between 0 and 50, got {self.guidance}")
        if self.patch_mode not in PATCH_MODES:
            raise InputError(f"patch mode must be one of {', '.join(PATCH_MODES)}")
        if self.decode_mode not in DECODE_MODES:
            raise InputError(f"decode mode must be one of {', '.join(DECODE_MODES)}")
        if self.upsample not in UPSAMPLE_MODES:
            raise InputError(f"upsample must be one of {', '.join(UPSAMPLE_MODES)}")
        for name, n in (("--steps", self.steps), ("refine steps", self.refine_steps)):
            if n is not None and not 1 <= n <= 1000:
                raise InputError(f"{name} must be between 1 and 1000, got {n}")
        if self.samples < 1:
            raise InputError(f"--samples must be at least 1, got {self.samples}")
        if not 1 <= self.average <= MAX_AVERAGE:
            raise InputError(f"--average must be between 1 and {MAX_AVERAGE}, got {self.average}")
        if self.max_batch is not None and self.max_batch < 1:
            raise InputError("max_batch must be at least 1")
        if self.base is not None and not MIN_SIZE <= self.base <= MAX_SIZE:
            raise InputError(f"--base must be between {MIN_SIZE} and {MAX_SIZE} pixels, got {self.base}")
        if not 0 < self.strength <= 1:
            raise InputError(f"strength must be in (0, 1], got {self.strength}")
        if self.start is not None and not 0 < self.start <= 1:
            raise InputError(f"--start must be in (0, 1], got {self.start}")
        if self.inpaint_start is not None and not 0 < self.inpaint_start <= 1:
            raise InputError(f"--inpaint-start must be in (0, 1], got {self.inpaint_start}")
        if self.estimate_blend is not None and not 0 <= self.estimate_blend <= 1:
            raise InputError(f"--estimate-blend must be between 0 and 1, got {self.estimate_blend}")
        check_estimate_maps(self.estimate_maps)
        if self.control_scale is not None and not 0 <= self.control_scale <= 10:
            raise InputError(f"--control-scale must be between 0 and 10, got {self.control_scale}")
        if self.sampler is not None and self.sampler not in SAMPLERS:
            raise InputError(f"--sampler must be one of {', '.join(SAMPLERS)}, got {self.sampler!r}")
        if self.eta and self.sampler not in (None, "ddim"):
            raise InputError(f"eta is DDIM's: the {self.sampler} solver is deterministic")
        if self.init is not None and self.init not in INIT_MODES:
            raise InputError(f"--init must be one of {', '.join(INIT_MODES)}, got {self.init!r}")
        if self.border_fill is not None and self.border_fill not in BORDER_FILLS:
            raise InputError(f"--border-fill must be one of {', '.join(BORDER_FILLS)}, got {self.border_fill!r}")
        if self.precision is not None and self.precision not in PRECISIONS:
            raise InputError(f"--precision must be one of {', '.join(PRECISIONS)}, got {self.precision!r}")
        if self.colour is not None and self.colour not in COLOUR_MODES:
            raise InputError(f"--colour must be one of {', '.join(COLOUR_MODES)}, got {self.colour!r}")
        if self.even_light is not None and self.even_light not in EVEN_LIGHT_MODES:
            raise InputError(f"--even-light must be one of {', '.join(EVEN_LIGHT_MODES)}, got {self.even_light!r}")
        check_strength("--relief", self.relief)
        check_strength("--roughness-strength", self.roughness_strength)
        check_tileable(self.colour, self.tileable)
        check_strength("--photo-height", self.photo_height)
        if self.photo_height and self.tileable:
            raise InputError("--photo-height adds the photo's brightness to the height, and the photo does not tile: "
                             "leave it out (or 0) for a tileable material")
        if self.init == "noise" and self.start not in (None, 1.0):
            raise InputError("--init noise starts at t = T: it takes no --start below 1")
        if self.size is not None:
            for s in self.size:
                if not MIN_SIZE <= s <= MAX_SIZE:
                    raise InputError(f"--size must be between {MIN_SIZE} and {MAX_SIZE} pixels per side, "
                                     f"got {self.size[0]}x{self.size[1]}")
        return self


@dataclass
class Result:
    """One material and how it was made."""

    maps: MaterialMaps
    meta: dict = field(default_factory=dict)


Progress = Callable[[int], None]  # called with the number of units done since the last call


def with_oom_retry(run: Callable[[SamplingOptions], Result], options: SamplingOptions) -> Result:
    """Run; on running out of memory, halve the patch batch and retry, then explain."""
    import torch

    while True:
        try:
            return run(options)
        except (torch.OutOfMemoryError, RuntimeError) as e:
            if "out of memory" not in str(e).lower() and not isinstance(e, torch.OutOfMemoryError):
                raise
            if options.max_batch <= 1:
                raise ControlmatError(
                    "ran out of memory even with one patch per batch; use a smaller --size, a smaller "
                    "--patch, or another --device") from None
            warnings.warn(f"out of memory with {options.max_batch} patches per batch; retrying with "
                          f"{options.max_batch // 2}", stacklevel=2)
            options = replace(options, max_batch=options.max_batch // 2)


#: Patches per denoising call on a CPU: the small preset's patches are 16 x 16 latents, too
#: small for one call to keep the threads busy; the time per patch is least at about 16
#: patches a call on 1 thread and 32 on 2 (bench/models.py, "patches per call": 22 and 11 ms,
#: against 24 and 16 ms at the earlier fixed 8).
CPU_PATCHES_PER_THREAD = 16
MIN_CPU_BATCH, MAX_CPU_BATCH = 16, 128
#: Patches per call on a GPU (out of memory halves it: with_oom_retry).
GPU_BATCH = 32


def patch_batch(device) -> int:
    """The default patches per denoising call on ``device`` (a torch.device)."""
    import torch

    if device.type != "cpu":
        return GPU_BATCH
    return min(MAX_CPU_BATCH, max(MIN_CPU_BATCH, CPU_PATCHES_PER_THREAD * torch.get_num_threads()))


def decode_batch(options: SamplingOptions, device) -> int:
    """Patches per VAE decoder call: a decoder patch's activations are large (32 x 32
    latents and up, at 8x the size), so on a CPU two at a time use the caches best
    (bench/models.py); on a GPU half the denoising batch."""
    n = options.max_batch or patch_batch(device)
    return max(1, min(2, n) if device.type == "cpu" else n // 2)


def check_estimate_maps(shares: dict[str, float] | None) -> None:
    """InputError unless every key of ``shares`` (--estimate-maps) names a map and every share is 0-1."""
    for name, share in (shares or {}).items():
        if name not in MAP_NAMES:
            raise InputError(f"--estimate-maps {name!r}: not a map; give MAP=W with MAP one of {', '.join(MAP_NAMES)}")
        if not 0 <= share <= 1:
            raise InputError(f"--estimate-maps {name}={share}: the share must be between 0 and 1")


def parse_estimate_maps(text: str, flag: str = "--estimate-maps") -> dict[str, float]:
    """``height=1,metallic=0`` (or, inside a KEY=VALUE list, ``height:1;metallic:0``; ``none``
    for no map of its own) -> {"height": 1.0, "metallic": 0.0}, checked; InputError naming
    ``flag`` on anything else."""
    out = {}
    if text.strip().lower() == "none":
        return out
    for part in filter(None, (p.strip() for p in text.replace(";", ",").split(","))):
        name, eq, value = part.replace(":", "=").partition("=")
        try:
            if not eq:
                raise ValueError
            out[name.strip()] = float(value)
        except ValueError:
            raise InputError(f"{flag} {part!r}: give MAP=W, e.g. height=1,metallic=0 (or none)") from None
    check_estimate_maps(out)
    return out


def blends_estimate(options: SamplingOptions) -> bool:
    """Whether a capture blends its estimate into any map (--estimate-blend, --estimate-maps)."""
    return max(map_shares(options.estimate_blend or 0.0, options.estimate_maps).values()) > 0


def recommended(bundle: Bundle) -> dict:
    """The model's bundle.json "sampling": recommended settings and the latents' channel means."""
    return bundle.info.get("sampling") or {}


DEFAULT_GUIDANCE = 3.0


def model_defaults(options: SamplingOptions, bundle: Bundle, *, photo: bool = True) -> SamplingOptions:
    """Fill what the caller left to the model: the guidance scale, the ControlNet scale, the
    init and the start recommended in its bundle.json ("sampling", chosen by measurement when it was exported),
    else 3.0, 1.0, "mean" and 1.0 (from noise, as the paper). A generation has no photo to start
    from: a recommended photo init falls back to "mean" there, with its start. A tileable
    capture takes the model's "tileable" recommendations over the others (its border band
    may need another start, or no estimate blended in: bench/studies/inpaint_start.py)."""
    rec = recommended(bundle)
    if options.max_batch is None:
        options = replace(options, max_batch=patch_batch(next(bundle.unet.parameters()).device))
    if photo and options.tileable:
        rec = {**rec, **(rec.get("tileable") or {})}
    if options.guidance is None:
        options = replace(options, guidance=float(rec.get("guidance", DEFAULT_GUIDANCE)))
    if options.control_scale is None:
        options = replace(options, control_scale=float(rec.get("control_scale", 1.0)))
    if options.init is None:
        init = str(rec.get("init", "mean"))
        options = replace(options, init="mean" if (init in GUESS_INITS and not photo) else init)
        if options.start is None and init != options.init:  # the recommended start was for the photo init
            options = replace(options, start=1.0)
    if options.start is None:
        options = replace(options, start=1.0 if options.init == "noise" else float(rec.get("start", 1.0)))
    if options.sampler is None:
        options = replace(options, sampler=str(rec.get("sampler", "ddim")))
    if options.steps is None:  # the recommended steps go with the recommended sampler
        options = replace(options, steps=int(rec.get("steps", 50)) if options.sampler == rec.get("sampler", "ddim") else 50)
    # a recommended refine_steps was measured on captures, like a recommended base: a generation keeps --steps
    if options.refine_steps is None and rec.get("refine_steps") and photo and options.sampler == rec.get("sampler", "ddim"):
        options = replace(options, refine_steps=int(rec["refine_steps"]))
    if options.colour is None:
        colour = str(rec.get("colour", "off")) if photo else "off"
        if colour in PHOTO_MODES and options.tileable:  # the photo's pixels do not tile: its colour still can
            colour = "local"
        options = replace(options, colour=colour)
    if options.base is None:  # a recommended base was measured on captures; a generation starts at the training size
        train_px = bundle.preset.unet.sample_size * DOWNSAMPLE
        options = replace(options, base=int(rec.get("base", train_px)) if photo else train_px)
    if options.init == "levels" and bundle.levels is None:
        raise InputError("--init levels needs a model with a levels head (levels/), and this one has none: "
                         "use --init mean, or export the model with a levels run")
    if options.inpaint_start is None and photo and rec.get("inpaint_start") is not None:
        options = replace(options, inpaint_start=float(rec["inpaint_start"]))
    if options.precision is None:
        options = replace(options, precision=str(rec.get("precision", "fp32")))
    if options.border_fill is None:
        options = replace(options, border_fill=str(rec.get("border_fill", "mean")))
    if options.mend_seams is None:
        options = replace(options, mend_seams=bool(rec.get("mend_seams", False)) and photo)
    if options.even_light is None:
        options = replace(options, even_light=str(rec.get("even_light", "off")) if photo else "off")
    if options.estimate_blend is None:
        options = replace(options, estimate_blend=float(rec.get("estimate_blend", 0.0)) if photo else 0.0)
    if options.estimate_maps is None:
        options = replace(options, estimate_maps=dict(rec.get("estimate_maps") or {}) if photo else {})
    if options.photo_height is None:  # the photo's pixels do not tile: a tileable capture takes none
        options = replace(options, photo_height=float(rec.get("photo_height", 0.0)) if photo and not options.tileable
                          else 0.0)
    if options.relief is None:
        options = replace(options, relief=float(rec.get("relief", 1.0)) if photo else 1.0)
    if options.metal_floor is None:
        options = replace(options, metal_floor=bool(rec.get("metal_floor", True)))
    if options.roughness_strength is None:
        options = replace(options, roughness_strength=float(rec.get("roughness_strength", 1.0)) if photo else 1.0)
    for need, flag in ((options.init == "estimator", "--init estimator"), (options.estimate_blend > 0, "--estimate-blend"),
                       (blends_estimate(options) and options.estimate_blend == 0, "--estimate-maps")):
        if need and bundle.estimator is None:
            raise InputError(f"{flag} needs a model with a map estimator (estimator/), and this one has none: "
                             "use the model's defaults, or export the model with an estimator run")
    return options
