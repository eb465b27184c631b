"""The training loop shared by every stage, on Hugging Face Accelerate: one CPU process,
one GPU, or ``accelerate launch`` over many (DDP; FSDP/DeepSpeed through Accelerate's
config). EMA, gradient accumulation, mixed precision, gradient checkpointing, warm-up,
validation sheets, CSV and TensorBoard logs, atomic resumable states."""

from __future__ import annotations

import contextlib
import csv
import hashlib
import json
import os
import signal
import time
from pathlib import Path

import torch
from torch import nn

from controlmat.errors import InputError
from controlmat.models.presets import get_preset
from controlmat.train import state as st
from controlmat.train.batches import latent_mean, val_batch  # noqa: F401 (re-exported)
from controlmat.train.config import TrainConfig, run_dir
from controlmat.train.runs import (
    RUN_JSON,
    check_height_convention,
    component_state,
    inherited_latent_mean,
    is_model,
    load_components,
    model_components,
    model_record,
    read_run,
    resolve_diffusion,
    run_preset,
)

#: Fault injection for the resume tests: after this step the process sends itself the signal
#: named by FAULT_SIGNAL_ENV (KILL by default; TERM and INT test the stop that saves).
FAULT_ENV = "CONTROLMAT_FAULT_AT_STEP"
FAULT_SIGNAL_ENV = "CONTROLMAT_FAULT_SIGNAL"
FAULT_RANK_ENV = "CONTROLMAT_FAULT_RANK"  # only this rank (default: every rank)
MAX_KEYS = 512  # sample keys kept per rank for the rank summary


class TrainingStopped(Exception):
    """A run stopped by SIGTERM or SIGINT after saving its state at ``step`` (the CLI exits
    128 + ``signum``)."""

    def __init__(self, signum: int, step: int, run: Path):
        self.signum, self.step, self.run = signum, step, run
        super().__init__(f"{run}: stopped by {signal.Signals(signum).name} at step {step}; the state is saved, "
                         "continue with --resume")


class Stopper:
    """When a run stops before ``max_steps``: at the last step that fits a wall-clock budget
    (by the mean step time so far), or at the end of the step in progress when SIGTERM or
    SIGINT comes (a second one acts at once, as it would without this). Under several
    processes every rank stops at the same step: after each step the ranks agree on the
    largest of their codes (0 go on, 1 the budget, 128 + the signal's number, the shell's
    exit code for it)."""

    SIGNALS = (signal.SIGTERM, signal.SIGINT)
    BUDGET = 1

    def __init__(self, max_minutes: float | None, started: float):
        self.budget = None if max_minutes is None else 60.0 * max_minutes
        self.started = started
        self.signum = 0
        self._old: dict = {}

    def __enter__(self) -> Stopper:
        for s in self.SIGNALS:
            try:
                self._old[s] = signal.signal(s, self._handle)
            except ValueError:  # not the main thread: the signals keep their handlers
                pass
        return self

    def __exit__(self, *exc) -> None:
        for s, handler in self._old.items():
            signal.signal(s, handler)

    def _handle(self, signum: int, frame) -> None:
        if self.signum:  # the second: what it would have done without us
            signal.signal(signum, self._old.get(signum, signal.SIG_DFL))
            signal.raise_signal(signum)
            return
        self.signum = signum

    def poll(self, steps_here: int, loop_seconds: float, device) -> int:
        """The agreed stop code after a step (0: go on)."""
        code = 128 + self.signum if self.signum else 0
        if not code and self.budget is not None and steps_here > 0:
            mean = loop_seconds / steps_here
            if time.perf_counter() - self.started + mean > self.budget:
                code = self.BUDGET
        if torch.distributed.is_available() and torch.distributed.is_initialized():
            flag = torch.tensor([code], device=device, dtype=torch.int64)
            torch.distributed.all_reduce(flag, op=torch.distributed.ReduceOp.MAX)
            code = int(flag.item())
        return code

    @classmethod
    def name(cls, code: int) -> str | None:
        """What the rank summary records of a stop code: ``max_minutes``, the signal's name, or
        None (the run reached ``max_steps``)."""
        if code == cls.BUDGET:
            return "max_minutes"
        return cls.signal_of(code).name if code else None

    @staticmethod
    def signal_of(code: int) -> signal.Signals:
        return signal.Signals(code - 128)


