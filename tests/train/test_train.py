"""Training: the stages run and chain into a bundle, a run stopped by SIGKILL, SIGTERM,
Ctrl-C or its time budget resumes on the same loss curve with the same weights, two gloo
processes stay in sync on different samples and stop together,
and the pieces (masks, degradation, EMA, optimizer states, data skipping) do what they say."""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import io
import json
import math
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path
from typing import NamedTuple

import pytest
import torch

from controlmat.cli import main
from controlmat.data.datasets import ShardDataset
from controlmat.data.shards import synth

PY = sys.executable
TINY = ["--preset", "tiny", "--batch-size", "2", "--log-every", "1", "--quiet"]


@pytest.fixture(scope="module")
def shards(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("data") / "shards"
    synth(d, count=8, size=64, seed=0, per_shard=2)
    return d


def cli(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    """``python -m controlmat.cli ARGS`` in a process of its own: for what needs one (a
    SIGKILL, a launcher, a bit-for-bit comparison of separate runs)."""
    e = {**os.environ, "OMP_NUM_THREADS": "1", **(env or {})}
    return subprocess.run([PY, "-m", "controlmat.cli", *args], capture_output=True, text=True, env=e, timeout=600)


class Ran(NamedTuple):
    returncode: int
    stderr: str


def run(*args: str) -> Ran:
    """``controlmat ARGS`` in this process, its exit code and what it wrote to stderr. A run
    in a process of its own pays about 7 s of imports and, where it validates, 5 s of the
    renderer's prefiltering before its first step; here both are paid once."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(list(args))
    return Ran(code, err.getvalue())


def losses(run: Path) -> list[tuple[int, str]]:
    with open(run / "logs" / "train.csv", newline="") as f:
        return [(int(r["step"]), r["loss"]) for r in csv.DictReader(f) if r.get("loss")]


def digest(run: Path, rank: int = 0) -> str:
    return json.loads((run / "logs" / f"rank-{rank}.json").read_text())["weights_sha256"]


@pytest.fixture(scope="module")
def chain(shards, tmp_path_factory) -> dict[str, Path]:
    """vae -> matgen -> controlnet, matgen -> prior, each for a few steps."""
    root = tmp_path_factory.mktemp("runs")
    runs = {}
    parent = None
    for stage, init in (("vae", None), ("matgen", "vae"), ("controlnet", "matgen"), ("prior", "matgen")):
        out = root / stage
        args = ["train", stage, "--data", str(shards), "--out", str(out), "--max-steps", "3",
                "--save-every", "3", "--val-every", "3", *TINY]
        if init:
            args += ["--init", str(runs[init])]
        r = run(*args)
        assert r.returncode == 0, r.stderr
        runs[stage] = out
        parent = out
    del parent
    return runs


def test_every_stage_writes_state_logs_and_validation(chain):
    for stage, run in chain.items():
        assert (run / "state" / "trainer.json").is_file(), stage
        assert json.loads((run / "state" / "trainer.json").read_text())["step"] == 3
        assert [s for s, _ in losses(run)] == [1, 2, 3], stage
        if stage != "prior":
            assert (run / "val" / "step-0000003.png").is_file(), stage
    doc = json.loads((chain["matgen"] / "run.json").read_text())
    assert doc["parent"] == str(chain["vae"].resolve())
    assert doc["vae_scaling_factor"] > 0
    # no pickles anywhere in a training state
    for run in chain.values():
        names = {p.suffix for p in (run / "state").iterdir()}
        assert names <= {".safetensors", ".json"}, names


def test_export_model_gives_a_bundle_that_captures(chain, tmp_path):
    from controlmat.models.bundle import load_bundle, verify_bundle
    from controlmat.pipeline import SamplingOptions, capture

    dst = tmp_path / "model"
    assert main(["export-model", str(chain["controlnet"]), str(chain["prior"]), "-o", str(dst), "--quiet"]) == 0
    doc = verify_bundle(dst)
    assert doc["dtype"] == "float16"
    assert set(doc["components"]) == {"vae", "unet", "controlnet", "encoder", "prior"}
    assert doc["training"]["steps"] == {"vae": 3, "matgen": 3, "controlnet": 3, "prior": 3}
    card = (dst / "README.md").read_text()
    assert "rendering loss" in card and "matgen" in card
    b = load_bundle(dst)
    # the exported VAE carries the scale measured by the matgen run
    matgen_doc = json.loads((chain["matgen"] / "run.json").read_text())
    assert b.vae.config.scaling_factor == pytest.approx(matgen_doc["vae_scaling_factor"])
    # and the latents' channel means it measured, where sampling starts (pipeline.initial_latent)
    assert len(matgen_doc["latent_mean"]) == 14
    assert doc["sampling"]["latent_mean"] == pytest.approx(matgen_doc["latent_mean"])
    out = capture(torch.rand(3, 64, 64), b, SamplingOptions(size=(64, 64), steps=2, seed=0))
    assert out[0].maps.shape == (64, 64)
    # the exported weights are the runs' EMA weights
    from safetensors.torch import load_file

    ema = load_file(str(chain["controlnet"] / "state" / "ema.safetensors"))
    k = next(k for k in ema if k.startswith("controlnet.") and ema[k].dim() > 1)
    got = b.controlnet.state_dict()[k[len("controlnet."):]]
    assert torch.allclose(got.float(), ema[k].half().float())


def test_runs_record_their_architecture_and_are_rebuilt_from_it(chain, tmp_path):
    """A preset changed in the code later must not silently change what an old run loads as."""
    from controlmat.models.presets import Preset, get_preset
    from controlmat.train.runs import load_components

    doc = json.loads((chain["vae"] / "run.json").read_text())
    assert Preset.from_dict(doc["preset_config"]) == get_preset("tiny")
    assert load_components(chain["vae"])[0]["vae"].config.norm_num_groups == get_preset("tiny").vae.norm_num_groups
    other = tmp_path / "vae"
    shutil.copytree(chain["vae"], other)
    doc["preset_config"]["vae"]["norm_num_groups"] = 2
    (other / "run.json").write_text(json.dumps(doc))
    assert load_components(other)[0]["vae"].config.norm_num_groups == 2


RESUMABLE = ["train", "vae", "--max-steps", "6", "--save-every", "2", "--val-every", "100", "--gan-start", "3",
             "--deterministic", *TINY]


@pytest.fixture(scope="module")
def reference(shards, tmp_path_factory) -> Path:
    """An uninterrupted deterministic VAE run of six steps, the GAN on from step 3."""
    ref = tmp_path_factory.mktemp("ref") / "ref"
    r = cli(*RESUMABLE, "--data", str(shards), "--out", str(ref))
    assert r.returncode == 0, r.stderr
    return ref


@pytest.mark.parametrize("sig, code, saved", [("KILL", -signal.SIGKILL, 2), ("TERM", 128 + signal.SIGTERM, 3),
                                              ("INT", 128 + signal.SIGINT, 3)])
def test_a_run_stopped_at_step_3_resumes_on_the_same_loss_curve(shards, reference, tmp_path, sig, code, saved):
    """SIGKILL loses the steps since the last save (every 2); SIGTERM and Ctrl-C finish the
    step in progress, save it and exit with the shell's code for the signal."""
    common = [*RESUMABLE, "--data", str(shards)]
    cut = tmp_path / "cut"
    stopped = cli(*common, "--out", str(cut), env={"CONTROLMAT_FAULT_AT_STEP": "3", "CONTROLMAT_FAULT_SIGNAL": sig})
    assert stopped.returncode == code, stopped.stderr
    assert json.loads((cut / "state" / "trainer.json").read_text())["step"] == saved
    if sig == "KILL":  # without --resume the run refuses to start over the state
        again = cli(*common, "--out", str(cut))
        assert again.returncode == 2 and "--resume" in again.stderr
    else:
        assert f"stopped by SIG{sig} at step 3" in stopped.stderr and "--resume" in stopped.stderr
        assert "Traceback" not in stopped.stderr
        assert json.loads((cut / "logs" / "rank-0.json").read_text())["stopped"] == f"SIG{sig}"
    resumed = cli(*common, "--out", str(cut), "--resume")
    assert resumed.returncode == 0, resumed.stderr
    assert losses(cut) == losses(reference)  # steps 1-6, each logged once (a killed run's rows dropped)
    assert [s for s, _ in losses(cut)] == [1, 2, 3, 4, 5, 6]
    assert digest(cut) == digest(reference)


def test_a_time_budget_stops_at_a_step_saves_and_resumes_on_the_same_curve(shards, reference, tmp_path):
    common = [*RESUMABLE, "--data", str(shards)]
    cut = tmp_path / "cut"
    short = cli(*common, "--out", str(cut), "--max-minutes", "0.0001")  # shorter than any step: one step
    assert short.returncode == 0, short.stderr
    assert json.loads((cut / "state" / "trainer.json").read_text())["step"] == 1
    assert json.loads((cut / "logs" / "rank-0.json").read_text())["stopped"] == "max_minutes"
    resumed = cli(*common, "--out", str(cut), "--resume", "--max-minutes", "60")  # ample: runs to the end
    assert resumed.returncode == 0, resumed.stderr
    assert json.loads((cut / "logs" / "rank-0.json").read_text())["stopped"] is None
    assert losses(cut) == losses(reference)
    assert digest(cut) == digest(reference)


def launch_two(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    """``accelerate launch`` of two gloo processes running ``controlmat ARGS``."""
    accelerate = shutil.which("accelerate", path=str(Path(PY).parent))
    if accelerate is None:
        pytest.skip("the accelerate launcher is not installed")
    e = {**os.environ, "OMP_NUM_THREADS": "1", **(env or {})}
    return subprocess.run([accelerate, "launch", "--multi_gpu", "--num_processes", "2", "--num_machines", "1",
                           "--mixed_precision", "no", "--dynamo_backend", "no", "-m", "controlmat.cli", *args],
                          capture_output=True, text=True, env=e, timeout=600)


def test_two_gloo_processes_keep_identical_weights_and_read_different_samples(shards, tmp_path):
    out = tmp_path / "dist"
    r = launch_two("train", "matgen", "--data", str(shards), "--out", str(out), "--max-steps", "2", "--save-every", "2",
                   "--val-every", "100", "--init", str(_vae_run(shards, tmp_path)), *TINY)
    assert r.returncode == 0, r.stderr[-3000:]
    a, b = (json.loads((out / "logs" / f"rank-{i}.json").read_text()) for i in (0, 1))
    assert a["world_size"] == b["world_size"] == 2
    assert a["weights_sha256"] == b["weights_sha256"]
    assert len(a["keys"]) == len(b["keys"]) == 4  # 2 steps x batch 2, one pass over each rank's shards
    assert not set(a["keys"]) & set(b["keys"])
    assert {(out / "state" / f"rng-{i}.safetensors").is_file() for i in (0, 1)} == {True}


def test_a_sigterm_to_one_of_two_processes_stops_both_at_the_same_step(shards, tmp_path):
    """The ranks agree after each step: one that stopped alone would leave the other waiting
    in its next gradient all-reduce."""
    out = tmp_path / "dist"
    r = launch_two("train", "vae", "--data", str(shards), "--out", str(out), "--max-steps", "4", "--save-every", "4",
                   "--val-every", "100", *TINY,
                   env={"CONTROLMAT_FAULT_AT_STEP": "1", "CONTROLMAT_FAULT_SIGNAL": "TERM", "CONTROLMAT_FAULT_RANK": "1"})
    assert r.returncode != 0  # the launcher reports its processes' exit 143
    a, b = (json.loads((out / "logs" / f"rank-{i}.json").read_text()) for i in (0, 1))
    assert a["step"] == b["step"] == 1 and a["stopped"] == b["stopped"] == "SIGTERM"
    assert a["weights_sha256"] == b["weights_sha256"]
    assert json.loads((out / "state" / "trainer.json").read_text())["step"] == 1


def _vae_run(shards: Path, tmp_path: Path) -> Path:
    out = tmp_path / "vae1"
    r = run("train", "vae", "--data", str(shards), "--out", str(out), "--max-steps", "1", "--save-every", "1",
            "--val-every", "100", *TINY)
    assert r.returncode == 0, r.stderr
    return out


def test_bad_training_inputs_are_clear_errors(shards, tmp_path, capsys):
    assert main(["train", "matgen", "--data", str(shards), "--out", str(tmp_path / "x"), "--preset", "tiny"]) == 2
    assert "--init" in capsys.readouterr().err
    assert main(["train", "vae", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "y")]) == 2
    assert "no such data folder" in capsys.readouterr().err
    bad = tmp_path / "c.toml"
    bad.write_text("learning_rat = 3\n")
    assert main(["train", "vae", "--data", str(shards), "--out", str(tmp_path / "z"), "--config", str(bad)]) == 2
    assert "learning_rat" in capsys.readouterr().err
    assert main(["train", "vae", "--data", str(shards), "--out", str(tmp_path / "w"), "--max-minutes", "0"]) == 2
    assert "--max-minutes must be positive" in capsys.readouterr().err
    assert not (tmp_path / "w").exists()
    assert main(["export-model", str(tmp_path / "nothing"), "-o", str(tmp_path / "m")]) == 2
    assert not (tmp_path / "m").exists()


# --------------------------------------------------------------------------- pieces
def test_random_masks_cover_at_most_mask_max():
    from controlmat.train.stages import random_masks

    g = torch.Generator().manual_seed(0)
    m = random_masks(64, 32, 32, g, p_mask=1.0, mask_max=0.4)
    cover = m.mean(dim=(1, 2, 3))
    assert cover.max() <= 0.4 + 0.15  # the last rectangle can overshoot a little
    assert (cover > 0).all() and cover.std() > 0.05
    assert set(m.unique().tolist()) <= {0.0, 1.0}
    assert random_masks(8, 16, 16, g, p_mask=0.0, mask_max=0.4).sum() == 0


def test_border_masks_take_their_share_width_and_roll():
    from controlmat.errors import InputError
    from controlmat.train.config import TrainConfig
    from controlmat.train.stages import random_masks

    g = torch.Generator().manual_seed(0)
    m = random_masks(64, 64, 64, g, p_mask=1.0, mask_max=0.4, p_border=1.0, border_max=0.25)
    # every mask a band: its rows and columns are whole lines, at most a quarter of each side
    widths = []
    for x in m[:, 0]:
        rows, cols = x.all(dim=1), x.all(dim=0)
        assert torch.equal(x.bool(), rows[:, None] | cols[None, :])
        widths.append(int(rows.sum()) // 2)
    assert max(widths) <= 16 and max(widths) > 10 and min(widths) >= 1
    rolled = random_masks(16, 64, 64, g, p_mask=1.0, mask_max=0.4, p_border=1.0, border_max=0.25, border_roll=True)
    off_edge = [not (x[0, 0] and x[-1, -1]) for x in rolled[:, 0]]
    assert any(off_edge)  # the cross of strips lands anywhere, not only on the edges
    for x in rolled[:, 0]:  # still a band's whole lines, as many rows as columns
        rows, cols = x.all(dim=1), x.all(dim=0)
        assert torch.equal(x.bool(), rows[:, None] | cols[None, :]) and rows.sum() == cols.sum()
    assert random_masks(8, 32, 32, g, p_mask=1.0, mask_max=0.4, p_border=0.0).bool().any()
    with pytest.raises(InputError, match="border_max"):
        TrainConfig(stage="controlnet", data="d", out="o", init="x", border_max=0.6).check()


def test_degrade_keeps_shape_and_range():
    from controlmat.train.stages import degrade

    g = torch.Generator().manual_seed(0)
    x = torch.rand(4, 3, 32, 32)
    y = degrade(x, g, 1.0)
    assert y.shape == x.shape and y.min() >= 0 and y.max() <= 1
    assert not torch.equal(x, y)
    assert torch.equal(degrade(x, g, 0.0), x)


def test_ema_applied_restores_the_trained_weights():
    from controlmat.train.loop import EMA

    m = torch.nn.Linear(3, 2)
    ema = EMA({"m": m}, decay=0.9)
    before = {k: v.clone() for k, v in m.state_dict().items()}
    with torch.no_grad():
        m.weight.add_(1.0)
    ema.update({"m": m}, step=100)
    trained = m.weight.clone()
    with ema.applied({"m": m}):
        assert torch.allclose(m.weight, before["weight"] + 0.1)
    assert torch.equal(m.weight, trained)


def test_optimizer_state_round_trips_without_pickle(tmp_path):
    from controlmat.train.state import optimizer_from_files, optimizer_to_files

    torch.manual_seed(0)
    m = torch.nn.Linear(4, 4)
    opt = torch.optim.AdamW(m.parameters(), lr=1e-3)
    for _ in range(3):
        m(torch.randn(2, 4)).sum().backward()
        opt.step()
    optimizer_to_files(opt, tmp_path, "main")
    opt2 = torch.optim.AdamW(m.parameters(), lr=5.0)
    optimizer_from_files(opt2, tmp_path, "main")
    a, b = opt.state_dict(), opt2.state_dict()
    assert a["param_groups"] == b["param_groups"]
    for i in a["state"]:
        for k in a["state"][i]:
            assert torch.equal(a["state"][i][k], b["state"][i][k])


def test_shard_stream_skips_exactly(shards):
    it = iter(ShardDataset(shards, size=32, shuffle_buffer=3, seed=1, loop=True))
    full = [next(it) for _ in range(12)]
    it5 = iter(ShardDataset(shards, size=32, shuffle_buffer=3, seed=1, loop=True, start=5))
    rest = [next(it5) for _ in range(7)]
    for a, b in zip(full[5:], rest, strict=True):
        assert a["key"] == b["key"]
        assert torch.equal(a["material"], b["material"]) and torch.equal(a["photo"], b["photo"])


def test_decoder_fine_tuning_keeps_the_latent_space_and_exports_with_the_model(chain, shards, tmp_path):
    from safetensors.torch import load_file

    from controlmat.models.bundle import load_bundle

    out = tmp_path / "vae-dec"
    r = run("train", "vae", "--data", str(shards), "--out", str(out), "--init", str(chain["vae"]), "--decoder-only",
            "--max-steps", "2", "--save-every", "2", "--val-every", "2", "--lr", "1e-2", *TINY)
    assert r.returncode == 0, r.stderr
    old = load_file(str(chain["vae"] / "state" / "ema.safetensors"))  # --init starts from the EMA weights
    new = load_file(str(out / "state" / "model.safetensors"))
    enc = [k for k in old if k.startswith(("vae.encoder.", "vae.quant_conv."))]
    dec = [k for k in old if k.startswith(("vae.decoder.", "vae.post_quant_conv."))]
    assert enc and dec
    assert all(torch.equal(old[k], new[k]) for k in enc)  # the latent space is untouched
    assert not all(torch.equal(old[k], new[k]) for k in dec)
    dst = tmp_path / "model"
    r = run("export-model", str(chain["controlnet"]), "--vae", str(out), "-o", str(dst), "--quiet")
    assert r.returncode == 0, r.stderr
    b = load_bundle(dst)
    assert b.vae.config.scaling_factor == pytest.approx(
        json.loads((chain["matgen"] / "run.json").read_text())["vae_scaling_factor"])
    ref = {k[len("vae."):]: v for k, v in load_file(str(out / "state" / "ema.safetensors")).items()
           if k.startswith("vae.decoder.")}
    got = b.vae.decoder.state_dict()
    assert all(torch.equal(got[k[len("decoder."):]].float(), v.half().float()) for k, v in ref.items())
    # a full (encoder too) VAE run is refused: it would not fit MatGen's latents
    r = run("export-model", str(chain["controlnet"]), "--vae", str(chain["vae"]), "-o", str(tmp_path / "bad"))
    assert r.returncode == 2 and "decoder fine-tuning" in r.stderr
    assert not (tmp_path / "bad").exists()
    # decoder-only needs a vae run to start from
    r = run("train", "vae", "--data", str(shards), "--out", str(tmp_path / "x"), "--decoder-only", *TINY)
    assert r.returncode == 2 and "--init" in r.stderr


def test_warm_start_begins_from_the_given_runs_weights(chain, shards, tmp_path):
    from safetensors.torch import load_file

    out = tmp_path / "mg-warm"
    r = run("train", "matgen", "--data", str(shards), "--out", str(out), "--init", str(chain["vae"]),
            "--warm-start", str(chain["matgen"]), "--lr", "0", "--max-steps", "1", "--save-every", "1",
            "--val-every", "100", *TINY)
    assert r.returncode == 0, r.stderr
    src = load_file(str(chain["matgen"] / "state" / "ema.safetensors"))
    got = load_file(str(out / "state" / "model.safetensors"))
    assert src.keys() == got.keys()
    assert all(torch.equal(src[k], got[k]) for k in src)  # lr 0: still the warm start's weights
    # a run of another stage is refused before anything is written
    bad = tmp_path / "mg-bad"
    r = run("train", "matgen", "--data", str(shards), "--out", str(bad), "--init", str(chain["vae"]),
            "--warm-start", str(chain["vae"]), *TINY)
    assert r.returncode == 2 and "--warm-start needs a matgen run" in r.stderr
    assert not bad.exists()
    r = run("train", "vae", "--data", str(shards), "--out", str(bad), "--hue-aug", "1.5", *TINY)
    assert r.returncode == 2 and "hue_aug" in r.stderr


def test_hue_turn_keeps_greys_and_inverts():
    from controlmat.data.augment import rotate_hue

    g = torch.Generator().manual_seed(0)
    x = 0.25 + 0.5 * torch.rand(3, 8, 8, generator=g)  # well inside [0, 1]: no clamping
    assert torch.allclose(rotate_hue(rotate_hue(x, 0.9), -0.9), x, atol=1e-6)
    assert torch.allclose(rotate_hue(x, 0.9).sum(0), x.sum(0), atol=1e-5)  # the grey axis is kept
    grey = torch.full((3, 4, 4), 0.3)
    assert torch.allclose(rotate_hue(grey, 2.0), grey, atol=1e-6)
    red = torch.tensor([0.8, 0.2, 0.2]).view(3, 1, 1)
    assert torch.allclose(rotate_hue(red, 2 * torch.pi / 3), torch.tensor([0.2, 0.8, 0.2]).view(3, 1, 1), atol=1e-5)


def _decoded_by_key(shards: Path) -> dict:
    from controlmat.data.shards import decode_sample, iter_shard

    out = {}
    for path in sorted(shards.glob("shard-*.tar")):
        for files in iter_shard(path):
            m, _, meta = decode_sample(files)
            out[meta["key"]] = m
    return out


def _looping_stream(shards: Path, n: int, **kw) -> list[dict]:
    """The first ``n`` items of a looping stream of the module's shards (seed 1, buffer 3)."""
    import itertools

    return list(itertools.islice(ShardDataset(shards, shuffle_buffer=3, seed=1, loop=True, **kw), n))


def test_relief_swap_puts_the_relief_under_the_previous_samples_colours(shards):
    """--relief-swap 1: each sample after the first keeps its own normal, height and
    opacity, crop and turn, takes the basecolor, roughness and metallic of the sample before
    it in the stream (turned as it is) and gets a new photo; share 0 is the plain stream."""

    from controlmat.data.augment import flip_horizontal, rot90

    decoded = _decoded_by_key(shards)
    plain, off, swapped = (_looping_stream(shards, 6, **kw) for kw in ({}, {"relief_swap": 0.0}, {"relief_swap": 1.0}))
    assert len(plain) == len(off) == len(swapped) == 6
    for a, b in zip(plain, off, strict=True):
        assert torch.equal(a["material"], b["material"]) and torch.equal(a["photo"], b["photo"])
    assert torch.equal(plain[0]["material"], swapped[0]["material"])  # the first has no partner
    relief, colours = [3, 4, 5, 8], [0, 1, 2, 6, 7]  # normal x, y, height, opacity | basecolor, roughness, metallic
    for i in range(1, 6):
        a, b = plain[i], swapped[i]
        assert a["key"] == b["key"]
        assert torch.equal(a["material"][relief], b["material"][relief])
        assert (a["photo"] - b["photo"]).abs().mean() > 0.01  # photographed anew
        mine, before = decoded[a["key"]], decoded[plain[i - 1]["key"]]
        turns = [lambda m, k=k, f=f: flip_horizontal(rot90(m, k)) if f else rot90(m, k)
                 for k in range(4) for f in (False, True)]
        assert any(torch.allclose(t(mine).to_tensor()[relief], a["material"][relief], atol=1e-5)
                   and torch.allclose(t(before).to_tensor()[colours], b["material"][colours], atol=1e-5)
                   for t in turns), f"sample {i}: colours not the previous sample's"


@pytest.mark.parametrize("kw", [{"relief_swap": 1.0}, {"relief_flip": 0.5}, {"relief_swap": 0.5, "relief_flip": 0.5},
                                {"relief_swap": 0.5, "relief_flatten": 0.5}, {"level_redraw": 0.5, "relief_flip": 0.5},
                                {"albedo_invert": 0.5, "relief_flatten": 0.5}])
def test_a_resumed_stream_swaps_and_flips_relief_as_the_full_one(shards, kw):
    full, resumed = _looping_stream(shards, 7, size=32, **kw), _looping_stream(shards, 3, size=32, start=4, **kw)
    for a, b in zip(full[4:], resumed, strict=True):
        assert a["key"] == b["key"]
        assert torch.equal(a["material"], b["material"]) and torch.equal(a["photo"], b["photo"])


def test_flip_relief_turns_the_relief_inside_out(shards):
    """Height 1 - h and the slopes negated, which is the normal of the flipped height; the
    colours and opacity kept; flipping twice gives the material back."""
    from controlmat.data.datasets import flip_relief
    from controlmat.material.maps import normal_from_height

    m = list(_decoded_by_key(shards).values())[0]
    f = flip_relief(m)
    assert torch.allclose(f.height, 1 - m.height) and f.height_range == (-m.height_range[1], -m.height_range[0])
    for name in ("basecolor", "roughness", "metallic", "opacity"):
        assert torch.equal(getattr(f, name), getattr(m, name)), name
    assert torch.equal(f.normal[2], m.normal[2]) and torch.equal(f.normal[:2], -m.normal[:2])
    n, nf = normal_from_height(m.height), normal_from_height(f.height)
    assert torch.allclose(nf[:2], -n[:2], atol=1e-6) and torch.allclose(nf[2], n[2], atol=1e-6)
    twice = flip_relief(f)
    assert all(torch.equal(getattr(twice, k), getattr(m, k)) for k in ("normal", "basecolor", "opacity"))
    assert torch.allclose(twice.height, m.height) and twice.height_range == m.height_range


def test_relief_flip_turns_each_samples_relief_inside_out_and_photographs_it_anew(shards):
    """--relief-flip 1: every sample keeps its crop, turn and colours, its relief is turned
    inside out and it gets a new photo; share 0 is the plain stream."""
    from controlmat.material.maps import MaterialMaps

    plain, off, flipped = (_looping_stream(shards, 6, size=32, **kw)
                           for kw in ({}, {"relief_flip": 0.0}, {"relief_flip": 1.0}))
    for a, b in zip(plain, off, strict=True):
        assert torch.equal(a["material"], b["material"]) and torch.equal(a["photo"], b["photo"])
    for a, b in zip(plain, flipped, strict=True):
        assert a["key"] == b["key"]
        ma, mb = MaterialMaps.from_tensor(a["material"]), MaterialMaps.from_tensor(b["material"])
        for name in ("basecolor", "roughness", "metallic", "opacity"):
            assert torch.allclose(getattr(ma, name), getattr(mb, name), atol=1e-6), name
        assert torch.allclose(mb.normal[:2], -ma.normal[:2], atol=1e-5)
        assert torch.allclose(mb.height, 1 - ma.height, atol=1e-5)
        assert (a["photo"] - b["photo"]).abs().mean() > 0.005  # photographed anew


def test_flatten_relief_scales_the_slopes_and_keeps_the_rest(shards):
    """The normals of the same height at ``factor`` times its depth: slopes (x/z, y/z)
    scaled exactly, the height map and colours kept, the range scaled; factor 1 is the
    material itself and 0 a flat one."""
    from controlmat.data.datasets import flatten_relief

    m = list(_decoded_by_key(shards).values())[0]
    f = flatten_relief(m, 0.05)
    slopes, flat_slopes = m.normal[:2] / m.normal[2:], f.normal[:2] / f.normal[2:]
    assert torch.allclose(flat_slopes, 0.05 * slopes, atol=1e-5)
    assert torch.allclose(f.normal.norm(dim=0), torch.ones(f.shape), atol=1e-5)
    assert f.height_range == (m.height_range[0] * 0.05, m.height_range[1] * 0.05)
    for name in ("height", "basecolor", "roughness", "metallic", "opacity"):
        assert torch.equal(getattr(f, name), getattr(m, name)), name
    unit = m.normal / m.normal.norm(dim=0, keepdim=True)  # the decoded normals are unit to 8 bits
    assert torch.allclose(flatten_relief(m, 1.0).normal, unit, atol=1e-6)
    assert torch.allclose(flatten_relief(m, 0.0).normal[2], torch.ones(m.shape))
    with pytest.raises(ValueError, match="factor in"):
        flatten_relief(m, 1.5)


def test_relief_flatten_photographs_nearly_flat_reliefs_anew(shards):
    """--relief-flatten 1: every sample keeps its crop, turn, colours and height map, its
    normals are nearly flat (at most 0.1x the slopes) and its new photo shows less relief
    than the plain one: closer to the photo of the material with no relief at all."""
    from controlmat.data.datasets import FLATTEN_MAX
    from controlmat.material.maps import MaterialMaps

    plain, flat = (_looping_stream(shards, 6, size=32, **kw) for kw in ({}, {"relief_flatten": 1.0}))
    for a, b in zip(plain, flat, strict=True):
        assert a["key"] == b["key"]
        ma, mb = MaterialMaps.from_tensor(a["material"]), MaterialMaps.from_tensor(b["material"])
        for name in ("basecolor", "roughness", "metallic", "height"):
            assert torch.allclose(getattr(ma, name), getattr(mb, name), atol=1e-5), name
        plain_slope = (ma.normal[:2] / ma.normal[2:]).abs().amax()
        assert (mb.normal[:2] / mb.normal[2:]).abs().amax() <= FLATTEN_MAX * plain_slope + 1e-4
        assert (a["photo"] - b["photo"]).abs().mean() > 0  # photographed anew
    with pytest.raises(Exception, match="relief_flatten must be in"):
        from controlmat.train.config import make_config
        make_config("estimator", str(shards), str(shards.parent / "o"), None, relief_flatten=2.0).check()


def test_level_redraw_gives_each_sample_new_levels_and_a_new_photo(shards):
    """--level-redraw 1: every sample keeps its crop, turn, layout (height, metallic) and
    the sign of its slopes; its roughness has a new mean, its relief is at most as deep,
    and it gets a new photo (mix 2's redraw_levels, on the fly)."""
    from controlmat.data.procedural.mixes import RELIEF
    from controlmat.material.maps import MaterialMaps

    plain, redrawn = (_looping_stream(shards, 6, size=32, **kw) for kw in ({}, {"level_redraw": 1.0}))
    moved = 0
    for a, b in zip(plain, redrawn, strict=True):
        assert a["key"] == b["key"]
        ma, mb = MaterialMaps.from_tensor(a["material"]), MaterialMaps.from_tensor(b["material"])
        assert torch.allclose(ma.height, mb.height, atol=1e-5) and torch.allclose(ma.metallic, mb.metallic, atol=1e-5)
        sa, sb = ma.normal[:2] / ma.normal[2:], mb.normal[:2] / mb.normal[2:]
        steep = sa.abs() > 1e-3
        ratio = sb[steep] / sa[steep]
        if steep.any():  # one relief factor for the whole sample, in mix 2's range
            assert ratio.min() > RELIEF[0] - 1e-3 and ratio.max() < RELIEF[1] + 1e-3
            assert ratio.max() - ratio.min() < 1e-2
        moved += abs(float(ma.roughness.mean() - mb.roughness.mean())) > 0.01
        assert (a["photo"] - b["photo"]).abs().mean() > 0  # photographed anew
    assert moved >= 4, "the roughness levels were not redrawn"
    with pytest.raises(Exception, match="level_redraw must be in"):
        from controlmat.train.config import make_config
        make_config("estimator", str(shards), str(shards.parent / "o"), None, level_redraw=-1.0).check()


def test_invert_albedo_turns_the_brightness_over_and_keeps_the_rest(shards):
    """Each pixel's luminance L goes to lo + hi - L with its chroma kept: the mean of L and
    L' is the same everywhere, the correlation of the luminance with the height changes
    sign, the relief and the other maps are kept, and without clamping it is its own inverse."""
    from controlmat.data.datasets import invert_albedo
    from controlmat.eval.metrics import correlation as corr
    from controlmat.render.tonemap import luminance

    m = list(_decoded_by_key(shards).values())[0]
    lum = luminance(m.basecolor)
    mid = (lum.amin() + lum.amax()) / 2
    fitted = dataclasses.replace(m, basecolor=(mid + 0.5 * (m.basecolor - mid)))  # no channel clamps
    f = invert_albedo(fitted)
    lf, lm = luminance(f.basecolor), luminance(fitted.basecolor)
    assert torch.allclose(lf + lm, (lm.amin() + lm.amax()).expand_as(lm), atol=1e-5)
    assert torch.allclose(f.basecolor - lf, fitted.basecolor - lm, atol=1e-5)  # chroma kept
    assert corr(lf, m.height) == pytest.approx(-corr(lm, m.height), abs=1e-4)
    for name in ("normal", "height", "roughness", "metallic", "opacity"):
        assert torch.equal(getattr(f, name), getattr(m, name)), name
    assert f.height_range == m.height_range
    assert torch.allclose(invert_albedo(f).basecolor, fitted.basecolor, atol=1e-5)
    full = invert_albedo(m).basecolor  # any material: clamped into [0, 1]
    assert full.min() >= 0 and full.max() <= 1


def test_albedo_invert_photographs_the_turned_colours_anew(shards):
    """--albedo-invert 1: every sample keeps its crop, turn, relief, roughness and metallic;
    its basecolor is the plain sample's turned over (about the whole material's luminance
    range, before the crop) and it gets a new photo."""
    from controlmat.material.maps import MaterialMaps
    from controlmat.render.tonemap import luminance

    plain, turned = (_looping_stream(shards, 6, size=32, **kw) for kw in ({}, {"albedo_invert": 1.0}))
    spread = 0.0
    for a, b in zip(plain, turned, strict=True):
        assert a["key"] == b["key"]
        ma, mb = MaterialMaps.from_tensor(a["material"]), MaterialMaps.from_tensor(b["material"])
        for name in ("normal", "height", "roughness", "metallic"):
            assert torch.allclose(getattr(ma, name), getattr(mb, name), atol=1e-5), name
        # turned over about the whole material's darkest and lightest: L + L' is one number
        # wherever no channel was clamped
        la, lb = luminance(ma.basecolor), luminance(mb.basecolor)
        free = ((mb.basecolor > 1e-4) & (mb.basecolor < 1 - 1e-4)).all(dim=0, keepdim=True)
        assert free.float().mean() > 0.5
        assert float((la + lb)[free].max() - (la + lb)[free].min()) < 1e-3
        spread = max(spread, float(la.std()))
        assert (a["photo"] - b["photo"]).abs().mean() > 0  # photographed anew
    assert spread > 0.02  # so L + L' being one number is not L' = L on a flat colour
    with pytest.raises(Exception, match="albedo_invert must be in"):
        from controlmat.train.config import make_config
        make_config("estimator", str(shards), str(shards.parent / "o"), None, albedo_invert=1.5).check()


def test_the_swapped_photos_use_the_shards_recorded_environment_maps(tmp_path):
    from controlmat.data.datasets import recorded_photo_config
    from controlmat.data.photos import PhotoConfig

    (tmp_path / "maps").mkdir()
    maps = str((tmp_path / "maps").resolve())
    # a dataset made before the photos' self-occlusion was recorded had none
    (tmp_path / "dataset.json").write_text(json.dumps({"envmap_dir": "maps"}))  # relative to the folder
    assert recorded_photo_config(tmp_path) == (PhotoConfig(envmap_dir=maps, self_occlusion=False), None)
    (tmp_path / "dataset.json").write_text(json.dumps({"envmap_dir": "maps", "self_occlusion": True}))
    assert recorded_photo_config(tmp_path) == (PhotoConfig(envmap_dir=maps), None)
    (tmp_path / "dataset.json").write_text(json.dumps({"envmap_dir": "gone", "self_occlusion": True}))
    assert recorded_photo_config(tmp_path) == (PhotoConfig(), "gone")  # said so; procedural skies only
    (tmp_path / "dataset.json").write_text(json.dumps({"envmap_dir": None}))
    assert recorded_photo_config(tmp_path) == (PhotoConfig(self_occlusion=False), None)


def test_swap_relief_needs_one_size_and_a_share_in_0_1(shards, tmp_path):
    from controlmat.data.datasets import swap_relief
    from controlmat.errors import InputError
    from controlmat.train.config import make_config

    a, b = list(_decoded_by_key(shards).values())[:2]
    with pytest.raises(ValueError, match="one size"):
        swap_relief(a, b.resize(32))
    with pytest.raises(InputError, match="relief_swap must be in"):
        make_config("controlnet", str(shards), str(tmp_path / "o"), None, init="x", relief_swap=1.5).check()
    with pytest.raises(InputError, match="relief_flip must be in"):
        make_config("controlnet", str(shards), str(tmp_path / "o"), None, init="x", relief_flip=-0.1).check()


def test_hue_augmentation_turns_only_basecolor_and_photo(shards):
    plain = iter(ShardDataset(shards, size=32, shuffle_buffer=3, seed=1))
    same = iter(ShardDataset(shards, size=32, shuffle_buffer=3, seed=1, hue=0.0))
    turned = iter(ShardDataset(shards, size=32, shuffle_buffer=3, seed=1, hue=1.0))
    changed = 0
    for _ in range(4):
        a, b, c = next(plain), next(same), next(turned)
        assert torch.equal(a["material"], b["material"]) and torch.equal(a["photo"], b["photo"])
        assert torch.equal(a["material"][3:], c["material"][3:])  # every map but basecolor is kept
        changed += int(not torch.allclose(a["material"][:3], c["material"][:3], atol=1e-3))
        # the photo turns with its basecolor: their mean colours move the same way
        da = (c["material"][:3] - a["material"][:3]).mean((1, 2))
        dp = (c["photo"] - a["photo"]).mean((1, 2))
        if da.norm() > 0.05:
            assert torch.nn.functional.cosine_similarity(da, dp, dim=0) > 0.5
    assert changed >= 3


def test_warm_start_from_an_exported_model(chain, shards, tmp_path):
    """The networks of a model folder (fp16) start a new run: how the shipped model is carried
    on over a new VAE when the runs that made it are gone."""
    from safetensors.torch import load_file

    from controlmat.cli import main

    model = tmp_path / "model"
    assert main(["export-model", str(chain["controlnet"]), str(chain["prior"]), "-o", str(model), "--quiet"]) == 0
    out = tmp_path / "cn-warm"
    r = run("train", "controlnet", "--data", str(shards), "--out", str(out), "--init", str(chain["matgen"]),
            "--warm-start", str(model), "--lr", "0", "--max-steps", "1", "--save-every", "1",
            "--val-every", "100", *TINY)
    assert r.returncode == 0, r.stderr
    shipped = load_file(str(model / "controlnet" / "diffusion_pytorch_model.safetensors"))
    got = load_file(str(out / "state" / "model.safetensors"))
    assert {k[len("controlnet."):] for k in got} == set(shipped)
    assert all(torch.equal(shipped[k].float(), got["controlnet." + k]) for k in shipped)
    # a model without the stage's networks is refused before anything is written
    (model / "prior").rename(tmp_path / "prior-aside")
    doc = json.loads((model / "bundle.json").read_text())
    doc["files"] = {k: v for k, v in doc["files"].items() if not k.startswith("prior/")}
    (model / "bundle.json").write_text(json.dumps(doc))
    bad = tmp_path / "prior-bad"
    r = run("train", "prior", "--data", str(shards), "--out", str(bad), "--init", str(chain["matgen"]),
            "--warm-start", str(model), *TINY)
    assert r.returncode == 2 and "has no prior" in r.stderr, r.stderr
    assert not bad.exists()


def test_gradient_loss_charges_block_steps_not_offsets():
    from controlmat.train.stages import gradient_loss

    g = torch.Generator().manual_seed(0)
    target = torch.rand(2, 9, 32, 32, generator=g)
    assert float(gradient_loss(target, target)) == 0.0
    offset = target + 0.05  # a uniform offset: L2 sees it, the differences do not
    assert float(gradient_loss(offset, target)) == pytest.approx(0.0, abs=1e-6)
    steps = target.clone()
    steps[..., :, 8::16] += 0.05  # columns 8 and 24 raised, as a decoder's block steps
    # 4 of each row's 31 x-differences are off by 0.05; no y-difference is
    assert float(gradient_loss(steps, target)) == pytest.approx(4 * 0.05 / 31 / 2, rel=1e-5)


def test_a_gradient_weight_adds_the_term_to_the_vae_loss():
    from controlmat.models.presets import get_preset
    from controlmat.train.config import make_config
    from controlmat.train.stages import VAEStage

    preset = get_preset("tiny")
    x = torch.rand(2, 9, 32, 32, generator=torch.Generator().manual_seed(1)) * 2 - 1
    losses = {}
    for w in (0.0, 1.0):
        cfg = make_config("vae", "d", "o", None, preset="tiny", gradient_weight=w, perceptual="none", gan_weight=0)
        torch.manual_seed(0)
        stage = VAEStage(cfg, preset, {})
        loss, logs = stage({"material": x}, torch.Generator().manual_seed(2))
        losses[w] = (float(loss), logs)
    assert "grad" not in losses[0.0][1] and losses[1.0][1]["grad"] > 0
    assert losses[1.0][0] == pytest.approx(losses[0.0][0] + losses[1.0][1]["grad"], rel=1e-5)


def test_export_model_replaces_an_exported_models_decoder(chain, shards, tmp_path):
    """export-model MODEL --vae RUN: a decoder fine-tuning run of the model's own VAE gives a
    new bundle with that decoder and everything else of the model's (how the shipped model's
    decoder is improved when the runs that made it are gone)."""
    from safetensors.torch import load_file

    from controlmat.cli import main
    from controlmat.models.bundle import load_bundle

    model = tmp_path / "model"
    assert main(["export-model", str(chain["controlnet"]), str(chain["prior"]), "-o", str(model), "--quiet",
                 "--start", "0.6", "--colour", "local", "--base", "256"]) == 0
    dec = tmp_path / "dec"
    r = run("train", "vae", "--data", str(shards), "--out", str(dec), "--init", str(chain["vae"]), "--decoder-only",
            "--max-steps", "2", "--save-every", "2", "--val-every", "2", "--lr", "1e-2", *TINY)
    assert r.returncode == 0, r.stderr
    out = tmp_path / "model2"
    assert main(["export-model", str(model), "--vae", str(dec), "-o", str(out), "--quiet", "--guidance", "1.5"]) == 0
    a, b = load_bundle(model), load_bundle(out)
    ema = {k[len("vae."):]: v for k, v in load_file(str(dec / "state" / "ema.safetensors")).items()}
    got = b.vae.state_dict()
    assert all(torch.equal(got[k], ema[k].half().float()) for k in got if k.startswith("decoder."))
    assert not all(torch.equal(got[k], a.vae.state_dict()[k]) for k in got if k.startswith("decoder."))
    for name in ("unet", "controlnet", "encoder", "prior"):
        sa, sb = getattr(a, name).state_dict(), getattr(b, name).state_dict()
        assert all(torch.equal(sa[k], sb[k]) for k in sa), name
    assert all(torch.equal(got[k], v) for k, v in a.vae.state_dict().items() if k.startswith(("encoder.", "quant_conv.")))
    assert b.vae.config.scaling_factor == a.vae.config.scaling_factor
    rec = b.info["sampling"]
    assert rec["start"] == 0.6 and rec["colour"] == "local" and rec["guidance"] == 1.5 and rec["base"] == 256
    assert rec["latent_mean"] == a.info["sampling"]["latent_mean"]
    stages = b.info["training"]["stages"]
    assert stages[:-1] == a.info["training"]["stages"] and stages[-1]["run"] == str(dec)
    assert b.info["training"]["steps"]["vae_decoder"] == 2
    assert (out / "README.md").read_text() == (model / "README.md").read_text()
    # a decoder run of another VAE is refused, and nothing is written
    other = tmp_path / "vae-other"
    r = run("train", "vae", "--data", str(shards), "--out", str(other), "--max-steps", "2", "--save-every", "2",
            "--val-every", "2", "--seed", "1", *TINY)
    assert r.returncode == 0, r.stderr
    dec2 = tmp_path / "dec2"
    r = run("train", "vae", "--data", str(shards), "--out", str(dec2), "--init", str(other), "--decoder-only",
            "--max-steps", "2", "--save-every", "2", "--val-every", "2", *TINY)
    assert r.returncode == 0, r.stderr
    r = run("export-model", str(model), "--vae", str(dec2), "-o", str(tmp_path / "bad"))
    assert r.returncode == 2 and "not this model's" in r.stderr, r.stderr
    r = run("export-model", str(model), "--vae", str(chain["vae"]), "-o", str(tmp_path / "bad"))
    assert r.returncode == 2 and "decoder fine-tuning run" in r.stderr
    r = run("export-model", str(model), "-o", str(tmp_path / "bad"))
    assert r.returncode == 2 and "--vae" in r.stderr
    assert not (tmp_path / "bad").exists()


def test_latent_noise_is_scaled_per_channel_and_drawn_per_sample():
    from controlmat.train.stages import noisy_latents

    z = torch.randn(64, 4, 8, 8, generator=torch.Generator().manual_seed(0)) * torch.tensor([1.0, 2.0, 4.0, 0.5]).view(1, 4, 1, 1)
    assert torch.equal(noisy_latents(z, torch.Generator().manual_seed(1), 0.0), z)
    n = noisy_latents(z, torch.Generator().manual_seed(1), 0.3) - z
    sd = z.std(dim=(0, 2, 3))
    per_channel = n.pow(2).mean(dim=(0, 2, 3)).sqrt() / sd
    # E[(0.3 u)^2] = 0.03 for u ~ U(0, 1): about 0.17 of each channel's spread, for every channel alike
    assert torch.allclose(per_channel, torch.full((4,), 0.03**0.5), rtol=0.2), per_channel
    per_sample = n.pow(2).mean(dim=(1, 2, 3)).sqrt() / sd.pow(2).mean().sqrt()
    assert float(per_sample.max()) < 0.3 * 1.3 and float(per_sample.min()) < 0.05  # levels drawn in [0, 0.3]


def test_offset_noise_adds_a_constant_per_sample_and_channel():
    """noise_offset: the training noise gets one N(0, offset^2) constant per sample and latent
    channel (x_t's mean stops giving x_0's away); 0 leaves the paper's noise as it was."""
    from controlmat.diffusion.schedule import NoiseSchedule
    from controlmat.models.presets import get_preset
    from controlmat.models.vae import build_vae
    from controlmat.train.noising import diffusion_inputs

    vae = build_vae(get_preset("tiny")).eval()
    x = torch.rand(128, 9, 64, 64) * 2 - 1  # 8 x 8 latents
    sched = NoiseSchedule.scaled_linear()
    plain = diffusion_inputs(vae, x, torch.Generator().manual_seed(0), sched).noise
    zero = diffusion_inputs(vae, x, torch.Generator().manual_seed(0), sched, 0.0).noise
    assert torch.equal(plain, zero)
    off = diffusion_inputs(vae, x, torch.Generator().manual_seed(0), sched, 0.5).noise
    extra = off - plain  # the same white noise underneath, one constant per sample and channel on top
    assert torch.allclose(extra, extra[:, :, :1, :1].expand_as(extra), atol=1e-6)
    assert float(extra[:, :, 0, 0].std()) == pytest.approx(0.5, rel=0.1)
    # the means of white noise average out (std 1/8 over 8 x 8); with the offset they do not
    assert float(plain.mean(dim=(2, 3)).std()) == pytest.approx(1 / 8, rel=0.1)
    assert float(off.mean(dim=(2, 3)).std()) == pytest.approx((0.25 + 1 / 64) ** 0.5, rel=0.1)


def test_runs_start_from_an_exported_model(chain, shards, tmp_path):
    """--init MODEL_DIR: a ControlNet (or a decoder fine-tuning) run starts from an exported
    model's networks when the runs that made it are gone; exporting it keeps the model's
    other networks, latent means (unless a MatGen run measures its own on new data) and
    recommended sampling, and a model changed since is
    refused."""
    from controlmat.cli import main
    from controlmat.models.bundle import load_bundle

    model = tmp_path / "model"
    assert main(["export-model", str(chain["controlnet"]), str(chain["prior"]), "-o", str(model), "--quiet",
                 "--start", "0.6", "--control-scale", "2"]) == 0
    cn = tmp_path / "cn"
    r = run("train", "controlnet", "--data", str(shards), "--out", str(cn), "--init", str(model),
            "--max-steps", "2", "--save-every", "2", "--val-every", "2", "--lr", "1e-2", *TINY)
    assert r.returncode == 0, r.stderr
    doc = json.loads((cn / "run.json").read_text())
    assert doc["parent"] is None and doc["parent_model"]["path"] == str(model.resolve())
    mg = tmp_path / "mg"  # MatGen from a model keeps the model's latent scale and means
    r = run("train", "matgen", "--data", str(shards), "--out", str(mg), "--init", str(model),
            "--max-steps", "1", "--save-every", "1", "--val-every", "1", *TINY)
    assert r.returncode == 0, r.stderr
    mdoc = json.loads((mg / "run.json").read_text())
    info = json.loads((model / "bundle.json").read_text())
    assert mdoc["latent_mean"] == info["sampling"]["latent_mean"]
    assert mdoc["vae_scaling_factor"] == pytest.approx(json.loads((model / "vae" / "config.json").read_text())["scaling_factor"])
    new = tmp_path / "mix2"  # new data (mix 2): --measure-latent-mean measures its means, the scale stays
    synth(new, count=4, size=64, seed=3, per_shard=4, mix=2)
    mg2 = tmp_path / "mg2"
    r = run("train", "matgen", "--data", str(new), "--out", str(mg2), "--init", str(model), "--measure-latent-mean",
            "--max-steps", "1", "--save-every", "1", "--val-every", "1", *TINY)
    assert r.returncode == 0, r.stderr
    m2 = json.loads((mg2 / "run.json").read_text())
    assert m2["vae_scaling_factor"] == mdoc["vae_scaling_factor"] and m2["data_info"]["mix"] == 2
    from controlmat.models.presets import get_preset
    from controlmat.train.batches import latent_mean, val_batch

    vae, size = load_bundle(model).vae, get_preset("tiny").patch_pixels
    assert m2["latent_mean"] == pytest.approx(latent_mean(vae, val_batch(str(new), size, 64)["material"],
                                                          m2["vae_scaling_factor"]), abs=1e-4)
    assert m2["latent_mean"] != pytest.approx(mdoc["latent_mean"], abs=1e-3)
    dec = tmp_path / "dec"
    r = run("train", "vae", "--data", str(shards), "--out", str(dec), "--init", str(model), "--decoder-only",
            "--max-steps", "2", "--save-every", "2", "--val-every", "2", "--lr", "1e-2", *TINY)
    assert r.returncode == 0, r.stderr
    pr = tmp_path / "prior"
    r = run("train", "prior", "--data", str(shards), "--out", str(pr), "--init", str(model), "--warm-start", str(model),
            "--max-steps", "2", "--save-every", "2", "--val-every", "2", "--lr", "1e-2", *TINY)
    assert r.returncode == 0, r.stderr
    out = tmp_path / "model2"
    assert main(["export-model", str(cn), str(pr), "--vae", str(dec), "-o", str(out), "--quiet",
                 "--guidance", "1.5"]) == 0
    a, b = load_bundle(model), load_bundle(out)
    for name in ("unet", "encoder"):  # the model's, carried on
        sa, sb = getattr(a, name).state_dict(), getattr(b, name).state_dict()
        assert all(torch.equal(sa[k], sb[k]) for k in sa), name
    for name in ("controlnet", "prior"):  # the runs' (each run also carries the model's other one)
        sa, sb = getattr(a, name).state_dict(), getattr(b, name).state_dict()
        assert not all(torch.equal(sa[k], sb[k]) for k in sa), name
    from safetensors.torch import load_file

    ema = load_file(str(pr / "state" / "ema.safetensors"))
    assert all(torch.equal(v, ema["prior." + k].half().float()) for k, v in b.prior.state_dict().items())
    va, vb = a.vae.state_dict(), b.vae.state_dict()
    assert all(torch.equal(va[k], vb[k]) for k in va if k.startswith(("encoder.", "quant_conv.")))
    assert not all(torch.equal(va[k], vb[k]) for k in va if k.startswith("decoder."))
    assert b.vae.config.scaling_factor == a.vae.config.scaling_factor
    rec = b.info["sampling"]
    assert rec["start"] == 0.6 and rec["control_scale"] == 2 and rec["guidance"] == 1.5
    assert rec["latent_mean"] == a.info["sampling"]["latent_mean"]
    runs = [d["run"] for d in b.info["training"]["stages"]]
    assert runs[:-3] == [d["run"] for d in a.info["training"]["stages"]] and runs[-3:] == [str(cn), str(pr), str(dec)]
    steps, before = b.info["training"]["steps"], a.info["training"]["steps"]
    assert steps["controlnet"] == before["controlnet"] + 2 and steps["vae_decoder"] == 2  # per stage, summed
    # the model changed since the run started: refused, nothing written
    info = json.loads((model / "bundle.json").read_text())
    info["sampling"]["start"] = 0.5
    (model / "bundle.json").write_text(json.dumps(info))
    r = run("export-model", str(cn), "-o", str(tmp_path / "bad"))
    assert r.returncode == 2 and "has changed since" in r.stderr, r.stderr
    assert not (tmp_path / "bad").exists()


def exported_with_init(dst: Path, runs: list[Path], stage: str, steps: int):
    """Export ``runs`` recommending ``--init STAGE`` (the stage's network starts the capture),
    check the record, and capture once with the recommended init; returns the bundle."""
    from controlmat.models.bundle import load_bundle
    from controlmat.pipeline import SamplingOptions, capture

    assert main(["export-model", *map(str, runs), "-o", str(dst), "--init", stage, "--start", "0.6", "--quiet"]) == 0
    b = load_bundle(dst)
    assert b.info["sampling"]["init"] == stage and b.info["training"]["steps"][stage] == steps
    out = capture(torch.rand(3, 64, 64), b, SamplingOptions(size=(64, 64), steps=2, seed=0))[0]
    assert out.meta["options"]["init"] == stage
    return b


def test_a_levels_run_learns_the_latent_means_and_exports_with_the_model(chain, shards, tmp_path):
    """The levels stage (photo -> latent channel means, not in the paper) starts from the
    MatGen run's measured means, learns to beat them on its (overfitted) validation samples,
    leaves the VAE and encoder alone, and exports as the bundle's levels/ with a recommended
    --init levels that capture then uses."""
    from safetensors.torch import load_file

    lv = tmp_path / "levels"
    r = run("train", "levels", "--data", str(shards), "--out", str(lv), "--init", str(chain["matgen"]),
            "--max-steps", "40", "--save-every", "40", "--val-every", "40", "--lr", "3e-3", *TINY)
    assert r.returncode == 0, r.stderr
    mean = json.loads((chain["matgen"] / "run.json").read_text())["latent_mean"]
    weights = load_file(str(lv / "state" / "model.safetensors"))
    assert set(k.split(".")[0] for k in weights) == {"levels"}  # the VAE and encoder stay frozen
    torch.testing.assert_close(weights["levels.base"], torch.tensor(mean))
    with open(lv / "logs" / "train.csv", newline="") as f:
        val = [row for row in csv.DictReader(f) if row.get("val_levels_rmse")][-1]
    assert float(val["val_levels_rmse"]) < float(val["val_levels_rmse_of_mean"])
    b = exported_with_init(tmp_path / "model", [chain["controlnet"], chain["prior"], lv], "levels", steps=40)
    assert b.levels is not None


def test_an_estimator_run_needs_no_parent_learns_and_exports_with_the_model(chain, shards, tmp_path):
    """The estimator stage (photo -> maps with a direct loss, not in the paper) trains alone,
    it moves off its trivial start, it validates against the flat normal, it saves nothing but the estimator,
    and it exports beside the other runs as the bundle's estimator/, whose recommended --init
    estimator capture then uses."""
    from safetensors.torch import load_file

    est = tmp_path / "estimator"
    r = run("train", "estimator", "--data", str(shards), "--out", str(est), "--max-steps", "60",
            "--save-every", "60", "--val-every", "60", "--lr", "3e-3", *TINY)
    assert r.returncode == 0, r.stderr
    weights = load_file(str(est / "state" / "model.safetensors"))
    assert set(k.split(".")[0] for k in weights) == {"estimator"}
    assert (est / "val" / "step-0000060.png").is_file()
    assert all(math.isfinite(float(v)) for _, v in losses(est))
    assert weights["estimator.out.2.weight"].abs().sum() > 0  # it moved off the trivial start
    with open(est / "logs" / "train.csv", newline="") as f:
        val = [row for row in csv.DictReader(f) if row.get("val_normal_flat")][-1]
    assert float(val["val_normal_flat"]) > 0 and float(val["val_normal"]) >= 0  # the estimate and the bar it must clear
    b = exported_with_init(tmp_path / "model", [chain["controlnet"], est], "estimator", steps=60)
    assert b.estimator is not None
    # a deeper estimator warm-started from it: trained, resumed and exported at its own depth
    deep = tmp_path / "estimator-deep"
    args = ("train", "estimator", "--data", str(shards), "--out", str(deep), "--save-every", "2", "--val-every", "100", *TINY)
    r = run(*args, "--warm-start", str(est), "--estimator-blocks", "2", "--max-steps", "2")
    assert r.returncode == 0, r.stderr
    assert "estimator.down.0.1.body.5.weight" in load_file(str(deep / "state" / "model.safetensors"))
    r = run(*args, "--resume", "--max-steps", "4", "--estimator-blocks", "3")
    assert r.returncode == 2 and "has 2 block(s) a level" in r.stderr
    r = run(*args, "--resume", "--max-steps", "3", "--estimator-blocks", "2")  # its own depth, repeated
    assert r.returncode == 0, r.stderr
    r = run(*args, "--resume", "--max-steps", "4")  # the flag left out: the run's depth
    assert r.returncode == 0, r.stderr
    b = exported_with_init(tmp_path / "model-deep", [chain["controlnet"], deep], "estimator", steps=4)
    assert b.estimator.config.blocks == 2 and b.estimator.config.widths == b.estimator.config.for_preset(b.preset).widths


def test_normalised_heights_are_set_on_the_vae_and_kept_by_every_run_over_it(chain, shards, tmp_path):
    """normalize_height stretches each training crop's height to [0, 1] and leaves every
    other channel as it was; it is the VAE's choice, and a run over that VAE must make the
    same one (refused before anything is written otherwise)."""
    from controlmat.material.maps import CHANNELS, MAP_NAMES
    from controlmat.train.runs import normalizes_height

    h = sum(CHANNELS[n] for n in MAP_NAMES[:MAP_NAMES.index("height")])
    plain = iter(ShardDataset(shards, size=32, shuffle_buffer=3, seed=1))
    stretched = iter(ShardDataset(shards, size=32, shuffle_buffer=3, seed=1, normalize_height=True))
    for _ in range(4):
        a, b = next(plain)["material"], next(stretched)["material"]
        assert torch.equal(torch.cat([a[:h], a[h + 1:]]), torch.cat([b[:h], b[h + 1:]]))
        if float(a[h].max() - a[h].min()) > 1e-3:
            assert float(b[h].min()) == pytest.approx(-1, abs=1e-6) and float(b[h].max()) == pytest.approx(1, abs=1e-6)
            assert float(a[h].max() - a[h].min()) < 1.99  # the recipes' own relief is narrower
    vae = tmp_path / "vae-h"
    r = run("train", "vae", "--data", str(shards), "--out", str(vae), "--init", str(chain["vae"]), "--normalize-height",
            "--max-steps", "1", "--save-every", "1", "--val-every", "1", *TINY)
    assert r.returncode == 0, r.stderr
    assert normalizes_height(vae) and not normalizes_height(chain["matgen"]) and not normalizes_height(None)
    args = ["train", "matgen", "--data", str(shards), "--init", str(vae), "--max-steps", "1", "--save-every", "1",
            "--val-every", "1", *TINY]
    r = run(*args, "--out", str(tmp_path / "mg-abs"))
    assert r.returncode == 2 and "normalised heights" in r.stderr and "add --normalize-height" in r.stderr
    assert not (tmp_path / "mg-abs").exists()
    r = run(*args, "--out", str(tmp_path / "mg-h"), "--normalize-height")
    assert r.returncode == 0, r.stderr
    assert normalizes_height(tmp_path / "mg-h")
    r = run("train", "vae", "--decoder-only", "--data", str(shards), "--init", str(vae), "--out", str(tmp_path / "dec"),
            "--max-steps", "1", *TINY)
    assert r.returncode == 2 and "add --normalize-height" in r.stderr
    r = run("train", "controlnet", "--data", str(shards), "--init", str(chain["matgen"]), "--normalize-height",
            "--out", str(tmp_path / "cn"), "--max-steps", "1", *TINY)
    assert r.returncode == 2 and "absolute heights" in r.stderr


def test_level_swap_moves_x_t_to_the_training_levels_and_keeps_the_target_x0():
    """level_swap: at t >= t_from, x_t is the one around z0 with its channel means replaced by
    the training means (where sampling starts), and the target noise is the one whose x0
    estimate from that x_t is z0 itself; below t_from nothing changes."""
    from controlmat.diffusion.schedule import NoiseSchedule
    from controlmat.train.noising import swap_levels

    g = torch.Generator().manual_seed(0)
    sched = NoiseSchedule.scaled_linear()
    z0 = torch.randn(4, 3, 8, 8, generator=g) + torch.tensor([1.0, -2.0, 0.5]).view(1, 3, 1, 1)
    noise = torch.randn(4, 3, 8, 8, generator=g)
    t = torch.tensor([100, 399, 400, 999])
    a = sched.alphas_cumprod[t].float().view(-1, 1, 1, 1)
    zt = a.sqrt() * z0 + (1 - a).sqrt() * noise
    mean = torch.tensor([0.3, 0.2, -0.1])
    new_zt, new_eps = swap_levels(zt, t, noise, z0, sched, mean, t_from=400)
    assert torch.equal(new_zt[:2], zt[:2]) and torch.equal(new_eps[:2], noise[:2])
    around = z0 - z0.mean((2, 3), keepdim=True) + mean.view(1, 3, 1, 1)
    torch.testing.assert_close(new_zt[2:], (a.sqrt() * around + (1 - a).sqrt() * noise)[2:], rtol=0, atol=1e-5)
    x0 = (new_zt - (1 - a).sqrt() * new_eps) / a.sqrt()
    torch.testing.assert_close(x0, z0, rtol=0, atol=2e-4)


def tiny_controlnet(chain, shards: Path, out: Path, steps: int, *flags: str) -> dict:
    """A tiny ControlNet run of ``steps`` steps over the chain's MatGen with ``flags``; the
    config its run.json records."""
    r = run("train", "controlnet", "--data", str(shards), "--out", str(out), "--init", str(chain["matgen"]),
            *flags, "--max-steps", str(steps), "--save-every", str(steps), "--val-every", "100", *TINY)
    assert r.returncode == 0, r.stderr
    return json.loads((out / "run.json").read_text())["config"]


def test_level_swap_is_a_controlnet_setting_in_0_1(chain, shards, tmp_path):
    from controlmat.errors import InputError
    from controlmat.train.config import make_config

    out = tmp_path / "cn-swap"
    assert tiny_controlnet(chain, shards, out, 1, "--level-swap", "0.6")["level_swap"] == 0.6

    with pytest.raises(InputError, match="level_swap is a controlnet setting"):
        make_config("matgen", str(shards), str(tmp_path / "o"), None, init="x", level_swap=0.5).check()
    with pytest.raises(InputError, match=r"level_swap must be in \[0, 1\] \(a share of the timesteps\)"):
        make_config("controlnet", str(shards), str(tmp_path / "o"), None, init="x", level_swap=1.5).check()


@pytest.mark.parametrize("prediction", ["epsilon", "v"])
def test_estimate_noised_starts_from_the_estimate_and_keeps_the_target_x0(prediction):
    """estimate_start: the picked samples' x_t lies around the estimator's latent (or a point
    between it and the truth's), at t <= t_max T; their target is the output whose x_0
    estimate is the truth's z0 itself, weighted min(SNR, 5) / SNR (/ (SNR + 1) for v); the
    samples not picked are left as they were, weighted 1."""
    from controlmat.diffusion.schedule import NoiseSchedule
    from controlmat.material.maps import MaterialMaps
    from controlmat.models.estimator import EstimatorConfig, MapEstimator
    from controlmat.models.presets import get_preset
    from controlmat.models.vae import build_vae
    from controlmat.train.noising import MIN_SNR_GAMMA, Noised, estimate_noised

    torch.manual_seed(0)
    vae, estimator = build_vae(get_preset("tiny")).eval(), MapEstimator(EstimatorConfig(widths=(8, 16))).eval()
    with torch.no_grad():
        estimator.out[2].weight.normal_(0, 0.2)  # an estimate that is not the photo alone
    sched = NoiseSchedule.scaled_linear(prediction=prediction)
    g = torch.Generator().manual_seed(1)
    b, photo = 16, torch.rand(16, 3, 128, 128, generator=g)
    z0 = torch.randn(b, vae.config.latent_channels, 16, 16, generator=g)
    t = torch.randint(500, 1000, (b,), generator=g)  # above t_max: a picked sample is told by its t
    noise = torch.randn(z0.shape, generator=g)
    a = sched.alphas_cumprod[t].float().view(-1, 1, 1, 1)
    before = Noised(a.sqrt() * z0 + (1 - a).sqrt() * noise, t, noise, z0)

    zt, t2, eps, w = estimate_noised(estimator, vae, photo, before, g, sched, 0.0, 0.25)
    assert torch.equal(zt, before.xt) and torch.equal(t2, t) and torch.equal(w, torch.ones(b))

    zt, t2, eps, w = estimate_noised(estimator, vae, photo, before, g, sched, 1.0, 0.25)
    assert int(t2.max()) <= round(0.25 * 999)
    torch.testing.assert_close(sched.predict_x0(zt, sched.target(z0, eps, t2), t2), z0, rtol=0, atol=1e-3)
    snr = (sched.alphas_cumprod[t2] / (1 - sched.alphas_cumprod[t2])).float()
    expect = snr.clamp(max=MIN_SNR_GAMMA) / (snr if prediction == "epsilon" else snr + 1)
    torch.testing.assert_close(w, expect)
    with torch.no_grad():
        est = MaterialMaps.from_tensor(estimator(photo)).to_tensor()
        z_est = vae.encode(est).latent_dist.mean * vae.config.scaling_factor
    # the target noise is fresh noise plus sqrt(SNR) lam (z_est - z0): lam by least squares
    d = snr.sqrt().view(-1, 1, 1, 1) * (z_est - z0)
    lam = (eps * d).sum((1, 2, 3)) / (d * d).sum((1, 2, 3))
    assert bool(((lam > -0.1) & (lam < 1.1)).all()), lam
    assert int(((lam - 1).abs() < 0.1).sum()) >= 4, lam  # half start from the estimate itself
    assert int((lam < 0.9).sum()) >= 4, lam  # the rest from points between it and the truth

    zt, t2, eps, w = estimate_noised(estimator, vae, photo, before, g, sched, 0.5, 0.25)
    kept = t2 >= 500
    assert 0 < int(kept.sum()) < b and torch.equal(zt[kept], before.xt[kept]) and torch.equal(eps[kept], noise[kept])
    assert bool((w[kept] == 1).all())



def test_estimate_start_is_a_controlnet_setting_that_needs_an_estimator(chain, shards, tmp_path):
    """--estimate-start trains a ControlNet over a model with an estimator (its samples
    noised from the estimate, a finite loss, recorded in run.json); over a run or a model
    without one, or on another stage, or out of [0, 1], or under zero_snr, a clear error."""
    from controlmat.errors import InputError
    from controlmat.train.config import make_config

    est = tmp_path / "estimator"
    r = run("train", "estimator", "--data", str(shards), "--out", str(est), "--max-steps", "1",
            "--save-every", "1", "--val-every", "1", *TINY)
    assert r.returncode == 0, r.stderr
    model = tmp_path / "model"
    assert main(["export-model", str(chain["controlnet"]), str(est), "-o", str(model), "--quiet"]) == 0
    cn = tmp_path / "cn"
    r = run("train", "controlnet", "--data", str(shards), "--out", str(cn), "--init", str(model), "--warm-start",
            str(model), "--estimate-start", "1", "--max-steps", "2", "--save-every", "2", "--val-every", "2", *TINY)
    assert r.returncode == 0, r.stderr
    assert json.loads((cn / "run.json").read_text())["config"]["estimate_start"] == 1
    assert all(math.isfinite(float(v)) for _, v in losses(cn))
    r = run("train", "controlnet", "--data", str(shards), "--out", str(tmp_path / "cn2"), "--init",
            str(chain["matgen"]), "--estimate-start", "0.5", "--max-steps", "1", *TINY)
    assert r.returncode == 2 and "needs an estimator" in r.stderr, r.stderr
    assert not (tmp_path / "cn2" / "state").exists()
    with pytest.raises(InputError, match="estimate_start is a controlnet setting"):
        make_config("matgen", str(shards), str(tmp_path / "o"), None, init="x", estimate_start=0.5).check()
    with pytest.raises(InputError, match=r"estimate_start must be in \[0, 1\]"):
        make_config("controlnet", str(shards), str(tmp_path / "o"), None, init="x", estimate_start=2).check()
    with pytest.raises(InputError, match="estimate_start follows"):
        make_config("controlnet", str(shards), str(tmp_path / "o"), None, init="x", estimate_start=0.5,
                    schedule="zero_snr", prediction="v").check()


def test_map_loss_is_the_metrics_terms_and_free_of_the_heights_offset_and_scale():
    """map_loss: zero on the truth; its normal term is eval.metrics' cosine distance and its
    basecolor term the mean absolute error in [0, 1]; a height moved and stretched costs
    nothing, a height turned upside down costs 2; the gradient reaches every map."""
    from controlmat.eval.metrics import normal_cosine
    from controlmat.material.maps import MaterialMaps
    from controlmat.train.stages import MAP_SLICES, map_loss

    g = torch.Generator().manual_seed(0)
    truth = (torch.rand(2, 9, 16, 16, generator=g) * 2 - 1) * 0.6
    loss, terms = map_loss(truth, truth)
    assert float(loss) < 1e-5 and all(abs(v) < 1e-5 for v in terms.values())

    pred = truth.clone()
    pred[:, MAP_SLICES["normal"]] = 0.0  # flat normals
    pred[:, MAP_SLICES["basecolor"]] += 0.1
    pred[:, MAP_SLICES["height"]] = truth[:, MAP_SLICES["height"]] * 0.5 + 0.2
    _, terms = map_loss(pred, truth)
    metric = sum(normal_cosine(MaterialMaps.from_tensor(pred[i]), MaterialMaps.from_tensor(truth[i]))
                 for i in range(2)) / 2
    assert terms["map_normal"] == pytest.approx(metric, rel=1e-4) and metric > 0.01
    assert terms["map_basecolor"] == pytest.approx(0.05, rel=1e-4)
    assert abs(terms["map_height"]) < 1e-5 and abs(terms["map_roughness"]) < 1e-6

    pred[:, MAP_SLICES["height"]] = -truth[:, MAP_SLICES["height"]]
    assert map_loss(pred, truth)[1]["map_height"] == pytest.approx(2.0, rel=1e-4)

    pred = (truth + 0.05 * torch.randn(truth.shape, generator=g)).requires_grad_(True)
    map_loss(pred, truth)[0].backward()
    for name, s in MAP_SLICES.items():
        if name != "opacity":
            assert torch.isfinite(pred.grad[:, s]).all() and pred.grad[:, s].abs().sum() > 0, name


@pytest.mark.parametrize("flag", ["relief-swap", "relief-flip", "relief-flatten", "level-redraw", "albedo-invert"])
def test_a_controlnet_run_with_a_relief_augmentation_records_it(chain, shards, tmp_path, flag):
    out = tmp_path / "cn-relief"
    assert tiny_controlnet(chain, shards, out, 2, f"--{flag}", "0.5")[flag.replace("-", "_")] == 0.5
    assert len(losses(out)) == 2


def test_the_cli_augmentation_flags_are_the_configs_sample_shares():
    # two lists of one set of names: the CLI imports the config lazily, so neither derives the other
    from controlmat.cli.training import AUGMENTATION_FLAGS
    from controlmat.train.config import SAMPLE_SHARES

    assert [flag.replace("-", "_") for flag in AUGMENTATION_FLAGS] == list(SAMPLE_SHARES)


CONFIGS = Path(__file__).resolve().parents[2] / "configs"


@pytest.mark.parametrize("path", sorted(CONFIGS.glob("*.toml")), ids=lambda p: p.name)
def test_every_shipped_config_is_a_valid_run_of_its_stage(path, tmp_path):
    # configs/*.toml are the recipes as run: a renamed or misspelt setting must fail here,
    # not an hour into someone's training; each is named in configs/README.md or the card
    from controlmat.train.config import TRAINS, make_config, read_config_file

    stage = next((s for s in TRAINS if s in path.stem), None)
    assert stage is not None, f"{path.name}: its name should say its stage"
    assert read_config_file(path), f"{path.name}: no settings"
    make_config(stage, str(tmp_path), str(tmp_path / "run"), str(path), init=str(tmp_path))  # reads and checks it
    docs = (CONFIGS / "README.md").read_text(encoding="utf-8") + (CONFIGS / "small-card.md").read_text(encoding="utf-8")
    assert f"configs/{path.name}" in docs, f"{path.name} is in no section of configs/README.md"


def test_a_map_weight_adds_the_map_loss_to_a_controlnet_run(chain, shards, tmp_path):
    """--map-weight: the ControlNet's loss is its noise MSE plus the weighted map loss (both
    logged), the run records the weight; other stages and negative weights are refused."""
    from controlmat.errors import InputError
    from controlmat.train.config import make_config

    out = tmp_path / "cn-map"
    assert tiny_controlnet(chain, shards, out, 4, "--map-weight", "0.5")["map_weight"] == 0.5
    with open(out / "logs" / "train.csv", newline="") as f:
        rows = [row for row in csv.DictReader(f) if row.get("loss")]
    with_maps = [row for row in rows if row.get("map_normal")]
    assert with_maps, "no step had a sample at t <= MAP_LOSS_T_MAX x T"
    for row in with_maps:
        assert float(row["loss"]) > float(row["eps"]) and float(row["map_height"]) >= 0

    with pytest.raises(InputError, match="map_weight is a controlnet setting"):
        make_config("matgen", str(shards), str(tmp_path / "o"), None, init="x", map_weight=1.0).check()
    with pytest.raises(InputError, match="map_weight must be at least 0"):
        make_config("controlnet", str(shards), str(tmp_path / "o"), None, init="x", map_weight=-1.0).check()


def test_a_zero_snr_v_prediction_chain_trains_exports_and_captures(chain, shards, tmp_path):
    """--schedule zero_snr on MatGen (v-prediction implied), warm-started from an epsilon
    MatGen: the run records its convention, the ControlNet over it takes it (and refuses
    another), the exported bundle carries it and a capture samples from pure noise with it."""
    from controlmat.models.bundle import load_bundle, verify_bundle
    from controlmat.pipeline import SamplingOptions, capture, schedule_of

    mg, cn, dst = tmp_path / "mg-v", tmp_path / "cn-v", tmp_path / "model-v"
    r = run("train", "matgen", "--data", str(shards), "--out", str(mg), "--init", str(chain["vae"]),
            "--warm-start", str(chain["matgen"]), "--schedule", "zero_snr", "--max-steps", "2", "--save-every", "2",
            "--val-every", "2", *TINY)
    assert r.returncode == 0, r.stderr
    doc = json.loads((mg / "run.json").read_text())
    assert doc["diffusion"] == {"schedule": "zero_snr", "prediction": "v"}
    assert all(math.isfinite(float(loss)) for _, loss in losses(mg))

    r = run("train", "controlnet", "--data", str(shards), "--out", str(tmp_path / "bad"), "--init", str(mg),
            "--prediction", "epsilon", "--max-steps", "1", *TINY)
    assert r.returncode == 2 and "takes its prediction" in r.stderr
    r = run("train", "controlnet", "--data", str(shards), "--out", str(tmp_path / "swap"), "--init", str(mg),
            "--level-swap", "0.5", "--max-steps", "1", *TINY)
    assert r.returncode == 2 and "zero_snr" in r.stderr
    r = run("train", "controlnet", "--data", str(shards), "--out", str(cn), "--init", str(mg),
            "--warm-start", str(chain["controlnet"]), "--max-steps", "2", "--save-every", "2", "--val-every", "2", *TINY)
    assert r.returncode == 0, r.stderr
    assert json.loads((cn / "run.json").read_text())["config"]["prediction"] == "v"

    assert main(["export-model", str(cn), "-o", str(dst), "--quiet"]) == 0
    assert verify_bundle(dst)["diffusion"] == {"schedule": "zero_snr", "prediction": "v"}
    b = load_bundle(dst)
    sch = schedule_of(b)
    assert sch.prediction == "v" and float(sch.alphas_cumprod[-1]) == 0.0
    out = capture(torch.rand(3, 64, 64), b, SamplingOptions(size=(64, 64), steps=3, seed=0, start=1.0))
    assert torch.isfinite(out[0].maps.to_tensor()).all()
    # models made before the record (the chain's own) keep the paper's convention
    assert main(["export-model", str(chain["controlnet"]), "-o", str(tmp_path / "eps"), "--quiet"]) == 0
    assert "diffusion" not in verify_bundle(tmp_path / "eps")
    assert schedule_of(load_bundle(tmp_path / "eps")).prediction == "epsilon"


def test_a_matgen_run_keeps_its_warm_starts_diffusion_unless_told(tmp_path):
    """resolve_diffusion: a MatGen run warm-started from a v run stays v; --schedule
    scaled_linear alone goes back to the paper's epsilon; without a warm start the paper's."""
    from controlmat.errors import InputError
    from controlmat.train.config import make_config
    from controlmat.train.runs import resolve_diffusion

    v_run = tmp_path / "mg-v"
    v_run.mkdir()
    (v_run / "run.json").write_text(json.dumps({"stage": "matgen", "preset": "tiny", "parent": None,
                                                "diffusion": {"schedule": "zero_snr", "prediction": "v"}}))

    def settled(**kw):
        cfg = resolve_diffusion(make_config("matgen", "d", str(tmp_path / "o"), None, init="x", **kw), None)
        return cfg.schedule, cfg.prediction

    assert settled(warm_start=str(v_run)) == ("zero_snr", "v")
    assert settled(warm_start=str(v_run), schedule="scaled_linear") == ("scaled_linear", "epsilon")
    assert settled() == ("scaled_linear", "epsilon")
    assert settled(prediction="v") == ("scaled_linear", "v")
    assert settled(schedule="zero_snr") == ("zero_snr", "v")
    cn = resolve_diffusion(make_config("controlnet", "d", str(tmp_path / "o"), None, init=str(v_run)), v_run)
    assert (cn.schedule, cn.prediction) == ("zero_snr", "v")
    # a resumed run keeps what it trained with, even without the flag; another one is refused
    doc = json.loads((v_run / "run.json").read_text())
    cfg = make_config("matgen", "d", str(v_run), None, init="x")
    assert (resolve_diffusion(cfg, None, doc).schedule, resolve_diffusion(cfg, None, doc).prediction) == ("zero_snr", "v")
    with pytest.raises(InputError, match="cannot go on with prediction epsilon"):
        resolve_diffusion(make_config("matgen", "d", str(v_run), None, init="x", prediction="epsilon"), None, doc)
    old_run = {"stage": "matgen", "preset": "tiny", "parent": None}  # before the record: the paper's
    assert resolve_diffusion(cfg, None, old_run).prediction == "epsilon"
