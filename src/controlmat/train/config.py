"""Training configuration: one dataclass for every stage, read from a JSON or TOML file and
overridden by command-line flags; stage defaults where the stages differ."""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

from controlmat.choices import HEIGHT_LOSSES, PREDICTIONS, SCHEDULES, STAGES
from controlmat.errors import InputError

#: The components each stage trains (the rest it takes from its parent, frozen).
TRAINS = {"vae": ("vae",), "matgen": ("unet", "encoder"), "controlnet": ("controlnet",), "prior": ("prior",),
          "levels": ("levels",), "estimator": ("estimator",)}
#: Where run folders go when --out is a bare name.
RUNS_DIR = Path(os.environ.get("CONTROLMAT_RUNS", Path.home() / ".cache" / "controlmat" / "runs"))


#: The augmentations that each change a share of the training samples (ShardDataset's).
SAMPLE_SHARES = ("hue_aug", "zoom_aug", "relief_swap", "relief_flip", "relief_flatten", "level_redraw", "albedo_invert")


@dataclass(frozen=True)
class TrainConfig:
    stage: str
    data: str
    out: str
    preset: str = "small"
    init: str | None = None  # the parent run (vae for matgen; matgen for controlnet and prior) or a model folder
    val_data: str | None = None  # held-out shards (default: the first samples of ``data``)
    max_steps: int = 1000
    max_minutes: float | None = None  # wall-clock budget of this invocation: stop at the last step that fits
    #                                   (by the mean step time), save the state, exit; --resume continues
    batch_size: int = 8
    grad_accum: int = 1
    lr: float | None = None  # None: the stage's default
    warmup: int = 100
    weight_decay: float = 0.0
    grad_clip: float = 1.0
    ema_decay: float = 0.999
    size: int | None = None  # training crop in pixels; None: the preset's patch size
    mixed_precision: str = "no"  # no | fp16 | bf16 (GPU)
    gradient_checkpointing: bool = False
    seed: int = 0
    deterministic: bool = False
    save_every: int = 250
    val_every: int = 250
    log_every: int = 10
    num_val: int = 4
    shuffle_buffer: int = 256
    num_workers: int = 0
    hue_aug: float = 0.0  # share of training samples whose basecolor and photo are hue-turned
    zoom_aug: float = 0.0  # share of training samples halved in size before the crop (smaller structures,
    #                        as in real photos; data at least twice the crop)
    relief_swap: float = 0.0  # share of training samples whose relief is put under another sample's
    #                           basecolor, roughness and metallic and photographed anew (data.datasets.
    #                           swap_relief; not in the paper): the colour layout no longer shows the relief
    relief_flip: float = 0.0  # share of training samples whose relief is turned inside out and photographed
    #                           anew (data.datasets.flip_relief; not in the paper): the colour layout no longer
    #                           shows which way the relief goes, only the shading does
    relief_flatten: float = 0.0  # share of training samples whose relief is made nearly flat (slopes times
    #                              U(0, 0.1)) and photographed anew (data.datasets.flatten_relief; not in the
    #                              paper): colour edges without shading are no relief
    level_redraw: float = 0.0  # share of training samples whose overall levels (albedo, roughness, relief depth)
    #                            are redrawn as mix 2 draws them and photographed anew (data.procedural.mixes.
    #                            redraw_levels; not in the paper): the levels no longer come with the category
    albedo_invert: float = 0.0  # share of training samples whose basecolor's brightness is turned over (relief
    #                             kept) and photographed anew (data.datasets.invert_albedo; not in the paper):
    #                             the low parts are no longer the dark ones by recipe
    normalize_height: bool = False  # stretch each training crop's height to [0, 1] before the networks see
    #                                 it: the height the paper's networks infer and its metric compares
    #                                 (Sec. 6.3); a recipe's absolute relief (a marble's +-0.01) is then
    #                                 no longer too small for the VAE's L2 to see. The stages of one model
    #                                 must agree (the VAE's sets it)
    warm_start: str | None = None  # a run of this stage whose trained weights this one starts from
    # VAE (Sec. 4.2): L2 + perceptual + per-map patch GAN after a warm-up + KL
    kl_weight: float = 1e-6
    perceptual: str = "auto"  # auto (LPIPS if --lpips is given, else render) | lpips | render | none
    perceptual_weight: float = 0.5
    lpips: str | None = None  # LPIPS weights (safetensors)
    gan_weight: float = 0.05
    gan_start: int = 2000
    gradient_weight: float = 0.0  # L1 between the maps' pixel differences (recon against target): the
    #                               decoder's 8-px block steps, which L2 barely sees (not in the paper)
    latent_noise: float = 0.0  # decode latents with Gaussian noise of up to this many latent standard
    #                            deviations (a random level per sample), as a diffusion model's samples
    #                            carry; the decoder learns to draw them without block steps (not in the paper)
    train_encoder: bool = True  # False: fine-tune the decoder only (--init a vae run); the latent
    #                             space, and so MatGen and the ControlNet trained on it, stay valid
    # MatGen / ControlNet (Sec. 4.3)
    cond_drop: float = 0.1  # classifier-free guidance: drop the global condition
    measure_latent_mean: bool = False  # matgen from a model: measure the latents' channel means on this
    #                                    run's validation data instead of keeping the model's (new data)
    noise_offset: float = 0.0  # add N(0, offset^2) per sample and latent channel to the training noise
    #                            ("offset noise", not in the paper): x_t's mean then no longer gives
    #                            away x_0's, and the networks must take it from the photo or condition
    mask_max: float = 0.4  # random inpainting masks cover 0 .. mask_max of the photo
    p_mask: float = 0.5
    p_border: float = 0.4  # share of the masks that are a tile border band (the rest: random rectangles)
    border_max: float | None = None  # widest border band, a fraction of each side (unset: what mask_max
    #                                  allows); the band of a 512-px capture is 1/16 of it, 4 latent pixels,
    #                                  which is 1/4 of a 128-px training crop
    border_roll: bool = False  # roll each border band by a random offset, as noise rolling shows it to the
    #                            networks at sampling time: a cross of strips anywhere (not in the paper)
    p_degrade: float = 0.5  # random downsampling and JPEG of the ControlNet's photo
    val_steps: int = 20  # DDIM steps of the validation samples
    control_lr_scale: float = 1.0  # ControlNet: learning-rate factor of E_c and the zero convolutions
    schedule: str | None = None  # scaled_linear (the paper's) | zero_snr (x_T pure noise, Lin et al.
    #                              2024; with prediction v). MatGen's choice; unset: its warm start's.
    #                              The ControlNet and prior take their MatGen's
    prediction: str | None = None  # epsilon | v (what the networks output); unset: see schedule
    level_swap: float = 0.0  # ControlNet: in the top share of the timesteps, x_t sits around the training
    #                          means' levels (as sampling starts) and the target is still the sample's x_0,
    #                          so the levels must come from the photo (not in the paper; 0 = off)
    estimate_start: float = 0.0  # ControlNet: share of the samples noised, as a capture with --init estimator
    #                              starts, from the latent of the parent model's estimator's maps for their
    #                              photo (moved part of the way to the truth's), at t <= estimate_t_max T;
    #                              the target is still the truth's x_0 (train.noising.estimate_noised; 0 = off)
    estimate_t_max: float = 0.25  # the highest of those timesteps, a fraction of T (captures start at 0.2 T)
    map_weight: float = 0.0  # ControlNet: add this times a loss on the maps decoded from the x_0 estimate
    #                          (train.stages.map_loss: the metrics' own terms; not in the paper, 0 = off)
    height_loss: str = "absolute"  # estimator: absolute (squared error of the height as output, against the
    #                                truth stretched to [0, 1]) | stretched (the output stretched to [0, 1]
    #                                too, as the evaluation compares them, plus a tenth of the absolute term
    #                                to keep the output's range anchored) | correlation (the output's
    #                                correlation with the truth, plus the same anchor;
    #                                models.estimator.estimator_loss)
    estimator_blocks: int = 0  # estimator: residual blocks per level (0: the default, 1). A deeper one
    #                            warm-started from a shallower one starts with the new blocks as
    #                            identities (MapEstimator.grown_state), so it starts from its maps
    # Prior
    text_encoder: str | None = None  # a local sentence-transformers folder (default: MiniLM)

    def check(self) -> TrainConfig:
        if self.stage not in STAGES:
            raise InputError(f"unknown stage {self.stage!r}; choose one of {', '.join(STAGES)}")
        if self.stage not in ("vae", "estimator") and not self.init:
            need = "a vae run" if self.stage == "matgen" else "a matgen run"
            raise InputError(f"the {self.stage} stage starts from {need}: pass --init RUN (or --init MODEL_DIR, "
                             "an exported model)")
        if self.stage == "vae" and not self.train_encoder and not self.init:
            raise InputError("fine-tuning the decoder only (train_encoder = false) starts from a vae run: "
                             "pass --init RUN (or --init MODEL_DIR, an exported model)")
        for name in ("max_steps", "batch_size", "grad_accum", "save_every", "val_every", "log_every"):
            if getattr(self, name) < 1:
                raise InputError(f"{name.replace('_', '-')} must be at least 1")
        if self.max_minutes is not None and not self.max_minutes > 0:
            raise InputError(f"--max-minutes must be positive, got {self.max_minutes}")
        if self.mixed_precision not in ("no", "fp16", "bf16"):
            raise InputError("--mixed-precision must be no, fp16 or bf16")
        if self.perceptual not in ("auto", "lpips", "render", "none"):
            raise InputError("perceptual must be auto, lpips, render or none")
        if self.perceptual == "lpips" and not self.lpips:
            raise InputError("perceptual = lpips needs --lpips WEIGHTS.safetensors")
        if not 0 <= self.mask_max <= 1 or not 0 <= self.cond_drop <= 1 or not 0 <= self.p_border <= 1:
            raise InputError("mask_max, p_border and cond_drop must be in [0, 1]")
        if self.border_max is not None and not 0 < self.border_max < 0.5:
            raise InputError(f"border_max is a fraction of each side, in (0, 0.5), not {self.border_max}")
        if self.gradient_weight < 0 or self.latent_noise < 0:
            raise InputError("gradient_weight and latent_noise must be at least 0")
        if self.noise_offset < 0:
            raise InputError("noise_offset must be at least 0")
        for name, share in (*((n, "training samples") for n in SAMPLE_SHARES), ("level_swap", "timesteps"),
                            ("estimate_start", "training samples"), ("estimate_t_max", "timesteps")):
            if not 0 <= getattr(self, name) <= 1:
                raise InputError(f"{name} must be in [0, 1] (a share of the {share}), not {getattr(self, name)}")
        if self.control_lr_scale <= 0:
            raise InputError("control_lr_scale must be positive")
        if self.schedule not in (None, *SCHEDULES) or self.prediction not in (None, *PREDICTIONS):
            raise InputError(f"schedule must be one of {', '.join(SCHEDULES)} and prediction one of "
                             f"{', '.join(PREDICTIONS)}, not {self.schedule!r} / {self.prediction!r}")
        if self.schedule == "zero_snr" and self.prediction == "epsilon":
            raise InputError("schedule zero_snr needs prediction v: at t = T, where x_T is pure noise, a "
                             "predicted noise says nothing of the material")
        if self.level_swap > 0 and self.schedule == "zero_snr":
            raise InputError("level_swap moves the levels x_t keeps of x_0; under the zero_snr schedule x_T "
                             "keeps none, and the swap is not needed")
        if self.estimate_start > 0 and self.schedule == "zero_snr":
            raise InputError("estimate_start follows the scaled_linear schedule's captures, which start at 0.2 T "
                             "from the estimate; under zero_snr a capture starts from the networks' own estimate")
        for name in ("level_swap", "map_weight", "estimate_start"):
            if getattr(self, name) > 0 and self.stage != "controlnet":
                raise InputError(f"{name} is a controlnet setting; the {self.stage} stage does not take it")
        if self.height_loss not in HEIGHT_LOSSES:
            raise InputError(f"height_loss must be one of {', '.join(HEIGHT_LOSSES)}, not {self.height_loss!r}")
        if not 0 <= self.estimator_blocks <= 8:
            raise InputError(f"estimator_blocks must be between 0 (the default) and 8, not {self.estimator_blocks}")
        if self.estimator_blocks and self.stage != "estimator":
            raise InputError(f"estimator_blocks is an estimator setting; the {self.stage} stage does not take it")
        if self.height_loss != "absolute" and self.stage != "estimator":
            raise InputError(f"height_loss is an estimator setting; the {self.stage} stage does not take it")
        if self.map_weight < 0:
            raise InputError(f"map_weight must be at least 0, not {self.map_weight}")
        return self

    @property
    def learning_rate(self) -> float:
        return self.lr if self.lr is not None else DEFAULT_LR[self.stage]

    @property
    def perceptual_kind(self) -> str:
        if self.perceptual == "auto":
            return "lpips" if self.lpips else "render"
        return self.perceptual

    def to_dict(self) -> dict:
        return asdict(self)