class EMA:
    """Exponential moving average of a set of modules' weights (float32), with the usual
    warm-up of the decay, min(decay, (1 + step) / (10 + step))."""

    def __init__(self, modules: dict[str, nn.Module], decay: float):
        self.decay = decay
        self.shadow = {f"{n}.{k}": v.detach().float().clone() for n, m in modules.items()
                       for k, v in m.state_dict().items()}

    @torch.no_grad()
    def update(self, modules: dict[str, nn.Module], step: int) -> None:
        d = min(self.decay, (1 + step) / (10 + step))
        for n, m in modules.items():
            for k, v in m.state_dict().items():
                s = self.shadow[f"{n}.{k}"]
                if v.is_floating_point():
                    s.lerp_(v.detach().float(), 1 - d)
                else:
                    s.copy_(v)

    @contextlib.contextmanager
    def applied(self, modules: dict[str, nn.Module]):
        """Run with the EMA weights in the modules, then put the trained ones back."""
        saved = {n: {k: v.detach().clone() for k, v in m.state_dict().items()} for n, m in modules.items()}
        for n, m in modules.items():
            m.load_state_dict({k: self.shadow[f"{n}.{k}"] for k in saved[n]})
        try:
            yield
        finally:
            for n, m in modules.items():
                m.load_state_dict(saved[n])


def _prefixed(modules: dict[str, nn.Module]) -> dict[str, torch.Tensor]:
    return {f"{n}.{k}": v for n, m in modules.items() for k, v in m.state_dict().items()}


