"""capture() and generate(): photo (or prompt) -> MaterialMaps, in numbered steps.

ControlMat's sampling (paper Sec. 5): DDIM with classifier-free guidance; noise rolling and
patched diffusion (Alg. 1); multiscale diffusion (a full denoise at the model's base size,
then for each doubling: upsample, re-noise, denoise by rolled patches conditioned on the
photo at that size); patched decoding with mean matching; border inpainting for tileable
captures. Every stage has a switch in :class:`SamplingOptions` so that the paper's
ablations run from the CLI and benchmarks.
"""

from __future__ import annotations

import contextlib
import math
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, replace

import torch

from controlmat.choices import INIT_MODES, MAX_SIZE, MIN_SIZE, SIZE_UNIT, round_size  # noqa: F401 (re-exported)
from controlmat.diffusion.blend import (
    blend_estimate,
    cut_at,
    estimate_at,
    fills_border,
    fills_photo,
    hidden_latent,
    hidden_pixels,
    hides_band,
    photo_cut,
    tiled_guess,
    two_pass,
)
from controlmat.diffusion.decode import (
    patched_decode,
    patched_encode,
    upsample_latent,
)
from controlmat.diffusion.options import (  # noqa: F401 (re-exported: the pipeline's API)
    DEFAULT_GUIDANCE,
    GUESS_INITS,
    MAX_AVERAGE,
    UPSAMPLE_MODES,
    Progress,
    Result,
    SamplingOptions,
    blends_estimate,
    decode_batch,
    model_defaults,
    recommended,
    with_oom_retry,
)
from controlmat.diffusion.patching import (
    Condition,
    PatchStats,
    PhotoCondition,
    bind,
    count_batches,
    guided,
    patched,
    rolled,
)
from controlmat.diffusion.regions import check_region, fill_region, region_at
from controlmat.diffusion.sampler import sample
from controlmat.diffusion.schedule import NoiseSchedule
from controlmat.errors import InputError
from controlmat.material.colour import match_photo_colour
from controlmat.material.lighting import even_light
from controlmat.material.maps import MaterialMaps, MaterialMean, resize_image, snap_opacity
from controlmat.material.seams import tiling_scores
from controlmat.material.strength import finish_maps, photo_height
from controlmat.material.tiling import mend_seams, offset_fill
from controlmat.models.bundle import Bundle
from controlmat.models.controlnet import predict_noise
from controlmat.models.presets import DOWNSAMPLE, LATENT_CHANNELS
from controlmat.models.vae import decode as vae_decode
from controlmat.models.vae import decode_periodic
from controlmat.models.vae import encode as vae_encode
from controlmat.progress import stepping


# --------------------------------------------------------------------------- sizes
def plan_sizes(target: tuple[int, int], base_px: int, multiscale: bool) -> list[tuple[int, int]]:
    """(width, height) of each scale, coarse to fine: halvings of ``target`` down to where
    the longer side is at most ``base_px`` (each a multiple of 8)."""
    w, h = target
    if not multiscale:
        return [(w, h)]
    levels = max(0, math.ceil(math.log2(max(w, h) / base_px - 1e-9))) if max(w, h) > base_px else 0
    sizes = []
    for k in range(levels, -1, -1):
        sw = max(DOWNSAMPLE, round(w / 2**k / DOWNSAMPLE) * DOWNSAMPLE)
        sh = max(DOWNSAMPLE, round(h / 2**k / DOWNSAMPLE) * DOWNSAMPLE)
        sizes.append((sw, sh))
    return sizes


def scales(bundle: Bundle, target: tuple[int, int], options: SamplingOptions, *, photo: bool = True) -> list[tuple[int, int]]:
    """The ladder :func:`capture` (``photo``) or :func:`generate` runs for ``target``, with
    what ``options`` leave to the model filled (the base size)."""
    options = model_defaults(options, bundle, photo=photo)
    return plan_sizes(target, options.base, options.multiscale)


