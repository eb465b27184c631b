"""Training states, saved atomically and without pickles.

A state folder holds the trainable weights, their EMA, every optimizer (tensors in
safetensors, hyper-parameters in JSON), the learning-rate schedulers, the step, the data
position and the RNG states of every rank (torch, the trainer's generator, Python,
NumPy). It is written under a temporary name and renamed into place, so a run killed at
any moment (SIGKILL included) leaves the previous complete state.
"""

from __future__ import annotations

import json
import random
import shutil
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from controlmat.errors import InputError

STATE = "state"
TRAINER_JSON = "trainer.json"


def tensors_to_file(tensors: dict[str, torch.Tensor], path: Path) -> None:
    save_file({k: v.detach().contiguous().cpu() for k, v in tensors.items()}, str(path))


def optimizer_to_files(opt: torch.optim.Optimizer, folder: Path, name: str) -> None:
    sd = opt.state_dict()
    tensors, scalars = {}, {}
    for idx, st in sd["state"].items():
        for key, value in st.items():
            if torch.is_tensor(value):
                tensors[f"{idx}.{key}"] = value
            else:
                scalars[f"{idx}.{key}"] = value
    tensors_to_file(tensors, folder / f"optim-{name}.safetensors")
    (folder / f"optim-{name}.json").write_text(json.dumps({"param_groups": sd["param_groups"], "scalars": scalars}))


def optimizer_from_files(opt: torch.optim.Optimizer, folder: Path, name: str) -> None:
    tensors = load_file(str(folder / f"optim-{name}.safetensors"))
    doc = json.loads((folder / f"optim-{name}.json").read_text())
    state: dict[int, dict] = {}
    for key, value in tensors.items():
        idx, k = key.split(".", 1)
        state.setdefault(int(idx), {})[k] = value
    for key, value in doc["scalars"].items():
        idx, k = key.split(".", 1)
        state.setdefault(int(idx), {})[k] = value
    groups = doc["param_groups"]
    for g in groups:
        if "betas" in g:
            g["betas"] = tuple(g["betas"])
    opt.load_state_dict({"state": state, "param_groups": groups})


def rng_to_files(folder: Path, rank: int, generator: torch.Generator) -> None:
    tensors = {"torch": torch.get_rng_state(), "trainer": generator.get_state()}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        tensors["cuda"] = torch.cuda.get_rng_state()
    tensors_to_file(tensors, folder / f"rng-{rank}.safetensors")
    py = random.getstate()
    np_state = np.random.get_state()
    doc = {"python": [py[0], list(py[1]), py[2]],
           "numpy": [np_state[0], np_state[1].tolist(), *[float(x) if isinstance(x, float) else int(x) for x in np_state[2:]]]}
    (folder / f"rng-{rank}.json").write_text(json.dumps(doc))


def rng_from_files(folder: Path, rank: int, generator: torch.Generator) -> None:
    path = folder / f"rng-{rank}.safetensors"
    if not path.is_file():
        raise InputError(f"{folder}: no RNG state for rank {rank} (resuming with a different number "
                         "of processes than the run was started with is not supported)")
    tensors = load_file(str(path))
    torch.set_rng_state(tensors["torch"])
    generator.set_state(tensors["trainer"])
    if "cuda" in tensors and torch.cuda.is_available():
        torch.cuda.set_rng_state(tensors["cuda"])
    doc = json.loads((folder / f"rng-{rank}.json").read_text())
    py = doc["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    n = doc["numpy"]
    np.random.set_state((n[0], np.array(n[1], dtype=np.uint32), *n[2:]))


def find_state(run: Path) -> Path | None:
    """The run's latest complete state (after a crash between the two renames of a save, the
    previous one, kept as .state.old)."""
    for name in (STATE, f".{STATE}.old"):
        p = run / name
        if (p / TRAINER_JSON).is_file():
            return p
    return None


def begin_save(run: Path, tag: str) -> Path:
    tmp = run / f".{STATE}.tmp-{tag}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    return tmp


def commit_save(run: Path, tmp: Path) -> Path:
    """Move a finished temporary state into place (the trainer.json inside is written last)."""
    final, old = run / STATE, run / f".{STATE}.old"
    if old.exists():
        shutil.rmtree(old)
    if final.exists():
        final.rename(old)
    tmp.rename(final)
    if old.exists():
        shutil.rmtree(old)
    return final


def clean_partial(run: Path) -> None:
    """Remove temporary states left by a killed run."""
    for p in run.glob(f".{STATE}.tmp-*"):
        shutil.rmtree(p, ignore_errors=True)
