"""Model bundles: a folder holding every network of a trained ControlMat model.

Layout (diffusers' ``save_pretrained`` for the diffusers models, the same shape for ours)::

    bundle.json          preset, versions, SHA-256 of every file, training data and steps
    README.md            the model card
    vae/                 config.json + diffusion_pytorch_model.safetensors
    unet/                config.json + diffusion_pytorch_model.safetensors
    controlnet/          (optional) the same
    encoder/             config.json + model.safetensors  (GlobalCondition)
    prior/               (optional) config.json + model.safetensors  (TextPrior)
    levels/              (optional) config.json + model.safetensors  (LevelsHead; not in the paper)
    estimator/           (optional) config.json + model.safetensors  (MapEstimator; not in the paper)

Loading checks every hash before reading any weight and refuses a tampered, truncated or
missing file with a message naming it. Weights are only ever read from safetensors; nothing
is unpickled.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import nn

from controlmat.errors import InputError
from controlmat.models.encoders import GlobalCondition, LevelsHead, TextPrior, load_safetensors
from controlmat.models.estimator import EstimatorConfig, MapEstimator
from controlmat.models.presets import EncoderConfig, LevelsConfig, Preset, PriorConfig, get_preset

BUNDLE_JSON = "bundle.json"
FORMAT = "controlmat-model"
FORMAT_VERSION = 1
#: The networks a bundle can hold, in bundle.json's order.
COMPONENTS = ("vae", "unet", "controlnet", "encoder", "prior", "levels", "estimator")


@dataclass
class Bundle:
    """The networks of a model, ready for inference."""

    preset: Preset
    vae: nn.Module
    unet: nn.Module
    encoder: GlobalCondition
    controlnet: nn.Module | None = None
    prior: TextPrior | None = None
    info: dict = field(default_factory=dict)
    levels: LevelsHead | None = None
    estimator: MapEstimator | None = None

    def to(self, device=None, dtype=None) -> Bundle:
        for m in self.modules():
            if dtype is not None:
                m.to(dtype)
            if device is not None and torch.device(device) != next(m.parameters()).device:
                m.to(device)
        return self

    def modules(self) -> list[nn.Module]:
        return [m for m in (self.vae, self.unet, self.encoder, self.controlnet, self.prior, self.levels, self.estimator)
                if m is not None]

    def channels_last(self) -> Bundle:
        """Convolution weights in channels-last layout: measured 17% faster denoising steps on
        the CPU (bench/models.py); results are the same up to float rounding."""
        for m in (self.unet, self.controlnet, self.vae):
            if m is not None:
                m.to(memory_format=torch.channels_last)
        return self

    def eval(self) -> Bundle:
        for m in self.modules():
            m.eval()
        return self


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _save_module(module: nn.Module, folder: Path, config: dict, dtype: torch.dtype | None) -> None:
    from safetensors.torch import save_file

    folder.mkdir(parents=True, exist_ok=True)
    state = {k: (v.to(dtype) if dtype is not None and v.is_floating_point() else v).detach().contiguous().cpu()
             for k, v in module.state_dict().items()}
    save_file(state, str(folder / "model.safetensors"))
    (folder / "config.json").write_text(json.dumps(config, indent=2) + "\n")


def save_bundle(bundle: Bundle, dst: str | os.PathLike, *, dtype: torch.dtype | None = None,
                training: dict | None = None, card: str | None = None, overwrite: bool = False,
                sampling: dict | None = None, diffusion: dict | None = None) -> Path:
    """Write a bundle folder atomically (fp16 with ``dtype=torch.float16`` for shipping).
    ``diffusion``: the networks' noise schedule and prediction (default: the bundle's own;
    none recorded means the paper's, diffusion.schedule.NoiseSchedule.of)."""
    from controlmat import __version__
    from controlmat.material.io import atomic_folder

    dst = Path(dst)
    with atomic_folder(dst, overwrite=overwrite) as tmp:
        for name in ("vae", "unet", "controlnet"):
            model = getattr(bundle, name)
            if model is None:
                continue
            if dtype is not None:
                model = _copy_to(model, dtype)
            model.save_pretrained(str(tmp / name), safe_serialization=True)
            cfg_path = tmp / name / "config.json"  # diffusers records where the model was loaded from: not ours to ship
            cfg = json.loads(cfg_path.read_text())
            if cfg.pop("_name_or_path", None) is not None:
                cfg_path.write_text(json.dumps(cfg, indent=2, sort_keys=True) + "\n")
        enc_cfg = {"encoder": dataclasses.asdict(bundle.encoder.config),
                   "cross_attention_dim": bundle.encoder.cross_attention_dim}
        _save_module(bundle.encoder, tmp / "encoder", enc_cfg, dtype)
        if bundle.prior is not None:
            prior_cfg = {"prior": dataclasses.asdict(bundle.prior.config),
                         "embed_dim": bundle.encoder.config.embed_dim}
            _save_module(bundle.prior, tmp / "prior", prior_cfg, dtype)
        if bundle.levels is not None:
            _save_module(bundle.levels, tmp / "levels", levels_config(bundle.levels), dtype)
        if bundle.estimator is not None:
            _save_module(bundle.estimator, tmp / "estimator", {"estimator": bundle.estimator.config.to_dict()}, dtype)
        doc = {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "preset": bundle.preset.name,
            "preset_config": bundle.preset.to_dict(),
            "controlmat_version": __version__,
            "dtype": str(dtype or next(bundle.unet.parameters()).dtype).replace("torch.", ""),
            "components": [n for n in COMPONENTS
                           if getattr(bundle, n) is not None],
            "training": training or bundle.info.get("training", {}),
            "sampling": sampling or bundle.info.get("sampling", {}),
        }
        if diffusion or bundle.info.get("diffusion"):
            doc["diffusion"] = dict(diffusion or bundle.info["diffusion"])
        (tmp / "README.md").write_text(card or default_card(doc))  # the model card is hashed too
        doc["files"] = {str(p.relative_to(tmp)): sha256(p) for p in sorted(tmp.rglob("*")) if p.is_file()}
        (tmp / BUNDLE_JSON).write_text(json.dumps(doc, indent=2) + "\n")
    return dst