def target_size(photo_wh: tuple[int, int], options: SamplingOptions) -> tuple[int, int]:
    """The output size: ``options.size``, or 512 on the longer side keeping the photo's
    aspect; each side rounded to a multiple of SIZE_UNIT pixels."""
    if options.size is not None:
        return round_size(*options.size)
    pw, ph = photo_wh
    scale = 512 / max(pw, ph)
    return round_size(pw * scale, ph * scale)


def centre_square(photo: torch.Tensor) -> torch.Tensor:
    h, w = photo.shape[-2:]
    s = min(h, w)
    top, left = (h - s) // 2, (w - s) // 2
    return photo[..., top : top + s, left : left + s]


# --------------------------------------------------------------------------- model fn
def _model_fn(bundle: Bundle, control_scale: float, use_control: bool, precision: str = "fp32"):
    dtype = next(bundle.unet.parameters()).dtype
    device = next(bundle.unet.parameters()).device

    def arithmetic():  # float32 as it is; bf16 under autocast
        return torch.autocast(device.type, dtype=torch.bfloat16) if precision == "bf16" else contextlib.nullcontext()

    def fn(x: torch.Tensor, t: int, cond: Condition) -> torch.Tensor:
        tt = torch.full((x.shape[0],), t, dtype=torch.long, device=x.device)
        spatial = cond.spatial.to(dtype) if (use_control and cond.spatial is not None) else None
        with torch.no_grad(), arithmetic():
            eps = predict_noise(bundle.unet, bundle.controlnet if use_control else None, x.to(dtype), tt,
                                cond.tokens.to(dtype), spatial, control_scale=control_scale)
        return eps.to(x.dtype)

    return fn


#: The spatial condition is made in float16 (8-bit photos lose nothing); the model casts
#: each patch batch back.
SPATIAL_DTYPE = torch.float16


def spatial_condition(photo: torch.Tensor, w: int, h: int, tileable: bool, border: float,
                      region: torch.Tensor | None = None, fill_cut: tuple[float, float] | None = None) -> PhotoCondition:
    """The spatial condition at (w, h) (Sec. 5.2): the photo resized (no copy when it has
    that size already), cut into patches on demand; ``region``, a user's inpainting mask
    ((H, W) bool at any size), masked as well. ``fill_cut`` (``--border-fill photo``): the
    photo made to tile, cut there (diffusion.blend.photo_cut), and its band not masked."""
    small = resize_image(photo, w, h)
    if tileable and fill_cut is not None:
        small, tileable = offset_fill(small, border, cut=cut_at(fill_cut, h, w)), False
    return PhotoCondition(small, tileable, border, dtype=SPATIAL_DTYPE,
                          region=None if region is None else region_at(region, w, h))


