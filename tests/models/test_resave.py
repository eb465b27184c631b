"""export-model MODEL (an exported model, no --vae): the same networks and records with other
recommended sampling or another card, as a sampling chosen on the validation materials
ships without retraining."""

from __future__ import annotations

import json

import torch

from controlmat.cli import main
from controlmat.models.bundle import build_bundle, load_bundle, save_bundle
from controlmat.models.estimator import EstimatorConfig
from controlmat.models.presets import PRESETS


def test_an_exported_model_is_saved_again_with_new_recommendations(tmp_path, capsys):
    b = build_bundle("tiny", seed=0, estimator=EstimatorConfig.for_preset(PRESETS["tiny"])).eval()
    save_bundle(b, tmp_path / "m", sampling={"start": 0.6, "guidance": 1.0}, training={"note": "kept"})
    card = tmp_path / "card.md"
    card.write_text("# a new card\n")
    out = tmp_path / "m2"
    assert main(["export-model", str(tmp_path / "m"), "-o", str(out), "--quiet", "--start", "0.2", "--estimate-blend",
                 "0.5", "--init", "estimator", "--tileable-sampling", "start=0.6,estimate_blend=0",
                 "--relief", "0.8", "--roughness-strength", "0.6", "--estimate-maps", "height=1",
                 "--no-metal-floor", "--card", str(card)]) == 0
    a, c = load_bundle(tmp_path / "m"), load_bundle(out)  # the hashes, the card's included, check out
    for name in ("vae", "unet", "controlnet", "encoder", "prior", "estimator"):
        sa, sc = getattr(a, name).state_dict(), getattr(c, name).state_dict()
        assert all(torch.equal(sa[k].half(), sc[k].half()) for k in sa), name
    rec = c.info["sampling"]
    assert rec["start"] == 0.2 and rec["guidance"] == 1.0 and rec["estimate_blend"] == 0.5 and rec["init"] == "estimator"
    assert rec["tileable"] == {"start": 0.6, "estimate_blend": 0.0}
    assert rec["relief"] == 0.8 and rec["roughness_strength"] == 0.6 and rec["estimate_maps"] == {"height": 1.0}
    assert rec["metal_floor"] is False
    assert c.info["training"] == {"note": "kept"} and (out / "README.md").read_text() == "# a new card\n"
    assert json.loads((out / "bundle.json").read_text())["files"]["README.md"]
    # nothing to change, or the model itself as the destination: refused, nothing written
    assert main(["export-model", str(tmp_path / "m"), "-o", str(tmp_path / "m3")]) == 2
    assert "give what changes" in capsys.readouterr().err and not (tmp_path / "m3").exists()
    assert main(["export-model", str(tmp_path / "m"), "-o", str(tmp_path / "m"), "--start", "0.3"]) == 2
    assert "the model itself" in capsys.readouterr().err
    assert main(["export-model", str(tmp_path / "m"), "-o", str(tmp_path / "m4"), "--relief", "1.5"]) == 2
    assert "--relief must be between" in capsys.readouterr().err and not (tmp_path / "m4").exists()
