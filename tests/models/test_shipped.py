"""The model shipped inside the package: present, verified by hash, small enough, and able
to capture and generate tileable materials."""

from __future__ import annotations

import pytest
import torch

from controlmat.models.shipped import SHIPPED

pytestmark = pytest.mark.skipif(not (SHIPPED / "bundle.json").is_file(), reason="no model is shipped in this checkout")


def test_shipped_bundle_is_verified_and_small():
    from controlmat.models.bundle import verify_bundle

    doc = verify_bundle(SHIPPED)
    assert doc["dtype"] == "float16" and doc["preset"] == "small"
    assert set(doc["components"]) >= {"vae", "unet", "controlnet", "encoder", "prior"}
    total = sum(p.stat().st_size for p in SHIPPED.rglob("*") if p.is_file())
    assert total <= 60 * 1024 * 1024, f"{total / 2**20:.1f} MB"
    assert doc["training"]["steps"]["controlnet"] > 0
    assert (SHIPPED / "README.md").is_file() and "undertrained" in (SHIPPED / "README.md").read_text()


def test_shipped_model_captures_a_tileable_material():
    from controlmat.eval.metrics import seam_score
    from controlmat.models.bundle import load_bundle
    from controlmat.pipeline import SamplingOptions, capture

    b = load_bundle(SHIPPED).channels_last()
    g = torch.Generator().manual_seed(0)
    photo = torch.rand(3, 128, 128, generator=g) * 0.3 + 0.4
    r = capture(photo, b, SamplingOptions(size=(128, 128), steps=4, seed=0, tileable=True))[0]
    m = r.maps
    for name in ("basecolor", "normal", "height", "roughness", "metallic"):
        assert torch.isfinite(getattr(m, name)).all(), name
    assert seam_score(m.basecolor) < 1.5