# --------------------------------------------------------------------------- core
def _denoise_scales(
    bundle: Bundle,
    sizes: list[tuple[int, int]],
    cond_at: Callable[[int, int], Condition],
    options: SamplingOptions,
    generator: torch.Generator,
    use_control: bool,
    progress: Progress | None,
    stats: PatchStats,
    guess_at: Callable[[int, int], torch.Tensor] | None = None,
) -> torch.Tensor:
    """Steps 4-5: the base denoise and the multiscale doublings; returns the final latent.
    ``guess_at(w, h)`` gives the latent of a first guess at (w, h) for the photo inits and levels."""
    device = next(bundle.unet.parameters()).device
    schedule = schedule_of(bundle)
    p = options.patch or bundle.preset.unet.sample_size
    model = guided(_model_fn(bundle, options.control_scale, use_control, options.precision), options.guidance)
    z = None
    for i, (w, h) in enumerate(sizes):
        lh, lw = h // DOWNSAMPLE, w // DOWNSAMPLE
        cond = cond_at(w, h)
        fits = lh <= p and lw <= p
        mode = "full" if fits else options.patch_mode
        on_batch = (lambda: progress(1)) if progress else None
        fn = patched(model, p, mode=mode, max_batch=options.max_batch, stats=stats, on_batch=on_batch)
        if options.rolling:
            fn = rolled(fn, generator, max_roll=min(p, lh, lw) if not fits else min(lh, lw))
        noise = torch.randn((1, LATENT_CHANNELS, lh, lw), generator=generator).to(device)
        if z is None:  # 4. the base scale, from noise
            timesteps = scale_timesteps(schedule, options, 0)
            if options.init in (*GUESS_INITS, "levels"):  # photo inits: capture only; levels: a photo or image
                guess = guess_at(w, h).to(noise.dtype)
                if two_pass(options, getattr(cond.spatial, "region", None) is not None):  # what the guess hides is drawn first, from higher up
                    hidden = hidden_latent(options, getattr(cond.spatial, "region", None), lh, lw).to(device)
                    first = schedule.timesteps(options.steps, options.inpaint_start)
                    drawn = sample(options.sampler or "ddim", stepping(bind(fn, cond), progress, f"scale 1/{len(sizes)} "
                                   f"{w}x{h} inpainting", len(first)), schedule.add_noise(guess, noise, first[0]),
                                   schedule, first, eta=options.eta, generator=generator)
                    guess = torch.where(hidden, drawn, guess)
                x = schedule.add_noise(guess, noise, timesteps[0])
            elif options.init == "estimate":
                x = estimate_start(bind(fn, cond), bundle, noise, schedule, timesteps[0])
            elif options.init == "mean":
                x = initial_latent(bundle, noise, schedule, timesteps[0])
            else:
                x = noise
        else:  # 5. a doubling: upsample, re-noise to an intermediate step, denoise
            up = _upsample(bundle, z, options, (lh, lw))
            timesteps = scale_timesteps(schedule, options, i)
            x = schedule.add_noise(up, noise, timesteps[0])
        denoise = stepping(bind(fn, cond), progress, f"scale {i + 1}/{len(sizes)} {w}x{h}", len(timesteps))
        z = sample(options.sampler or "ddim", denoise, x, schedule, timesteps, eta=options.eta, generator=generator)
    return z


def estimate_start(denoise: Callable[[torch.Tensor, int], torch.Tensor], bundle: Bundle, noise: torch.Tensor,
                   schedule: NoiseSchedule, t: int) -> torch.Tensor:
    """``--init estimate``: x_t around the networks' own x_0 estimate at t = T, from the x_T
    of ``--init mean`` (pure noise under zero_snr, where that estimate can only come from the
    photo and the global condition). Under zero_snr the estimate's noise is x_T itself, so
    this is the deterministic DDIM step from T straight to t, and ``start`` 1 is plain
    sampling; a lower start spends one network call at T, then the steps below t. For the
    paper's schedule, x_t keeps the same noise around that estimate."""
    top = schedule.num_train_timesteps - 1
    x_top = initial_latent(bundle, noise, schedule, top)
    return schedule.add_noise(schedule.predict_x0(x_top, denoise(x_top, top), top), noise, t)


def schedule_of(bundle: Bundle) -> NoiseSchedule:
    """The noise schedule and prediction the bundle's networks were trained with
    (bundle.json "diffusion"; none recorded: the paper's, as every model made before it)."""
    return NoiseSchedule.of(bundle.info.get("diffusion"))


