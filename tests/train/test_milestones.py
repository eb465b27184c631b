"""The training milestones committed under weights/. Each is an exported model (float16,
no training state) that runs take as --init and --warm-start. Here each must load, check
out against its hashes and keep a material's colour, and the shipped model's latent space
(its VAE encoder) must be a milestone's, so that training can go on from it: a new latent
space means MatGen and the ControlNet must be retrained on it."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[2]
MILESTONES = sorted(p for p in (ROOT / "weights").glob("small-*") if (p / "bundle.json").is_file())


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


@pytest.mark.skipif(not MILESTONES, reason="no milestone in this checkout")
@pytest.mark.parametrize("milestone", MILESTONES, ids=lambda p: p.name)
def test_a_milestone_loads_as_recorded_and_keeps_colour(milestone):
    from controlmat.models.bundle import load_bundle

    bundle = load_bundle(milestone)  # checks every weight file against bundle.json's hashes
    assert bundle.preset.vae.norm_num_groups == 2
    assert not list(milestone.rglob("state"))  # weights only, no training state
    assert _kept(bundle.vae.float(), _blotches()) > 0.4  # measured: 0.54; the first VAE (8 groups): 0.04


@pytest.mark.skipif(not MILESTONES, reason="no milestone in this checkout")
def test_the_shipped_latent_space_is_a_milestones():
    """The shipped VAE's encoder is a milestone's, bit for bit at float16, so that networks
    carried on from that milestone fit the shipped model."""
    from controlmat.models.bundle import load_bundle
    from controlmat.models.shipped import SHIPPED

    if not (SHIPPED / "bundle.json").is_file():
        pytest.skip("no shipped model in this checkout")
    theirs = load_bundle(SHIPPED).vae.state_dict()
    latent = [k for k in theirs if k.startswith(("encoder.", "quant_conv."))]

    def same_encoder(path: Path) -> bool:
        mine = load_bundle(path).vae.state_dict()
        return mine.keys() == theirs.keys() and all(torch.equal(mine[k].half(), theirs[k].half()) for k in latent)

    assert any(same_encoder(p) for p in MILESTONES), "the shipped VAE's encoder is none of weights/small-*"
