"""The training milestones committed under weights/ (not shipped: a new VAE means a new
latent space, so MatGen and the ControlNet must be retrained on it first). Each is a run
folder with EMA weights only, for other runs' --init; here it must load as recorded and do
what it was kept for."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[2]
VAE = ROOT / "weights" / "small-vae-session4"


@pytest.mark.skipif(not VAE.is_dir(), reason="no VAE milestone in this checkout")
def test_the_vae_milestone_keeps_colour_the_shipped_vae_loses():
    from controlmat.eval.metrics import chroma_kept
    from controlmat.material.maps import MaterialMaps
    from controlmat.models.bundle import load_bundle
    from controlmat.models.shipped import SHIPPED
    from controlmat.train.runs import load_components, read_run

    comps, docs = load_components(VAE)
    assert set(comps) == {"vae"} and read_run(VAE)["preset_config"]["vae"]["norm_num_groups"] == 2
    assert not (VAE / "state" / "model.safetensors").exists()  # weights only, no training state
    g = torch.Generator().manual_seed(0)
    # blotchy colour fields (a flat colour per 8x8 block, smoothed): texture the VAE can see
    colours = torch.rand(6, 3, 4, 4, generator=g) * 0.8 + 0.1
    base = torch.nn.functional.interpolate(colours, size=(64, 64), mode="bilinear", align_corners=False)
    mats = [MaterialMaps.from_maps(b) for b in base]  # flat, roughness 0.5, no metal
    x = torch.stack([m.to_tensor() for m in mats])

    def kept(vae) -> float:
        with torch.no_grad():
            y = vae.decode(vae.encode(x.to(next(vae.parameters()).dtype)).latent_dist.mode()).sample.float()
        return chroma_kept([MaterialMaps.from_tensor(t).basecolor for t in y], [m.basecolor for m in mats])

    new = kept(comps["vae"])
    assert new > 0.4, new  # measured: 0.54 (session 4)
    if not (SHIPPED / "bundle.json").is_file():
        return
    shipped = load_bundle(SHIPPED).vae
    mine, theirs = comps["vae"].state_dict(), shipped.state_dict()
    if mine.keys() == theirs.keys() and all(torch.equal(mine[k].half(), theirs[k].half()) for k in mine):
        return  # the shipped model is built on this VAE (session 5 on)
    old = kept(shipped)
    assert new > old + 0.2, (new, old)  # the session-3 VAE: 0.04