def initial_latent(bundle: Bundle, noise: torch.Tensor, schedule: NoiseSchedule, t: int) -> torch.Tensor:
    """The starting latent x_t: noise around sqrt(a_t) x the latents' per-channel mean.

    The scaled-linear schedule keeps a_T = 0.0047 of the data at t = T, and our material
    latents have per-channel means up to +-1.4 (the 14 channels are not centred): the forward
    process leaves that mean in x_T, a model learns to read it there, and a start from
    N(0, I) misleads it (the shipped small model then painted metal almost everywhere).
    Drawing x_T from q(x_T) with the data's channel means (bundle.json "sampling",
    "latent_mean", measured on the training data when the model was exported) fixes the
    start; without them it is the usual N(0, I). Under the zero_snr schedule (bundle.json
    "diffusion") a_T = 0 and x_T is pure noise whatever the means.

    With ``start`` s < 1 the base scale starts at t = s T from the same q(x_t | mean): the
    steps above it, where an undertrained network predicts the noise worse than the channel
    means alone do (bench/studies/conditioning.py), are skipped; s = 1 is the paper's sampling."""
    mean = recommended(bundle).get("latent_mean")
    if not mean:
        return noise
    return schedule.add_noise(mean_latent(mean, noise).expand_as(noise), noise, t)


def mean_latent(mean: list[float], like: torch.Tensor) -> torch.Tensor:
    """(1, C, 1, 1): the latents' channel means as a tensor of ``like``'s dtype and device."""
    mu = torch.tensor(mean, dtype=like.dtype, device=like.device).view(1, -1, 1, 1)
    if mu.shape[1] != like.shape[1]:
        raise InputError(f"the model's latent_mean has {mu.shape[1]} channels, its latent {like.shape[1]}")
    return mu


def _upsample(bundle: Bundle, z: torch.Tensor, options: SamplingOptions, size: tuple[int, int]) -> torch.Tensor:
    if options.upsample == "latent":
        up = upsample_latent(z, 2)
    else:
        x = _decode(bundle, z, options)
        x2 = MaterialMaps.from_tensor(x[0]).resize(size[0] * DOWNSAMPLE, size[1] * DOWNSAMPLE).to_tensor()[None]
        up = _encode(bundle, x2, options)
    if up.shape[-2:] != size:
        up = up[..., : size[0], : size[1]]
    return up


def _encode(bundle: Bundle, x: torch.Tensor, options: SamplingOptions) -> torch.Tensor:
    """(1, 14, H, W) maps -> their latent (the posterior mean), encoded by patches."""
    dtype = next(bundle.vae.parameters()).dtype
    with torch.no_grad():
        return patched_encode(lambda t: vae_encode(bundle.vae, t.to(dtype), sample=False).to(t.dtype), x,
                              patch_px=(options.patch or bundle.preset.unet.sample_size) * DOWNSAMPLE)


def guess_latent(bundle: Bundle, photo: torch.Tensor, w: int, h: int, options: SamplingOptions,
                 region: torch.Tensor | None = None, estimate: MaterialMaps | None = None,
                 cut: tuple[float, float] | None = None) -> torch.Tensor:
    """(1, C, h/8, w/8): the latent of the first guess that ``options.init`` names, made
    from the photo at (w, h). What the model inpaints is not planted from the photo: for a
    tileable capture the border band, whose photo borders do not tile, is set to the latents'
    channel means (or 0); the user's ``region`` (an inpainting mask: a highlight, a stain)
    keeps the guess read from the photo filled there from around it (capture's first step),
    which holds none of what the mask hides (bench/studies/mask_fill.py: closer to the truth
    inside and around than the guess's mean over the rest), or, where the region covers
    everything, the latents' means as in the band. ``estimate``: the
    estimator's maps for this photo (diffusion.blend.estimate_at), used when they have this size;
    ``cut``: where a border fill cuts (diffusion.blend.photo_cut; unset: found in the photo)."""
    from controlmat.baselines import heuristic, trivial

    device = next(bundle.unet.parameters()).device
    small = resize_image(photo, w, h).float().cpu()
    if options.init == "estimator" and estimate is not None and estimate.shape == (h, w):
        maps = estimate  # the same photo, read at the same size
    elif options.init == "estimator":
        from controlmat.models.estimator import estimate_maps

        maps = tiled_guess(estimate_maps(bundle.estimator, small.to(device)), options, small, cut)
    else:
        maps = tiled_guess(trivial(small) if options.init == "photo" else heuristic(small), options, small, cut)
    z = _encode(bundle, maps.to_tensor()[None].to(device), options)
    zw, zh = z.shape[-1], z.shape[-2]
    band = hidden_pixels(zw, zh, hides_band(options), options.border, None)
    band = None if band is None else band.to(z.device)
    if region is not None:
        covered = region_at(region.cpu(), zw, zh).to(z.device)
        if not bool((~covered if band is None else ~(covered | band)).any()):  # nothing to fill from
            band = covered if band is None else band | covered
    if band is not None:
        mean = recommended(bundle).get("latent_mean")
        fill = mean_latent(mean, z) if mean else torch.zeros_like(z[:, :, :1, :1])
        z = torch.where(band, fill, z)
    return z