DEFAULT_LR = {"vae": 3e-4, "matgen": 2e-4, "controlnet": 2e-4, "prior": 1e-3, "levels": 1e-3, "estimator": 3e-4}


def run_dir(out: str) -> Path:
    """``out`` as given when it is a path, else a folder of that name under RUNS_DIR."""
    p = Path(out).expanduser()
    return p if (p.is_absolute() or os.sep in out or out.startswith(".")) else RUNS_DIR / out


def read_config_file(path: str | os.PathLike) -> dict:
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such config file")
    text = path.read_text(encoding="utf-8")
    try:
        if path.suffix.lower() == ".toml":
            import tomllib

            doc = tomllib.loads(text)
        else:
            doc = json.loads(text)
    except Exception as e:  # noqa: BLE001 - any parse error is the user's file
        raise InputError(f"{path}: cannot parse it ({e})") from None
    if not isinstance(doc, dict):
        raise InputError(f"{path}: expected a table of settings")
    known = {f.name for f in fields(TrainConfig)}
    unknown = sorted(set(doc) - known)
    if unknown:
        raise InputError(f"{path}: unknown settings {', '.join(unknown)}")
    return doc


def make_config(stage: str, data: str, out: str, file: str | None = None, **overrides) -> TrainConfig:
    """Stage defaults, then the config file, then the flags that were given (not None)."""
    base = TrainConfig(stage=stage, data=data, out=out)
    if file:
        base = replace(base, **read_config_file(file))
    given = {k: v for k, v in overrides.items() if v is not None}
    return replace(base, **given).check()
