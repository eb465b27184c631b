"""`--even-light` in a capture (pipeline, material.lighting): the capture of a photo evened is
the capture of the evened photo, what was done is recorded, the option is a recommendation
of the model's and a flag, and a bad value is refused."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest
import torch

from controlmat.errors import InputError
from controlmat.material.lighting import AUTO_UNEVENNESS, even_lighting
from controlmat.models.bundle import build_bundle, load_bundle, save_bundle
from controlmat.pipeline import SamplingOptions, capture, model_defaults


@pytest.fixture(scope="module")
def bundle():
    return build_bundle("tiny", seed=0).eval()


def _flash_photo(seed: int = 3, s: int = 64) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    y, x = torch.meshgrid(torch.linspace(-1, 1, s), torch.linspace(-1, 1, s), indexing="ij")
    light = 0.3 + 2.5 * torch.exp(-(x**2 + y**2) / 0.4)
    return ((0.05 + 0.2 * torch.rand(3, s, s, generator=g)) * light).clamp(0, 1) ** (1 / 2.2)


def test_an_evened_capture_is_the_capture_of_the_evened_photo(bundle):
    photo = _flash_photo()
    opts = SamplingOptions(size=(64, 64), steps=2, seed=0, guidance=1.0, colour="mean")
    evened = capture(photo, bundle, replace(opts, even_light="on"))[0]
    want = capture(even_lighting(photo), bundle, replace(opts, even_light="off"))[0]
    torch.testing.assert_close(evened.maps.to_tensor(), want.maps.to_tensor())  # the colour anchoring too
    assert evened.meta["light"]["evened"] is True and evened.meta["light"]["mode"] == "on"
    assert evened.meta["options"]["even_light"] == "on"
    plain = capture(photo, bundle, opts)[0]  # the tiny model recommends nothing: off
    assert plain.meta["light"] == {"mode": "off", "unevenness": evened.meta["light"]["unevenness"], "evened": False}
    assert not torch.equal(plain.maps.basecolor, evened.maps.basecolor)


def test_auto_is_a_recommendation_for_captures_and_a_bad_mode_is_refused(bundle, tmp_path):
    import numpy as np
    from PIL import Image

    from controlmat.cli import main

    save_bundle(bundle, tmp_path / "m")
    doc = json.loads((tmp_path / "m" / "bundle.json").read_text())
    doc.setdefault("sampling", {})["even_light"] = "auto"
    (tmp_path / "m" / "bundle.json").write_text(json.dumps(doc))
    b = load_bundle(tmp_path / "m")
    assert model_defaults(SamplingOptions(), b).even_light == "auto"
    assert model_defaults(SamplingOptions(), b, photo=False).even_light == "off"  # a generation has no photo
    assert model_defaults(SamplingOptions(even_light="off"), b).even_light == "off"
    with pytest.raises(InputError, match="--even-light"):
        SamplingOptions(even_light="sometimes").check()
    photo = (_flash_photo().permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
    Image.fromarray(photo).save(tmp_path / "p.png")
    args = ["capture", str(tmp_path / "p.png"), "--model", str(tmp_path / "m"), "--size", "64", "--steps", "1",
            "--seed", "0"]
    assert main([*args, "-o", str(tmp_path / "out")]) == 0
    light = json.loads(next((tmp_path / "out").glob("*/material.json")).read_text())["generation"]["light"]
    assert light["mode"] == "auto" and light["evened"] is True and light["unevenness"] >= AUTO_UNEVENNESS
    with pytest.raises(SystemExit) as e:
        main([*args, "-o", str(tmp_path / "bad"), "--even-light", "sometimes"])
    assert e.value.code == 2 and not (tmp_path / "bad").exists()