#: Smallest latent patch of patched decoding: the decoder is convolutional, so its patches
#: need not be as small as the diffusion's (fewer patches, fewer borders to blend).
MIN_DECODE_PATCH = 32


def decode_patch(bundle: Bundle, options: SamplingOptions) -> int:
    return max(MIN_DECODE_PATCH, options.patch or bundle.preset.unet.sample_size)


def _decode(bundle: Bundle, z: torch.Tensor, options: SamplingOptions, progress: Progress | None = None) -> torch.Tensor:
    dtype = next(bundle.vae.parameters()).dtype
    p = decode_patch(bundle, options)

    def dec(t: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return vae_decode(bundle.vae, t.to(dtype)).float()

    def whole(t: torch.Tensor) -> torch.Tensor:  # one period of a tiling, exactly
        with torch.no_grad():
            return decode_periodic(bundle.vae, t.to(dtype)).float()

    h, w = z.shape[-2:]
    if options.decode_mode != "full" and h <= p and w <= p:
        return whole(z.float())

    return patched_decode(dec, z.float(), mode=options.decode_mode, patch=p, max_batch=decode_batch(options, z.device),
                          on_batch=(lambda: progress(1)) if progress else None, whole=whole)


def scale_timesteps(schedule, options: SamplingOptions, k: int) -> list[int]:
    """The timesteps that scale ``k`` of the multiscale ladder denoises: the base scale
    ``--steps`` from ``--start``, each doubling ``--refine-steps`` (else ``--steps``) from
    its re-noising ``strength``."""
    if k == 0:
        return schedule.timesteps(options.steps, options.start or 1.0)
    return schedule.timesteps(options.refine_steps or options.steps, options.strength)


def total_units(bundle: Bundle, sizes: list[tuple[int, int]], options: SamplingOptions, *,
                photo: bool = True, masked: bool = False) -> int:
    """Progress units of one result (its ``average`` draws): model calls over scales x
    steps (``masked``: a capture with an inpainting mask), and decode batches. What ``options`` leave to the model is filled as
    :func:`capture` (``photo``) or :func:`generate` fills it, so that a progress bar made
    before the call counts the steps the call will run."""
    options = model_defaults(options, bundle, photo=photo)
    p = options.patch or bundle.preset.unet.sample_size
    schedule = schedule_of(bundle)
    units = 0
    for k, (w, h) in enumerate(sizes):
        lh, lw = h // DOWNSAMPLE, w // DOWNSAMPLE
        mode = "full" if (lh <= p and lw <= p) else options.patch_mode
        steps = len(scale_timesteps(schedule, options, k)) + (k == 0 and options.init == "estimate")
        if k == 0 and two_pass(options, masked):
            steps += len(schedule.timesteps(options.steps, options.inpaint_start))
        units += steps * count_batches(lh, lw, p, mode, options.max_batch)
    w, h = sizes[-1]
    lh, lw = h // DOWNSAMPLE, w // DOWNSAMPLE
    p = decode_patch(bundle, options)
    if options.decode_mode != "full" and (lh > p or lw > p):
        stride = p if options.decode_mode == "naive" else max(1, p - p // 4)
        n = (-(-lh // stride)) * (-(-lw // stride))
        units += -(-n // decode_batch(options, next(bundle.vae.parameters()).device))
    return units * options.average


def _generator(seed: int | None, k: int) -> tuple[torch.Generator, int]:
    seed = int(torch.randint(0, 2**31 - 1, (1,)).item()) if seed is None else int(seed)
    return torch.Generator().manual_seed(seed + k), seed


# --------------------------------------------------------------------------- public
def predicted_levels(bundle: Bundle, embedding: torch.Tensor, photo: torch.Tensor) -> torch.Tensor:
    """(1, C, 1, 1): the latent channel means the levels head predicts for a photo (3, H, W)
    with image embedding (1, D)."""
    with torch.no_grad():
        mu = bundle.levels(embedding, photo[None])
    return mu.view(1, -1, 1, 1)


def levels_guess(levels: torch.Tensor) -> Callable[[int, int], torch.Tensor]:
    """guess_at for ``--init levels``: the predicted channel means over the whole latent."""
    return lambda w, h: levels.expand(1, levels.shape[1], h // DOWNSAMPLE, w // DOWNSAMPLE)


def capture(photo: torch.Tensor, bundle: Bundle, options: SamplingOptions | None = None, *,
            mask: torch.Tensor | None = None, progress: Progress | None = None) -> list[Result]:
    """Estimate the material in a photo: (3, H, W) sRGB in [0, 1] -> ``samples`` Results.

    ``mask`` ((H, W) in [0, 1] at any size of the photo's aspect ratio; white = regenerate):
    the paper's inpainting. What it covers is filled smoothly from around it before anything
    reads the photo (diffusion.regions.fill_region), so that no part of the capture sees it
    (the light evening, the tileable cut, the global condition, the estimate, the first
    guess), and masked in the ControlNet's spatial condition, as the tile border is: the
    model makes it from the surrounding material."""
    options = model_defaults((options or SamplingOptions()).check(), bundle)
    if bundle.controlnet is None:
        raise InputError("this model has no ControlNet: it can generate but not capture")
    # 1. check the photo
    if photo.dim() != 3 or photo.shape[0] != 3:
        raise InputError(f"a photo must be (3, H, W), got {tuple(photo.shape)}")
    if not torch.isfinite(photo).all():
        raise InputError("the photo holds NaN or infinite values")
    region = check_region(mask, photo) if mask is not None else None
    if options.square:
        photo = centre_square(photo)
        region = centre_square(region[None])[0] if region is not None else None
    device = next(bundle.unet.parameters()).device
    photo = photo.to(device=device, dtype=torch.float32)
    if photo.min() < 0 or photo.max() > 1:  # a copy only when needed: at 4K a photo is 200 MB
        photo = photo.clamp(0, 1)
    if region is not None:  # from here on nothing reads what the mask hides: it is filled from around it
        region = region.to(device)
        photo = fill_region(photo, region, options.tileable)
    photo, light = even_light(photo, options.even_light)  # what follows, colour anchoring too, sees it evened
    # 2. sizes: the target rounded to the patch grid, and the multiscale ladder
    target = target_size((photo.shape[-1], photo.shape[-2]), options)
    if photo.shape[-1] < target[0] or photo.shape[-2] < target[1]:
        warnings.warn(f"the photo ({photo.shape[-1]}x{photo.shape[-2]}) is smaller than the output "
                      f"({target[0]}x{target[1]}): it is upscaled, so fine detail is invented", stacklevel=2)
    sizes = plan_sizes(target, options.base, options.multiscale)
    # 3. condition: global tokens from the whole photo; spatial condition per scale
    with torch.no_grad():
        emb = bundle.encoder.embed(photo[None])
        tokens, null = bundle.encoder.tokens(emb), bundle.encoder.null_tokens(1)

    cut = photo_cut(photo, options) if fills_border(options) else None  # one cut for guess, estimate, photo

    def cond_at(w: int, h: int) -> Condition:
        return Condition(tokens, null, spatial_condition(photo, w, h, options.tileable, options.border, region,
                                                         cut if fills_photo(options) else None))

    guesses: dict[tuple[int, int], torch.Tensor] = {}  # one guess for all samples
    seen = photo.cpu()  # as read (masked: filled); one estimate of it to blend in, for all samples and that size's guess
    estimate = (estimate_at(bundle.estimator, seen, *sizes[-1], options, upsample=False, cut=cut)
                if blends_estimate(options) else None)

    def guess_at(w: int, h: int) -> torch.Tensor:
        if (w, h) not in guesses:
            guesses[(w, h)] = guess_latent(bundle, photo, w, h, options, region, estimate, cut)
        return guesses[(w, h)]

    if options.init == "levels":
        guess_at = levels_guess(predicted_levels(bundle, emb, photo))

    results = [mean_of_draws(bundle, sizes, cond_at, options, k, True, progress, {"task": "capture"}, guess_at)
               for k in range(options.samples)]
    for r in results:  # the estimate blended in and the colour anchoring, as the options say
        r.maps = blend_estimate(r.maps, estimate, options.estimate_blend, shares=options.estimate_maps,
                                border=options.border, region=region,
                                hide_band=hides_band(options), wrap=fills_border(options),
                                inplace=True)
        ref = seen
        if region is not None:  # inside the mask the capture is its own reference: the photo's pixels are not kept
            ref = resize_image(ref, *r.maps.shape[::-1])
            ref = torch.where(region_at(region.cpu(), *r.maps.shape[::-1]), r.maps.basecolor.to(ref.dtype), ref)
            r.meta["mask"] = {"share": round(float(region.float().mean()), 4)}
        r.maps = replace(r.maps, basecolor=match_photo_colour(r.maps.basecolor, ref, options.colour,
                                                              tileable=options.tileable))
        r.meta["light"] = light
        if options.photo_height:  # a masked region, filled from around it, shows nothing
            r.maps = replace(r.maps, height=photo_height(r.maps.height, seen, options.photo_height))
        r.maps = finish_maps(r.maps, options)
        if options.tileable and options.mend_seams:
            r.maps = mend_seams(r.maps, options.border, inplace=True)
        if options.tileable:
            r.meta["tiling"] = tiling_scores(r.maps)
    return results


def generate(bundle: Bundle, options: SamplingOptions | None = None, *, prompt: str | None = None,
             image: torch.Tensor | None = None, text_encoder=None, progress: Progress | None = None) -> list[Result]:
    """A new tileable material from a text prompt, a reference image, or nothing."""
    options = model_defaults((options or SamplingOptions()).check(), bundle, photo=False)
    if options.init in GUESS_INITS:
        raise InputError(f"--init {options.init} starts from the photo: it is for capture only")
    if prompt is not None and image is not None:
        raise InputError("give a prompt or an image, not both")
    device = next(bundle.unet.parameters()).device
    guess_at = None
    if options.init == "levels" and image is None:  # nothing to read levels from: the training means
        options = replace(options, init="mean")
    with torch.no_grad():
        null = bundle.encoder.null_tokens(1)
        if image is not None:
            image = image.to(device).clamp(0, 1)
            emb = bundle.encoder.embed(image[None])
            tokens = bundle.encoder.tokens(emb)
            if options.init == "levels":
                guess_at = levels_guess(predicted_levels(bundle, emb, image))
        elif prompt is not None:
            if bundle.prior is None:
                raise InputError("this model has no text prior: generate from an image instead")
            from controlmat.models.encoders import MiniLMTextEncoder

            enc = text_encoder or MiniLMTextEncoder()
            tokens = bundle.encoder.tokens(bundle.prior(enc([prompt]).to(device)))
        else:
            tokens = null
    if prompt is None and image is None:
        options = replace(options, guidance=1.0)
    w, h = options.size or (512, 512)
    target = target_size((w, h), replace(options, size=(w, h)))
    sizes = plan_sizes(target, options.base, options.multiscale)

    def cond_at(w: int, h: int) -> Condition:
        return Condition(tokens, null, None)

    meta = {"task": "generate", "prompt": prompt, "image": image is not None}
    results = [mean_of_draws(bundle, sizes, cond_at, options, k, False, progress, meta, guess_at)
               for k in range(options.samples)]
    for r in results:  # a generation always tiles
        r.maps = finish_maps(r.maps, options)
        r.meta["tiling"] = tiling_scores(r.maps)
    return results


def mean_of_draws(bundle, sizes, cond_at, options, k, use_control, progress, meta, guess_at=None) -> Result:
    """Result ``k``: one draw, or with ``options.average`` = n > 1 the per-pixel mean of n
    draws (MaterialMean). Draw j is the draw that ``samples`` would number k + j x samples,
    so draw 0 is the draw of ``average`` 1; with no seed, one is drawn for all n.

    A diffusion sample is a draw from the posterior over materials given the photo; the
    mean of draws estimates the posterior mean, the estimate of least expected squared
    error, whose error falls by the draws' spread / n (less detail: what the draws disagree
    on averages out). The meta records the draws and, per map, their mean standard
    deviation ("spread"): how unsure the model is."""
    if options.average == 1:
        return _sample(bundle, sizes, cond_at, options, k, use_control, progress, meta, guess_at)
    if options.seed is None:
        options = replace(options, seed=_generator(None, 0)[1])
    mean, draws, seconds, patches = MaterialMean(), [], 0.0, 0
    for j in range(options.average):
        draws.append(k + j * options.samples)
        d = _sample(bundle, sizes, cond_at, options, k, use_control, progress, meta, guess_at, draw=draws[-1])
        mean.add(d.maps)
        seconds += d.meta["seconds"]
        patches += d.meta["patches_denoised"]
        info = d.meta
        del d
    maps = mean.result()
    maps = replace(maps, opacity=snap_opacity(maps.opacity))
    maps.meta.update(average=mean.count, draws=draws)
    info = {**info, "sample": k, "draws": draws, "seconds": round(seconds, 3), "patches_denoised": patches,
            "spread": {n: round(v, 5) for n, v in mean.spread().items()}}
    return Result(maps, info)


def _sample(bundle, sizes, cond_at, options, k, use_control, progress, meta, guess_at=None, *, draw=None) -> Result:
    def run(opts: SamplingOptions) -> Result:
        generator, seed = _generator(opts.seed, k if draw is None else draw)
        stats = PatchStats()
        t0 = time.perf_counter()
        z = _denoise_scales(bundle, sizes, cond_at, opts, generator, use_control, progress, stats, guess_at)
        # 6. decode by patches, mean-matched to a low-resolution decode
        getattr(progress, "describe", lambda _: None)("decoding")
        x = _decode(bundle, z, opts, progress)
        # 7. maps and metadata
        maps = MaterialMaps.from_tensor(x[0].cpu(), inplace=True)
        maps = replace(maps, opacity=snap_opacity(maps.opacity))
        del x
        info = {
            **meta,
            "seed": seed,
            "sample": k,
            "size": list(sizes[-1]),
            "scales": [list(s) for s in sizes],
            "options": {**asdict(opts), "size": list(sizes[-1])},
            "model": {"preset": bundle.preset.name, **{key: bundle.info.get(key) for key in ("controlmat_version",)}},
            "patches_denoised": stats.patches,
            "seconds": round(time.perf_counter() - t0, 3),
        }
        maps.meta.update(tileable=bool(opts.tileable or not use_control), seed=seed, model=info["model"])
        return Result(maps, info)

    return with_oom_retry(run, options)