def _copy_to(model: nn.Module, dtype: torch.dtype) -> nn.Module:
    import copy

    # nn.Module.to, not diffusers' override: that one warns about float32-only modules on
    # every cast, and these networks have none
    return nn.Module.to(copy.deepcopy(model), dtype)


def default_card(doc: dict) -> str:
    t = doc.get("training") or {}
    lines = [f"# controlmat model ({doc['preset']} preset)", "",
             f"- controlmat {doc['controlmat_version']}, weights in {doc['dtype']}",
             f"- components: {', '.join(doc['components'])}"]
    d = doc.get("diffusion") or {}
    lines.append(f"- diffusion: {d.get('schedule', 'scaled_linear')} noise schedule, "
                 f"{d.get('prediction', 'epsilon')} prediction")
    for key in ("data", "steps", "wall_time", "losses", "metrics", "perceptual_loss"):
        if key in t:
            lines.append(f"- {key.replace('_', ' ')}: {t[key]}")
    if not t:
        lines.append("- untrained (random initialisation): for tests only")
    return "\n".join(lines) + "\n"


def verify_bundle(folder: str | os.PathLike) -> dict:
    """Check bundle.json and the SHA-256 of every file it lists; return the document."""
    folder = Path(folder)
    meta_path = folder / BUNDLE_JSON
    if not folder.is_dir():
        raise InputError(f"{folder}: no such model folder")
    if not meta_path.is_file():
        raise InputError(f"{folder}: not a controlmat model ({BUNDLE_JSON} is missing)")
    try:
        doc = json.loads(meta_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise InputError(f"{meta_path}: not valid JSON ({e})") from None
    if doc.get("format") != FORMAT:
        raise InputError(f"{meta_path}: not a controlmat model bundle")
    files = doc.get("files")
    if not isinstance(files, dict) or not files:
        raise InputError(f"{meta_path}: lists no files")
    for rel, expected in files.items():
        path = folder / rel
        if Path(rel).is_absolute() or ".." in Path(rel).parts:
            raise InputError(f"{meta_path}: file entry {rel!r} points outside the model folder")
        if not path.is_file():
            raise InputError(f"{folder}: {rel} is missing; the model is incomplete (re-export "
                             "or re-download it)")
        actual = sha256(path)
        if actual != expected:
            raise InputError(f"{path}: its SHA-256 does not match {BUNDLE_JSON} (the file is "
                             "truncated or was changed); refusing to load it")
    return doc


def load_bundle(folder: str | os.PathLike, *, device: str | torch.device = "cpu",
                dtype: torch.dtype = torch.float32) -> Bundle:
    """Load a verified bundle (see :func:`verify_bundle`) onto ``device`` in ``dtype``."""
    from diffusers import AutoencoderKL, ControlNetModel, UNet2DConditionModel

    folder = Path(folder)
    doc = verify_bundle(folder)
    preset = get_preset(doc["preset"])
    kw = {"use_safetensors": True, "local_files_only": True, "torch_dtype": dtype}
    vae = AutoencoderKL.from_pretrained(str(folder / "vae"), **kw)
    unet = UNet2DConditionModel.from_pretrained(str(folder / "unet"), **kw)
    controlnet = None
    if (folder / "controlnet").is_dir():
        controlnet = ControlNetModel.from_pretrained(str(folder / "controlnet"), **kw)
    enc_cfg = json.loads((folder / "encoder" / "config.json").read_text())
    encoder = GlobalCondition(EncoderConfig(**_tuples(enc_cfg["encoder"])), enc_cfg["cross_attention_dim"])
    encoder.load_state_dict(_float(load_safetensors(folder / "encoder" / "model.safetensors")), strict=True)
    prior = None
    if (folder / "prior").is_dir():
        pcfg = json.loads((folder / "prior" / "config.json").read_text())
        prior = TextPrior(PriorConfig(**pcfg["prior"]), pcfg["embed_dim"])
        prior.load_state_dict(_float(load_safetensors(folder / "prior" / "model.safetensors")), strict=True)
    levels = None
    if (folder / "levels").is_dir():
        levels = levels_head(json.loads((folder / "levels" / "config.json").read_text()))
        levels.load_state_dict(_float(load_safetensors(folder / "levels" / "model.safetensors")), strict=True)
    estimator = None
    if (folder / "estimator").is_dir():
        ecfg = json.loads((folder / "estimator" / "config.json").read_text())
        estimator = MapEstimator(EstimatorConfig.from_dict(ecfg["estimator"]))
        estimator.load_state_dict(_float(load_safetensors(folder / "estimator" / "model.safetensors")), strict=True)
    for m in (encoder, prior, levels, estimator):
        if m is not None:
            m.to(dtype=dtype)
    bundle = Bundle(preset, vae, unet, encoder, controlnet, prior, info=doc, levels=levels, estimator=estimator)
    return bundle.to(device=device).eval()


def levels_config(head: LevelsHead) -> dict:
    """The config.json of a levels head."""
    return {"levels": dataclasses.asdict(head.config), "embed_dim": head.embed_dim,
            "latent_channels": head.latent_channels, "image_size": head.image_size}


def levels_head(cfg: dict) -> LevelsHead:
    """An (untrained) levels head from its config.json."""
    return LevelsHead(LevelsConfig(**cfg["levels"]), int(cfg["embed_dim"]), int(cfg["latent_channels"]),
                      int(cfg["image_size"]))


def _tuples(d: dict) -> dict:
    return {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}


def _float(state: dict) -> dict:
    return {k: v.float() if v.is_floating_point() else v for k, v in state.items()}


def build_bundle(preset_name: str, *, controlnet: bool = True, prior: bool = True, levels: bool = False,
                 estimator: EstimatorConfig | None = None, seed: int = 0) -> Bundle:
    """A randomly initialised bundle of a preset (tests, and the start of training)."""
    from controlmat.models.controlnet import build_controlnet
    from controlmat.models.unet import build_unet
    from controlmat.models.vae import build_vae

    preset = get_preset(preset_name)
    torch.manual_seed(seed)
    vae = build_vae(preset)
    unet = build_unet(preset)
    cn = build_controlnet(unet, preset) if controlnet else None
    if preset.encoder.kind != "small":
        raise InputError(f"the {preset_name} preset uses an open_clip encoder: build it with "
                         "OpenCLIPImageEncoder and a local checkpoint")
    enc = GlobalCondition(preset.encoder, preset.unet.cross_attention_dim)
    pr = TextPrior(preset.prior, preset.encoder.embed_dim) if prior else None
    lv = LevelsHead.for_preset(preset) if levels else None
    est = MapEstimator(estimator) if estimator is not None else None
    return Bundle(preset, vae, unet, enc, cn, pr, levels=lv, estimator=est)
