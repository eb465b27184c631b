"""The training milestones committed under weights/. Each is a run folder with EMA weights
only (float16), for other runs' --init; here each must load as recorded and keep a
material's colour, and the shipped model's latent space (its VAE encoder) must be one of
theirs (so that training can go on from it: a new latent space means MatGen and the
ControlNet must be retrained on it)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[2]
MILESTONES = sorted(p for p in (ROOT / "weights").glob("small-vae-*") if (p / "run.json").is_file())


def _blotches() -> torch.Tensor:
    """Blotchy colour fields (a flat colour per 16x16 block, smoothed): texture the VAE can see."""
    from controlmat.material.maps import MaterialMaps

    g = torch.Generator().manual_seed(0)
    colours = torch.rand(6, 3, 4, 4, generator=g) * 0.8 + 0.1
    base = torch.nn.functional.interpolate(colours, size=(64, 64), mode="bilinear", align_corners=False)
    return torch.stack([MaterialMaps.from_maps(b).to_tensor() for b in base])  # flat, roughness 0.5, no metal


def _kept(vae, x: torch.Tensor) -> float:
    from controlmat.eval.metrics import chroma_kept
    from controlmat.material.maps import MaterialMaps

    with torch.no_grad():
        y = vae.decode(vae.encode(x.to(next(vae.parameters()).dtype)).latent_dist.mode()).sample.float()
    return chroma_kept([MaterialMaps.from_tensor(t).basecolor for t in y], [MaterialMaps.from_tensor(t).basecolor for t in x])


@pytest.mark.skipif(not MILESTONES, reason="no VAE milestone in this checkout")
@pytest.mark.parametrize("milestone", MILESTONES, ids=lambda p: p.name)
def test_a_vae_milestone_loads_as_recorded_and_keeps_colour(milestone):
    from controlmat.train.runs import load_components, read_run

    comps, _ = load_components(milestone)
    assert set(comps) == {"vae"} and read_run(milestone)["preset_config"]["vae"]["norm_num_groups"] == 2
    assert not (milestone / "state" / "model.safetensors").exists()  # weights only, no training state
    assert _kept(comps["vae"], _blotches()) > 0.4  # measured: 0.54; the first VAE (8 groups): 0.04


@pytest.mark.skipif(not MILESTONES, reason="no VAE milestone in this checkout")
def test_the_shipped_latent_space_is_a_milestones():
    """The shipped VAE's encoder is a milestone's, bit for bit, so that a MatGen trained with
    --init on that milestone fits the shipped model; its decoder is that milestone's or a
    decoder fine-tuning of it that bundle.json records (export-model MODEL --vae RUN)."""
    from controlmat.models.bundle import load_bundle
    from controlmat.models.shipped import SHIPPED
    from controlmat.train.runs import load_components

    if not (SHIPPED / "bundle.json").is_file():
        pytest.skip("no shipped model in this checkout")
    shipped = load_bundle(SHIPPED)
    theirs = shipped.vae.state_dict()
    latent = ("encoder.", "quant_conv.")

    def same(path, keys) -> bool:
        mine = load_components(path)[0]["vae"].state_dict()
        return mine.keys() == theirs.keys() and all(torch.equal(mine[k].half(), theirs[k].half()) for k in keys)

    encoders = [p for p in MILESTONES if same(p, [k for k in theirs if k.startswith(latent)])]
    assert encoders, "the shipped VAE's encoder is none of weights/small-vae-*"
    if not any(same(p, list(theirs)) for p in encoders):
        steps = shipped.info["training"]["steps"]
        assert steps.get("vae_decoder", 0) > 0, "the shipped decoder differs from the milestone's, unrecorded"
        assert any(d["stage"] == "vae" and d["config"].get("train_encoder") is False
                   for d in shipped.info["training"]["stages"])  # recorded among the stages
