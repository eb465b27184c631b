"""Run folders, and turning runs into model bundles.

A run folder (``~/.cache/controlmat/runs/NAME`` by default) holds ``run.json`` (stage,
preset, config, the parent run), ``state/`` (the latest training state), ``logs/``
(train.csv, TensorBoard events, rank summaries) and ``val/`` (validation sheets). The
stages chain: vae <- matgen <- controlnet, matgen <- prior; a run's components are its
own EMA weights plus those of its ancestors. The oldest run of a chain may start from an
exported model instead of a run (``--init MODEL_DIR``, recorded as ``parent_model`` with
the SHA-256 of its bundle.json): the model's networks are then the chain's first ancestor.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import torch
from torch import nn

from controlmat.diffusion.schedule import PAPER_DIFFUSION
from controlmat.errors import InputError
from controlmat.models.presets import Preset, get_preset
from controlmat.train.state import find_state

RUN_JSON = "run.json"
BUNDLE_JSON = "bundle.json"


def read_run(run: str | os.PathLike) -> dict:
    run = Path(run)
    path = run / RUN_JSON
    if not path.is_file():
        raise InputError(f"{run}: not a training run ({RUN_JSON} is missing)")
    return json.loads(path.read_text())


def run_chain(run: str | os.PathLike) -> list[tuple[Path, dict]]:
    """The run and its ancestors, oldest first."""
    chain, seen = [], set()
    cur: Path | None = Path(run).resolve()
    while cur is not None:
        if cur in seen:
            raise InputError(f"{cur}: the runs' parents form a loop")
        seen.add(cur)
        doc = read_run(cur)
        chain.append((cur, doc))
        cur = Path(doc["parent"]) if doc.get("parent") else None
    return chain[::-1]


def is_model(path: str | os.PathLike) -> bool:
    """Whether ``path`` is an exported model folder (rather than a run)."""
    return (Path(path) / BUNDLE_JSON).is_file()


def model_record(model: str | os.PathLike) -> dict:
    """What a run started from a model records of it (``parent_model``)."""
    from controlmat.models.bundle import sha256

    return {"path": str(Path(model).resolve()), "sha256": sha256(Path(model) / BUNDLE_JSON)}


def chain_model(chain: list[tuple[Path, dict]]) -> Path | None:
    """The exported model a run chain started from (its oldest run's ``parent_model``), if any;
    refused when that model is gone or has changed since."""
    from controlmat.models.bundle import sha256

    rec = chain[0][1].get("parent_model") if chain else None
    if not rec:
        return None
    model = Path(rec["path"])
    if not is_model(model):
        raise InputError(f"{chain[0][0]}: it started from the model {model}, which is gone; put that model back "
                         "(or export this run's own networks with their other runs)")
    if sha256(model / BUNDLE_JSON) != rec["sha256"]:
        raise InputError(f"{chain[0][0]}: the model it started from ({model}) has changed since; its networks "
                         "would not be the ones this run trained on")
    return model


def _bundle_doc(model: Path) -> dict:
    return json.loads((Path(model) / BUNDLE_JSON).read_text())


def _model_stages(model: Path | None) -> list[dict]:
    """A model's training records (bundle.json "training" "stages"); [] for None."""
    return (_bundle_doc(model).get("training") or {}).get("stages", []) if model is not None else []


def _model_latent_mean(model: Path | None) -> list[float] | None:
    return (_bundle_doc(model).get("sampling") or {}).get("latent_mean") if model is not None else None


def inherited_latent_mean(init: Path | None) -> list[float] | None:
    """The latents' channel means a new run's validation samples start around (as the
    pipeline's do): those the parent chain's matgen run measured, else those of the model
    the chain (or ``init`` itself) is."""
    if init is None:
        return None
    if is_model(init):
        return _model_latent_mean(init)
    chain = run_chain(init)
    found = next((d["latent_mean"] for _, d in chain if d.get("latent_mean")), None)
    return found if found is not None else _model_latent_mean(chain_model(chain))


def normalizes_height(start: str | os.PathLike | None) -> bool:
    """Whether the networks of a model or run chain work on normalised heights: what the
    newest VAE training among them set (``normalize_height``); False for models and runs
    made before it existed."""
    if start is None:
        return False
    if is_model(start):
        records = _model_stages(Path(start))
    else:
        chain = run_chain(start)
        records = _model_stages(chain_model(chain)) + [d for _, d in chain]
    vaes = [r for r in records if r.get("stage") == "vae"]
    return bool(vaes and (vaes[-1].get("config") or {}).get("normalize_height", False))


def check_height_convention(cfg, init: Path | None) -> None:
    """A MatGen, ControlNet, prior or decoder-only VAE run must see heights as its VAE
    learnt them (a VAE run that trains its encoder sets the convention)."""
    if init is None or (cfg.stage == "vae" and cfg.train_encoder):
        return
    parent = normalizes_height(init)
    if parent != cfg.normalize_height:
        have = "normalised heights (normalize_height = true)" if parent else "absolute heights"
        fix = "add --normalize-height" if parent else "leave --normalize-height off"
        raise InputError(f"{init}: its VAE was trained on {have}; a {cfg.stage} run over it must see them the "
                         f"same way: {fix}")


def diffusion_of(start: str | os.PathLike | None) -> dict:
    """The noise schedule and prediction (bundle.json / run.json "diffusion") of a model, or
    of the newest MatGen training in a run chain (its starting model's when none); the
    paper's for what predates the record and for a chain without MatGen (a VAE run)."""
    if start is None:
        return dict(PAPER_DIFFUSION)
    if is_model(start):
        return {**PAPER_DIFFUSION, **(_bundle_doc(Path(start)).get("diffusion") or {})}
    chain = run_chain(start)
    found = next((d.get("diffusion") or PAPER_DIFFUSION for _, d in reversed(chain) if d["stage"] == "matgen"), None)
    model = chain_model(chain)
    if found is None:
        return diffusion_of(model) if model is not None else dict(PAPER_DIFFUSION)
    return {**PAPER_DIFFUSION, **found}


def resolve_diffusion(cfg, init: Path | None, existing: dict | None = None):
    """``cfg`` with its ``schedule`` and ``prediction`` settled. MatGen chooses them (unset:
    those of the run or model it warm-starts from, else the paper's; ``zero_snr`` alone means
    v-prediction); the ControlNet and the other stages over a MatGen learn or use its output,
    so they take its convention, and a different one asked for is refused. ``existing``: the
    run.json of the run being resumed, whose MatGen convention stays (the paper's where it
    predates the record)."""
    from dataclasses import replace

    from controlmat.train.config import run_dir

    def kept(have: dict, refusal: str):
        for key in ("schedule", "prediction"):
            want = getattr(cfg, key)
            if want and want != have[key]:
                raise InputError(refusal.format(key=key, have=have[key], want=want))
        return replace(cfg, schedule=have["schedule"], prediction=have["prediction"]).check()

    if cfg.stage == "vae":
        return cfg
    if cfg.stage == "matgen" and existing is not None:
        return kept({**PAPER_DIFFUSION, **(existing.get("diffusion") or {})},
                    f"{cfg.out}: this run trains with {{key}} {{have}}; it cannot go on with {{key}} {{want}}: "
                    "leave --{key} out, or start another run (--warm-start it)")
    if cfg.stage == "matgen":
        base = diffusion_of(run_dir(cfg.warm_start)) if cfg.warm_start else dict(PAPER_DIFFUSION)
        schedule = cfg.schedule or base["schedule"]
        same = base["prediction"] if schedule == base["schedule"] else "epsilon"
        prediction = cfg.prediction or ("v" if schedule == "zero_snr" else same)
        return replace(cfg, schedule=schedule, prediction=prediction).check()
    return kept(diffusion_of(init), f"{init}: its MatGen was trained with {{key}} {{have}}; a {cfg.stage} run over "
                                    "it works with MatGen's output and takes its {key}: leave --{key} out")


def model_components(model: str | os.PathLike) -> tuple[dict[str, nn.Module], list[dict], dict]:
    """An exported model's networks (float32) as a run's parent components, its training
    records (in the form :func:`load_components` gives) and its bundle.json."""
    from controlmat.models.bundle import COMPONENTS, load_bundle

    bundle = load_bundle(model)
    comps = {name: m for name in COMPONENTS
             if (m := getattr(bundle, name)) is not None}
    docs = [dict(d) for d in (bundle.info.get("training") or {}).get("stages", [])]
    return comps, docs, bundle.info


def run_preset(doc: dict) -> Preset:
    """The architecture a run was trained with: the preset recorded in its run.json (runs
    made since the record was added), else the named preset as the code defines it now."""
    return Preset.from_dict(doc["preset_config"]) if doc.get("preset_config") else get_preset(doc["preset"])


def build_component(name: str, preset: Preset, have: dict[str, nn.Module], run_config: dict | None = None) -> nn.Module:
    """A fresh network ``name`` of ``preset`` (the ControlNet copied from ``have``'s U-Net);
    ``run_config``: the training config of the run that trains or trained it (the
    estimator's depth, ``estimator_blocks``)."""
    from controlmat.models.controlnet import build_controlnet
    from controlmat.models.encoders import GlobalCondition, LevelsHead, TextPrior
    from controlmat.models.unet import build_unet
    from controlmat.models.vae import build_vae

    if name == "vae":
        return build_vae(preset)
    if name == "unet":
        return build_unet(preset)
    if name == "encoder":
        return GlobalCondition(preset.encoder, preset.unet.cross_attention_dim)
    if name == "controlnet":
        return build_controlnet(have["unet"], preset)
    if name == "prior":
        return TextPrior(preset.prior, preset.encoder.embed_dim)
    if name == "levels":
        return LevelsHead.for_preset(preset)
    if name == "estimator":
        from controlmat.models.estimator import EstimatorConfig, MapEstimator

        config = EstimatorConfig.for_preset(preset)
        blocks = (run_config or {}).get("estimator_blocks") or 0
        return MapEstimator(dataclasses.replace(config, blocks=blocks) if blocks else config)
    raise ValueError(name)


def component_state(weights: dict, name: str) -> dict:
    """The state dict of component ``name`` in a training state's flat ``name.key`` weights."""
    prefix = name + "."
    return {k[len(prefix):]: v for k, v in weights.items() if k.startswith(prefix)}


def load_components(run: str | os.PathLike, *, ema: bool = True) -> tuple[dict[str, nn.Module], list[dict]]:
    """Every component a run (with its ancestors) has trained, with EMA weights (or the raw
    weights with ``ema=False``), and the run documents (for the model card). A chain that
    started from an exported model begins with that model's networks and training records."""
    from safetensors.torch import load_file

    from controlmat.train.config import TRAINS

    comps: dict[str, nn.Module] = {}
    docs: list[dict] = []
    preset_name = None
    chain = run_chain(run)
    model = chain_model(chain)
    if model is not None:
        comps, docs, info = model_components(model)
        preset_name = info["preset"]
    for path, doc in chain:
        preset_name = preset_name or doc["preset"]
        if doc["preset"] != preset_name:
            raise InputError(f"{path}: preset {doc['preset']} differs from its parent's ({preset_name})")
        state = find_state(path)
        if state is None:
            raise InputError(f"{path}: the run has no saved state yet (train it for at least save_every steps)")
        weights = load_file(str(state / ("ema.safetensors" if ema else "model.safetensors")))
        preset = run_preset(doc)
        for name in TRAINS[doc["stage"]]:
            module = build_component(name, preset, comps, doc.get("config"))
            module.load_state_dict(component_state(weights, name), strict=True)
            comps[name] = module.eval()
        if doc.get("vae_scaling_factor") and "vae" in comps:
            comps["vae"].register_to_config(scaling_factor=float(doc["vae_scaling_factor"]))
        trainer = json.loads((state / "trainer.json").read_text())
        docs.append({"run": str(path), "stage": doc["stage"], "steps": trainer["step"],
                     "wall_time_s": round(trainer.get("wall_time", 0.0)), "losses": trainer.get("last_logs", {}),
                     "config": doc.get("config", {}), "data": doc.get("data_info", {})})
    return comps, docs


def export_model(runs: list[str], dst: str | os.PathLike, *, dtype: torch.dtype | None = torch.float16,
                 card: str | None = None, metrics: dict | None = None, overwrite: bool = False,
                 sampling: dict | None = None, vae: str | None = None) -> Path:
    """Gather the components of ``runs`` (and their ancestors) into a model bundle.

    ``vae``: a decoder fine-tuning run (``train_encoder = false``) of the runs' own VAE,
    whose decoder replaces theirs (the latent space is the same, so MatGen still fits)."""
    from controlmat.models.bundle import Bundle, save_bundle

    comps: dict[str, nn.Module] = {}
    docs: list[dict] = []
    origin: dict[str, str] = {}
    inherited: dict[str, bool] = {}  # whether the component is a starting model's (--init MODEL_DIR)
    for r in runs:
        c, d = load_components(r)
        model = chain_model(run_chain(r))
        model_runs = {x["run"] for x in _model_stages(model)}
        for name, module in c.items():
            src = next(x["run"] for x in reversed(d) if name in _trains(x["stage"]))  # who trained it last
            inherits = src in model_runs
            if name in comps and origin[name] != src:
                if inherits == inherited[name]:
                    raise InputError(f"{r}: its {name} comes from {src}, another run's from {origin[name]}; "
                                     "export runs that share their ancestors")
                if inherits:
                    continue  # the model's, trained on by another of these runs: that one is kept
            elif name in comps:
                continue
            comps[name], origin[name], inherited[name] = module, src, inherits
        docs += [x for x in d if x["run"] not in {y["run"] for y in docs}]
    if vae is not None and "vae" in comps:
        chain = _decoder_run_chain(vae)
        lineage = {str(p) for p, _ in chain[:-1]}
        # a decoder run started from a model: that model's VAE runs too
        lineage |= {d["run"] for d in _model_stages(chain_model(chain)) if d["stage"] == "vae"}
        first = next((x["run"] for x in docs if x["stage"] == "vae"), origin["vae"])  # who made the latent space
        if str(first) not in lineage:
            raise InputError(f"{vae}: it fine-tunes another VAE than the runs' ({first})")
        c, d = load_components(vae)
        c["vae"].register_to_config(scaling_factor=float(comps["vae"].config.scaling_factor))
        comps["vae"] = c["vae"]
        docs += [x for x in d if x["run"] not in {y["run"] for y in docs}]
    for need in ("vae", "unet", "encoder"):
        if need not in comps:
            raise InputError(f"the runs give no {need}: a model needs at least a vae and a matgen run")
    preset = run_preset(read_run(runs[0]))
    training = {"stages": docs, "steps": _steps(docs),
                "wall_time": f"{sum(d['wall_time_s'] for d in docs) / 3600:.2f} h",
                "perceptual_loss": next((("LPIPS" if d["config"].get("lpips") else "rendering loss")
                                         for d in docs if d["stage"] == "vae" and d["config"].get("perceptual") != "none"),
                                        "none")}
    if metrics:
        training["metrics"] = metrics
    bundle = Bundle(preset, comps["vae"], comps["unet"], comps["encoder"], comps.get("controlnet"), comps.get("prior"),
                    levels=comps.get("levels"), estimator=comps.get("estimator"))
    # a chain started from a model carries its recommended sampling on, under the flags given
    sampling = {**{k: v for k, v in model_sampling(runs).items() if k != "latent_mean"}, **(sampling or {})}
    if "latent_mean" not in sampling:
        mean = _latent_mean(runs, comps["vae"])
        if mean is not None:
            sampling["latent_mean"] = mean
    conventions = {json.dumps(diffusion_of(r), sort_keys=True) for r in runs}
    if len(conventions) > 1:
        raise InputError(f"the runs' MatGens predict in different ways ({'; '.join(sorted(conventions))}): "
                         "export runs over the same MatGen")
    diffusion = diffusion_of(runs[0])
    return save_bundle(bundle, dst, dtype=dtype, training=training, card=card, overwrite=overwrite, sampling=sampling,
                       diffusion=None if diffusion == PAPER_DIFFUSION else diffusion)


def replace_decoder(model: str | os.PathLike, vae: str, dst: str | os.PathLike, *,
                    dtype: torch.dtype | None = torch.float16, card: str | None = None, overwrite: bool = False,
                    sampling: dict | None = None) -> Path:
    """A new bundle: the exported ``model`` with its VAE's decoder replaced by that of the
    decoder fine-tuning run ``vae``, which must have started from this very VAE (its frozen
    encoder equals the model's, at the model's precision). The runs behind a shipped model
    need not exist any more. Training records, recommended sampling (unless ``sampling``
    overrides some of it) and card carry over; the run (with the decoder fine-tunings it
    continues) is added to the records."""
    from controlmat.models.bundle import load_bundle, save_bundle

    bundle = load_bundle(model)
    doc = _decoder_run_chain(vae)[-1][1]
    if doc["preset"] != bundle.preset.name:
        raise InputError(f"{vae}: preset {doc['preset']}, the model's is {bundle.preset.name}")
    comps, docs = load_components(vae)
    new = comps["vae"]
    stored = str(bundle.info.get("dtype", "float32"))
    have, got = _latent_space(bundle.vae), _latent_space(new)
    cast = getattr(torch, stored)
    if have.keys() != got.keys() or any(not torch.equal(got[k].to(cast).float(), have[k].float()) for k in have):
        raise InputError(f"{vae}: its encoder is not this model's ({model}): it fine-tunes another VAE, and its "
                         "decoder would not read this model's latents")
    new.register_to_config(scaling_factor=float(bundle.vae.config.scaling_factor))
    bundle.vae = new.to(next(bundle.unet.parameters()).dtype)
    training = json.loads(json.dumps(bundle.info.get("training") or {}))
    tuned = [d for d in docs if d["stage"] == "vae" and d["config"].get("train_encoder") is False]
    training["stages"] = [*training.get("stages", []), *tuned]  # the decoder fine-tunings of the chain
    training["steps"] = {**training.get("steps", {}), "vae_decoder": _steps(tuned)["vae_decoder"]}
    training["wall_time"] = f"{sum(d['wall_time_s'] for d in training['stages']) / 3600:.2f} h"
    recommended = {**(bundle.info.get("sampling") or {}), **(sampling or {})}
    old_card = (Path(model) / "README.md").read_text(encoding="utf-8") if (Path(model) / "README.md").is_file() else None
    return save_bundle(bundle, dst, dtype=dtype, training=training, card=card or old_card, overwrite=overwrite,
                       sampling=recommended)


def resave_model(model: str | os.PathLike, dst: str | os.PathLike, *, dtype: torch.dtype | None = torch.float16,
                 card: str | None = None, overwrite: bool = False, sampling: dict | None = None) -> Path:
    """A copy of the exported ``model`` with other recommended sampling (``sampling`` over
    its own) and, if given, another card: the same networks and training records, so that
    a sampling chosen on the validation materials ships without retraining."""
    from controlmat.models.bundle import load_bundle, save_bundle

    if Path(dst).resolve() == Path(model).resolve():
        raise InputError(f"{dst}: the model itself; write the new bundle to another folder")
    bundle = load_bundle(model)
    recommended = {**(bundle.info.get("sampling") or {}), **(sampling or {})}
    old_card = (Path(model) / "README.md").read_text(encoding="utf-8") if (Path(model) / "README.md").is_file() else None
    return save_bundle(bundle, dst, dtype=dtype, training=bundle.info.get("training"), card=card or old_card,
                       overwrite=overwrite, sampling=recommended)


def _decoder_run_chain(vae: str) -> list[tuple[Path, dict]]:
    """The run chain of ``vae``, which must be a decoder fine-tuning run (for --vae)."""
    chain = run_chain(vae)
    doc = chain[-1][1]
    if doc["stage"] != "vae" or doc.get("config", {}).get("train_encoder", True):
        raise InputError(f"{vae}: --vae takes a decoder fine-tuning run (a vae run with train_encoder = false)")
    return chain


def _latent_space(vae: nn.Module) -> dict[str, torch.Tensor]:
    """The weights that make a VAE's latents: its encoder and quant_conv."""
    return {k: v for k, v in vae.state_dict().items() if k.startswith(("encoder.", "quant_conv."))}


def _latent_mean(runs: list[str], vae: nn.Module) -> list[float] | None:
    """The latents' per-channel mean from the matgen run (measured when it started), or,
    for runs made before it was recorded, measured now on that run's validation data."""
    import warnings

    from controlmat.train.batches import latent_mean, val_batch

    for r in runs:
        for path, doc in run_chain(r):
            if doc["stage"] != "matgen":
                continue
            if doc.get("latent_mean"):
                return [float(v) for v in doc["latent_mean"]]
            cfg = doc.get("config", {})
            root = cfg.get("val_data") or cfg.get("data")
            if root and not cfg.get("val_data"):
                from controlmat.data.datasets import parse_data_mix

                root = parse_data_mix(root)[0][0]
            try:
                batch = val_batch(root, int(cfg.get("size") or 64), 64)
            except Exception as e:  # data moved or deleted: sample from N(0, I) as before
                warnings.warn(f"{path}: no latent_mean recorded and its data ({root}) is unreadable ({e}); "
                              "the model will start sampling from N(0, I)", stacklevel=2)
                return None
            return latent_mean(vae, batch["material"], float(vae.config.scaling_factor))
    return model_sampling(runs).get("latent_mean")


def model_sampling(runs: list[str]) -> dict:
    """The recommended sampling (bundle.json "sampling") of the model the runs' chains
    started from (``--init MODEL_DIR``), or {} when they started from runs only."""
    for r in runs:
        model = chain_model(run_chain(r))
        if model is not None:
            return dict(_bundle_doc(model).get("sampling") or {})
    return {}


def _steps(docs: list[dict]) -> dict[str, int]:
    """Training steps per stage label, summed over the runs of the records (a model carried
    on has several runs of one stage)."""
    steps: dict[str, int] = {}
    for d in docs:
        steps[_stage_label(d)] = steps.get(_stage_label(d), 0) + d["steps"]
    return steps


def _stage_label(doc: dict) -> str:
    """A run's stage, told apart from its parent's when it fine-tuned the VAE's decoder."""
    return doc["stage"] + ("_decoder" if doc["config"].get("train_encoder") is False else "")


def _trains(stage: str) -> tuple[str, ...]:
    from controlmat.train.config import TRAINS

    return TRAINS[stage]
