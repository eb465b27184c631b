"""``controlmat train`` and ``export-model``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from controlmat.choices import COLOUR_MODES as COLOUR_CHOICES
from controlmat.choices import EVEN_LIGHT_MODES, HEIGHT_LOSSES, INIT_MODES, SAMPLERS, STAGES
from controlmat.cli.common import EXIT_OK, estimate_maps_arg
from controlmat.errors import InputError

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
               "lpips", "perceptual", "num_workers", "warm_start", "noise_offset", "level_swap", "map_weight", "estimate_start", "height_loss",
               "estimator_blocks",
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


def boolean(text: str) -> bool:
    """``true``/``false`` (also yes/no, on/off, 1/0) as a bool; ValueError otherwise."""
    value = text.strip().lower()
    if value in ("true", "yes", "on", "1"):
        return True
    if value in ("false", "no", "off", "0"):
        return False
    raise ValueError(text)


def estimate_maps(text: str) -> dict[str, float]:
    """``height:1;metallic:0`` or ``none``: per-map estimate shares inside a KEY=VALUE list."""
    from controlmat.diffusion.options import parse_estimate_maps

    return parse_estimate_maps(text, "estimate_maps=")


#: the sampling options a KEY=VALUE list may set (--tileable-sampling; the studies' --config),
#: and how each is read
SAMPLING_KEYS = {"start": float, "inpaint_start": float, "estimate_blend": float, "estimate_maps": estimate_maps,
                 "guidance": float, "control_scale": float, "init": str, "sampler": str, "colour": str, "base": int, "steps": int,
                 "refine_steps": int, "border_fill": str, "precision": str, "mend_seams": boolean,
                 "even_light": str, "relief": float, "roughness_strength": float, "metal_floor": boolean,
                 "photo_height": float}


def parse_sampling(text: str, flag: str = "--tileable-sampling") -> dict:
    """``start=0.6,estimate_blend=0`` -> {"start": 0.6, "estimate_blend": 0.0}; InputError
    (naming ``flag``) on a key it does not know or a value that does not read."""
    out = {}
    for part in filter(None, (p.strip() for p in text.split(","))):
        key, eq, value = part.partition("=")
        if not eq or key not in SAMPLING_KEYS:
            raise InputError(f"{flag} {part!r}: give KEY=VALUE with KEY one of {', '.join(SAMPLING_KEYS)}")
        try:
            out[key] = SAMPLING_KEYS[key](value)
        except ValueError:
            raise InputError(f"{flag} {part!r}: {value!r} is not a {SAMPLING_KEYS[key].__name__}") from None
    return out


def cmd_export_model(args: argparse.Namespace) -> int:
    import torch

    from controlmat.material.strength import check_strength
    from controlmat.train.config import run_dir
    from controlmat.train.runs import export_model, replace_decoder, resave_model

    card = Path(args.card).read_text(encoding="utf-8") if args.card else None
    dtype = {"fp16": torch.float16, "fp32": None}[args.dtype]
    sampling = {k: v for k, v in (("guidance", args.guidance), ("start", args.start), ("init", args.init),
                                  ("control_scale", args.control_scale), ("colour", args.colour), ("sampler", args.sampler),
                                  ("steps", args.steps), ("refine_steps", args.refine_steps),
                                  ("base", args.base), ("estimate_blend", args.estimate_blend),
                                  ("estimate_maps", estimate_maps_arg(args)),
                                  ("inpaint_start", args.inpaint_start), ("even_light", args.even_light),
                                  ("relief", args.relief), ("roughness_strength", args.roughness_strength),
                                  ("photo_height", args.photo_height), ("metal_floor", args.metal_floor),
                                  ("tileable", parse_sampling(args.tileable_sampling) if args.tileable_sampling else None))
                if v is not None} or None
    if args.start is not None and not 0 < args.start <= 1:
        raise InputError(f"--start must be in (0, 1], got {args.start}")
    check_strength("--relief", args.relief)
    check_strength("--roughness-strength", args.roughness_strength)
    check_strength("--photo-height", args.photo_height)
    if len(args.runs) == 1 and (Path(args.runs[0]) / "bundle.json").is_file() and not args.vae:
        # an exported model alone: the same networks, other recommendations or card
        if sampling is None and card is None:
            raise InputError(f"{args.runs[0]} is an exported model: give what changes (sampling flags such as "
                             "--start, or --card), or --vae RUN, a decoder fine-tuning run whose decoder replaces its own")
        dst = resave_model(args.runs[0], args.output, dtype=dtype, card=card, overwrite=args.overwrite,
                           sampling=sampling)
    elif len(args.runs) == 1 and (Path(args.runs[0]) / "bundle.json").is_file():  # an exported model, a new decoder
        dst = replace_decoder(args.runs[0], str(run_dir(args.vae)), args.output, dtype=dtype, card=card,
                              overwrite=args.overwrite, sampling=sampling)
    else:
        dst = export_model([str(run_dir(r)) for r in args.runs], args.output, dtype=dtype, card=card,
                           overwrite=args.overwrite, sampling=sampling,
                           vae=str(run_dir(args.vae)) if args.vae else None)
    if not args.quiet:
        print(f"wrote {dst}")
    return EXIT_OK



def register(sub) -> None:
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
    p.add_argument("--estimate-start", type=float, default=None,
                   help="controlnet: share of the samples noised from the --init model's estimate of their maps, "
                        "at t up to estimate_t_max (0.25 T), as --init estimator captures start; the target stays "
                        "the truth, so the networks learn to mend the estimate (0-1; 0 = off)")
    p.add_argument("--map-weight", type=float, default=None,
                   help="controlnet: weight of a loss on the maps decoded from the x_0 estimate (the metrics' "
                        "terms: basecolor, roughness, metallic L1, normal cosine, height correlation; 0 = off)")
    p.add_argument("--estimator-blocks", type=int, default=None, metavar="N",
                   help="estimator: residual blocks per level (default 1); warm-started from a shallower "
                        "estimator, the new blocks start as identities, so training goes on from its maps")
    p.add_argument("--height-loss", choices=HEIGHT_LOSSES, default=None,
                   help="estimator: absolute (the height's squared error as output, the default) or stretched "
                        "(its output stretched to [0, 1] first, as the evaluation compares heights; measured to learn "
                        "spikes that game the stretch, docs/training.md) or correlation (the layout alone: "
                        "the output's correlation with the truth, plus a tenth of the absolute term)")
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
    p.add_argument("--sampler", choices=list(SAMPLERS), default=None, help="the sampler to recommend in bundle.json")
    p.add_argument("--steps", type=int, default=None, help="the sampler's steps at the base scale to recommend")
    p.add_argument("--refine-steps", type=int, default=None,
                   help="the sampler's steps per multiscale doubling (at strength 1) to recommend")
    p.add_argument("--inpaint-start", type=float, default=None, metavar="F",
                   help="the start of what a capture from a guess inpaints, to recommend (two passes; see capture)")
    p.add_argument("--tileable-sampling", default=None, metavar="KEY=VALUE,...",
                   help="recommendations for tileable captures over the others, e.g. start=0.6,estimate_blend=0")
    p.add_argument("--estimate-blend", type=float, default=None, metavar="W",
                   help="the direct estimate's share in a capture's maps to recommend (bench/studies/blend.py measures it)")
    p.add_argument("--estimate-maps", default=None, metavar="MAP=W,...",
                   help="per-map estimate shares over --estimate-blend to recommend, e.g. height=1,metallic=0 "
                        "(bench/studies/blend.py --maps measures them)")
    p.add_argument("--even-light", choices=list(EVEN_LIGHT_MODES), default=None,
                   help="the photo lighting evening to recommend for captures (bench/studies/even_light.py measures it)")
    p.add_argument("--relief", type=float, default=None, metavar="A",
                   help="the relief strength to recommend for captures (bench/studies/strength.py measures it)")
    p.add_argument("--roughness-strength", type=float, default=None, metavar="B",
                   help="the roughness strength to recommend for captures (bench/studies/strength.py measures it)")
    p.add_argument("--photo-height", type=float, default=None, metavar="W",
                   help="the photo's brightness in the height to recommend for captures that do not tile "
                        "(bench/studies/strength.py measures it)")
    p.add_argument("--metal-floor", action=argparse.BooleanOptionalAction, default=None,
                   help="whether captures and generations should make faint metalness 0, to recommend "
                        "(material.strength.floor_metallic; unrecommended: on)")
    p.add_argument("--vae", default=None, help="a decoder fine-tuning run whose decoder replaces the runs' own")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_export_model)