def weights_digest(modules: dict[str, nn.Module]) -> str:
    h = hashlib.sha256()
    for k, v in sorted(_prefixed(modules).items()):
        h.update(k.encode())
        h.update(v.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def _warmup(warmup: int):
    return lambda s: min(1.0, (s + 1) / max(1, warmup))


class CSVLog:
    """logs/train.csv; on resume the rows after the resumed step are dropped, so the file is
    the loss curve of one run however many times it was interrupted."""

    def __init__(self, path: Path, resume_step: int):
        self.path = path
        self.rows: list[dict] = []
        if path.is_file() and resume_step > 0:
            with open(path, newline="") as f:
                self.rows = [r for r in csv.DictReader(f) if int(r["step"]) <= resume_step]
        self._write()

    def _write(self) -> None:
        keys: list[str] = []
        for r in self.rows:
            keys += [k for k in r if k not in keys]
        tmp = self.path.with_suffix(".tmp")
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=keys or ["step"])
            w.writeheader()
            w.writerows(self.rows)
        os.replace(tmp, self.path)

    def append(self, row: dict) -> None:
        self.rows.append({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
        self._write()


def _tensorboard(folder: Path):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard is optional (extra 'train'); the CSV log is always written
        return None
    return SummaryWriter(str(folder))


def _to(batch: dict, device) -> dict:
    return {k: (v.to(device, non_blocking=True) if torch.is_tensor(v) else v) for k, v in batch.items()}


def _prepare_run(run: Path, cfg: TrainConfig, resume: bool) -> Path | None:
    """Create or check the run folder; return the state to resume from (or None)."""
    state = st.find_state(run) if run.is_dir() else None
    if state is not None and not resume:
        raise InputError(f"{run}: this run already has a training state; pass --resume to continue it "
                         "or choose another --out")
    if run.is_dir() and (run / RUN_JSON).is_file():
        doc = read_run(run)
        if (doc["stage"], doc["preset"]) != (cfg.stage, cfg.preset):
            raise InputError(f"{run}: it is a {doc['stage']} run of the {doc['preset']} preset, not "
                             f"{cfg.stage}/{cfg.preset}")
    return state


def _kept_depth(cfg: TrainConfig, existing: dict | None) -> TrainConfig:
    """``cfg`` resuming the run recorded in ``existing`` (its run.json): the estimator's
    depth is the run's, whether --estimator-blocks is left out or repeated; another is refused."""
    from dataclasses import replace

    if existing is None or cfg.stage != "estimator":
        return cfg
    have = (existing.get("config") or {}).get("estimator_blocks") or 0
    if cfg.estimator_blocks and cfg.estimator_blocks != (have or 1):
        raise InputError(f"{cfg.out}: this run's estimator has {have or 1} block(s) a level; it cannot go on with "
                         f"{cfg.estimator_blocks}: leave --estimator-blocks out, or start another run (--warm-start it)")
    return replace(cfg, estimator_blocks=have)


def warm_start(stage: nn.Module, src: Path, stage_name: str) -> None:
    """Start ``stage``'s trained networks from ``src``: the EMA weights of a run of the same
    stage and preset, or the networks of an exported model bundle (e.g. a MatGen trained on
    an earlier VAE, carried on over a new one)."""
    from safetensors.torch import load_file

    if (src / "bundle.json").is_file():
        from controlmat.models.bundle import load_bundle

        bundle = load_bundle(src)
        sources = {name: getattr(bundle, name, None) for name in stage.components()}
        missing = [name for name, m in sources.items() if m is None]
        if missing:
            raise InputError(f"{src}: the model has no {', '.join(missing)}; --warm-start needs one "
                             f"with what a {stage_name} run trains")
        states = {name: m.state_dict() for name, m in sources.items()}
    else:
        doc = read_run(src)
        if doc["stage"] != stage_name:
            raise InputError(f"{src}: a {doc['stage']} run; --warm-start needs a {stage_name} run")
        state = st.find_state(src)
        if state is None:
            raise InputError(f"{src}: the run has no saved state to start from")
        weights = load_file(str(state / "ema.safetensors"))
        states = {name: component_state(weights, name) for name in stage.components()}
    for name, module in stage.components().items():
        try:
            grown = getattr(module, "grown_state", None)  # a deeper estimator from a shallower one
            module.load_state_dict(grown(states[name]) if grown else states[name], strict=True)
        except RuntimeError as e:
            raise InputError(f"{src}: its {name} does not fit this run's ({str(e).splitlines()[0]})") from None


def train(cfg: TrainConfig, *, resume: bool = False, quiet: bool = False, log=print) -> Path:
    """Train one stage; returns the run folder (raises TrainingStopped after saving, when a
    signal stopped it). See the module docstring."""
    started = time.perf_counter()  # --max-minutes counts from here
    from accelerate import Accelerator
    from accelerate.utils import DistributedDataParallelKwargs
    from torch.utils.data import DataLoader
    from tqdm import tqdm

    from controlmat.data.datasets import MixedDataset, ShardDataset, parse_data_mix
    from controlmat.train.stages import STAGE_CLASSES
    from controlmat.train.validate import validate

    cfg = cfg.check()
    check_height_convention(cfg, run_dir(cfg.init) if cfg.init else None)
    run = run_dir(cfg.out)
    existing = read_run(run) if (run / RUN_JSON).is_file() else None
    cfg = resolve_diffusion(cfg, run_dir(cfg.init) if cfg.init else None, existing)
    cfg = _kept_depth(cfg, existing if resume else None)
    # resuming: the architecture the run was made with
    preset = run_preset(existing) if resume and existing is not None else get_preset(cfg.preset)
    size = cfg.size or preset.patch_pixels
    if size % 8:
        raise InputError(f"--size must be a multiple of 8, got {size}")
    if cfg.deterministic:
        torch.use_deterministic_algorithms(True)
    ddp = DistributedDataParallelKwargs(find_unused_parameters=False)
    # Without a GPU, processes started by `accelerate launch --multi_gpu` or torchrun join
    # through gloo (Accelerate's MULTI_CPU); Accelerate needs cpu=True to see them.
    no_gpu = not torch.cuda.is_available() and not torch.backends.mps.is_available()
    acc = Accelerator(mixed_precision=cfg.mixed_precision, kwargs_handlers=[ddp], cpu=no_gpu)
    rank, world, main = acc.process_index, acc.num_processes, acc.is_main_process
    resume_from = _prepare_run(run, cfg, resume)
    acc.wait_for_everyone()

    # 1. parent components (frozen) and the stage's networks
    parent: dict = {}
    init = run_dir(cfg.init) if cfg.init else None
    from_model = init is not None and is_model(init)
    if from_model:  # an exported model: its networks are the parent
        parent, _, info = model_components(init)
        if info["preset"] != cfg.preset:
            raise InputError(f"{init}: a model of the {info['preset']} preset; this run is {cfg.preset}")
    elif init is not None:
        if read_run(init)["preset"] != cfg.preset:
            raise InputError(f"{init}: a {read_run(init)['preset']} run; this one is {cfg.preset}")
        parent, _ = load_components(init)
    torch.manual_seed(cfg.seed)
    stage = STAGE_CLASSES[cfg.stage](cfg, preset, parent)
    if cfg.warm_start and resume_from is None:
        warm_start(stage, run_dir(cfg.warm_start), cfg.stage)
    if cfg.gradient_checkpointing:
        for m in stage.components().values():
            if hasattr(m, "enable_gradient_checkpointing"):
                m.enable_gradient_checkpointing()
    data_mix = parse_data_mix(cfg.data)
    data_root = data_mix[0][0]  # validation defaults to the first set's first samples
    val = val_batch(cfg.val_data or data_root, size, cfg.num_val, cfg.normalize_height)
    run_doc = existing
    if run_doc is None:
        run_doc = {"stage": cfg.stage, "preset": cfg.preset, "preset_config": preset.to_dict(),
                   "parent": None if init is None or from_model else str(init.resolve()),
                   **({"parent_model": model_record(init)} if from_model else {}),
                   "config": cfg.to_dict(), "created": time.strftime("%Y-%m-%d %H:%M:%S"),
                   **({"diffusion": {"schedule": cfg.schedule, "prediction": cfg.prediction}} if cfg.schedule else {}),
                   "data_info": _data_info(data_root) if len(data_mix) == 1 else
                   [{**_data_info(root), "share": round(w, 6)} for root, w in data_mix],
                   "val_data": cfg.val_data or f"{data_root} (first samples)"}
        if cfg.stage == "matgen":  # from a model: its latent scale and means, as its networks know them
            scale = float(parent["vae"].config.scaling_factor) if from_model else _scaling_factor(stage.vae, val["material"])
            run_doc["vae_scaling_factor"] = scale
            keep = from_model and not cfg.measure_latent_mean
            run_doc["latent_mean"] = (inherited_latent_mean(init) if keep else None) or latent_mean(
                stage.vae, val_batch(cfg.val_data or data_root, size, 64, cfg.normalize_height)["material"], scale)
    run_doc.setdefault("preset_config", preset.to_dict())  # runs made before it was recorded
    if cfg.stage == "matgen":
        stage.vae.register_to_config(scaling_factor=run_doc["vae_scaling_factor"])
    # the validation samples start around the latents' channel means, as the pipeline does
    stage.latent_mean = run_doc.get("latent_mean") or inherited_latent_mean(init)
    if cfg.level_swap > 0 and not stage.latent_mean:
        raise InputError(f"level_swap needs the latents' channel means, and {init} records none: "
                         "start from a matgen run or a model made since they are recorded")
    if main:
        run.mkdir(parents=True, exist_ok=True)
        for sub in ("logs", "val"):
            (run / sub).mkdir(exist_ok=True)
        st.clean_partial(run)
        (run / RUN_JSON).write_text(json.dumps(run_doc, indent=2) + "\n")
    acc.wait_for_everyone()

    # 2. optimizers, schedules, EMA, RNG; the saved state when resuming
    groups = stage.param_groups()
    opts = {n: torch.optim.AdamW(p, lr=cfg.learning_rate, weight_decay=cfg.weight_decay, betas=(0.9, 0.999))
            for n, p in groups.items()}
    scheds = {n: torch.optim.lr_scheduler.LambdaLR(o, _warmup(cfg.warmup)) for n, o in opts.items()}
    clipped = [p for grp in opts["main"].param_groups for p in grp["params"]]
    trainables = {**stage.components(), **({"disc": stage.disc} if getattr(stage, "disc", None) is not None else {})}
    g = torch.Generator().manual_seed(cfg.seed * 1_000 + rank)
    step, position, wall, last_logs = 0, 0, 0.0, {}
    ema = EMA(stage.components(), cfg.ema_decay)
    if resume_from is not None:
        from safetensors.torch import load_file

        doc = json.loads((resume_from / st.TRAINER_JSON).read_text())
        weights = load_file(str(resume_from / "model.safetensors"))
        for n, m in trainables.items():
            m.load_state_dict({k[len(n) + 1:]: v for k, v in weights.items() if k.startswith(n + ".")})
        ema.shadow = {k: v.float() for k, v in load_file(str(resume_from / "ema.safetensors")).items()}
        for n, o in opts.items():
            st.optimizer_from_files(o, resume_from, n)
            scheds[n].load_state_dict(doc["schedulers"][n])
        st.rng_from_files(resume_from, rank, g)
        step, position, wall, last_logs = doc["step"], doc["position"], doc["wall_time"], doc.get("last_logs", {})
        if main and not quiet:
            log(f"resuming {run} at step {step}")
    model = acc.prepare(stage)
    prepared = {n: acc.prepare(o) for n, o in opts.items()}
    inner = acc.unwrap_model(model)
    device = acc.device

    # 3. data: this rank's shards, skipping what the resumed run had consumed
    def shards(root: str, start_batches=None) -> ShardDataset:
        return ShardDataset(root, size=size, shuffle_buffer=cfg.shuffle_buffer, seed=cfg.seed, loop=True,
                            start_batches=start_batches, hue=cfg.hue_aug, zoom=cfg.zoom_aug,
                            normalize_height=cfg.normalize_height, relief_swap=cfg.relief_swap,
                            relief_flip=cfg.relief_flip, relief_flatten=cfg.relief_flatten,
                            level_redraw=cfg.level_redraw, albedo_invert=cfg.albedo_invert)

    consumed = (position // cfg.batch_size, cfg.batch_size)
    if len(data_mix) == 1:
        ds = shards(data_root, consumed)
        parts = [ds]
    else:
        parts = [shards(root) for root, _ in data_mix]
        ds = MixedDataset(list(zip(parts, (w for _, w in data_mix), strict=True)), seed=cfg.seed, start_batches=consumed)
    missing = sorted({p.missing_envmaps for p in parts if p.missing_envmaps})
    if missing and main and not quiet:
        log(f"the augmented samples photographed anew: the shards' environment maps ({', '.join(missing)}) are not "
            "there; their new photos use procedural skies only")
    loader = DataLoader(ds, batch_size=cfg.batch_size, num_workers=cfg.num_workers, drop_last=True)
    batches = iter(loader)
    csv_log = CSVLog(run / "logs" / "train.csv", step) if main else None
    tb = _tensorboard(run / "logs") if main else None
    keys_seen: list[str] = []
    fault = int(os.environ.get(FAULT_ENV, "0") or 0)
    if os.environ.get(FAULT_RANK_ENV, str(rank)) != str(rank):
        fault = 0
    fault_signal = getattr(signal, "SIG" + os.environ.get(FAULT_SIGNAL_ENV, "KILL").upper())
    saved_at = step

    def save() -> None:
        nonlocal saved_at
        saved_at = step
        tmp = st.begin_save(run, str(step)) if main else run / f".{st.STATE}.tmp-{step}"
        acc.wait_for_everyone()
        st.rng_to_files(tmp, rank, g)
        if main:
            st.tensors_to_file(_prefixed(trainables), tmp / "model.safetensors")
            st.tensors_to_file(ema.shadow, tmp / "ema.safetensors")
            for n, o in opts.items():
                st.optimizer_to_files(o, tmp, n)
        acc.wait_for_everyone()
        if main:
            doc = {"step": step, "position": position, "wall_time": wall, "world_size": world,
                   "schedulers": {n: s.state_dict() for n, s in scheds.items()}, "last_logs": last_logs,
                   "saved": time.strftime("%Y-%m-%d %H:%M:%S")}
            (tmp / st.TRAINER_JSON).write_text(json.dumps(doc, indent=2))
            st.commit_save(run, tmp)
        acc.wait_for_everyone()

    bar = tqdm(total=cfg.max_steps, initial=step, disable=quiet or not main, desc=f"train {cfg.stage}",
               dynamic_ncols=True)
    stopper = Stopper(cfg.max_minutes, started)
    stop, first_step, loop_start = 0, step, time.perf_counter()
    with stopper:
        while step < cfg.max_steps:
            t0 = time.perf_counter()
            model.train()
            logs: dict = {}
            total = 0.0
            for micro in range(cfg.grad_accum):
                batch = _to(next(batches), device)
                if len(keys_seen) < MAX_KEYS:
                    keys_seen += list(batch.get("key", []))
                sync = contextlib.nullcontext() if micro == cfg.grad_accum - 1 else acc.no_sync(model)
                with sync, acc.autocast():
                    loss, parts = model(batch, g, step, "main")
                    acc.backward(loss / cfg.grad_accum)
                total += float(loss.detach()) / cfg.grad_accum
                for k, v in parts.items():
                    logs[k] = logs.get(k, 0.0) + v / cfg.grad_accum
                position += cfg.batch_size
            if cfg.grad_clip > 0:
                acc.clip_grad_norm_(clipped, cfg.grad_clip)
            prepared["main"].step()
            scheds["main"].step()
            prepared["main"].zero_grad(set_to_none=True)
            if "disc" in prepared:
                prepared["disc"].zero_grad(set_to_none=True)
                if inner.gan_on(step):
                    with acc.autocast():
                        d_loss, d_parts = model(batch, g, step, "disc")
                        acc.backward(d_loss)
                    prepared["disc"].step()
                    prepared["disc"].zero_grad(set_to_none=True)
                    scheds["disc"].step()
                    logs.update(d_parts)
            step += 1
            ema.update(inner.components(), step)
            wall += time.perf_counter() - t0
            last_logs = {"loss": round(total, 6), **{k: round(v, 6) for k, v in logs.items()}}
            bar.update(1)
            bar.set_postfix(loss=f"{total:.4f}")
            if main and (step % cfg.log_every == 0 or step == cfg.max_steps):
                row = {"step": step, "wall_time": round(wall, 2), "lr": scheds["main"].get_last_lr()[0], **last_logs}
                csv_log.append(row)
                if tb is not None:
                    for k, v in row.items():
                        if k != "step":
                            tb.add_scalar(f"train/{k}", float(v), step)
            if step % cfg.val_every == 0 or step == cfg.max_steps:
                if main:
                    model.eval()
                    with ema.applied(inner.components()), torch.no_grad():
                        metrics = validate(inner, _to(val, device), run / "val" / f"step-{step:07d}.png", cfg)
                    csv_log.append({"step": step, **{f"val_{k}": v for k, v in metrics.items()}})
                    if tb is not None:
                        for k, v in metrics.items():
                            tb.add_scalar(f"val/{k}", v, step)
                acc.wait_for_everyone()
            if step % cfg.save_every == 0 or step == cfg.max_steps:
                save()
            if fault and step == fault:
                os.kill(os.getpid(), fault_signal)
            stop = stopper.poll(step - first_step, time.perf_counter() - loop_start, device)
            if stop:
                if saved_at != step:
                    save()
                break
    bar.close()
    summary = {"rank": rank, "world_size": world, "step": step, "weights_sha256": weights_digest(trainables),
               "keys": keys_seen, "stopped": Stopper.name(stop)}
    (run / "logs" / f"rank-{rank}.json").write_text(json.dumps(summary, indent=1))
    if tb is not None:
        tb.close()
    acc.wait_for_everyone()
    acc.end_training()
    if stop == Stopper.BUDGET:
        if main and not quiet:
            log(f"{run}: stopped at step {step} of {cfg.max_steps}, the last that fits {cfg.max_minutes:g} "
                "minutes; the state is saved, continue with --resume")
    elif stop:
        raise TrainingStopped(Stopper.signal_of(stop), step, run)
    return run


def _data_info(root: str) -> dict:
    p = Path(root) / "dataset.json"
    info = {"path": str(Path(root).resolve()), "shards": len(list(Path(root).glob("shard-*.tar")))}
    if p.is_file():
        doc = json.loads(p.read_text())
        info.update({k: doc.get(k) for k in ("count", "size", "seed", "per_shard", "categories")})
        if doc.get("source") == "real":  # views of real materials (`dataset real`)
            info.update({k: doc.get(k) for k in ("source", "split", "balance", "materials")})
        else:
            from controlmat.data.procedural.mixes import recorded_mix

            info["mix"] = recorded_mix(doc)
    return info


def _scaling_factor(vae, materials: torch.Tensor) -> float:
    """1 / std of the VAE's latents (latent diffusion's scale factor), on the validation set."""
    z = vae.encode(materials).latent_dist.mean
    return float(1.0 / z.float().std().clamp_min(1e-6))
