"""The real materials of ../shared/data load with the convention their meta.json states,
and `controlmat info` / `controlmat convert` work on every one of them."""

import json

import pytest
import torch

from controlmat.cli import main
from controlmat.material.io import read_material
from controlmat.material.maps import flip_green, measure_normal_convention


def materials(shared_data):
    return sorted(p for p in (shared_data / "materials").iterdir() if (p / "meta.json").exists())


@pytest.mark.shared
def test_real_materials_load_with_their_convention(shared_data):
    for folder in materials(shared_data):
        meta = json.loads((folder / "meta.json").read_text())
        convention = meta["normal_convention"]["final"].lower()
        m = read_material(folder, normal=convention)
        assert m.meta["source"]["normal_convention"] == convention
        w, h = meta["files"]["basecolor"]["width"], meta["files"]["basecolor"]["height"]
        assert m.shape == (h, w), folder.name
        # After conversion to GL, the normals read as GL where the measurement is decisive,
        # and the stored file measures as the convention the metadata states.
        measured = measure_normal_convention(m.normal)
        stored = measure_normal_convention(m.normal if convention == "gl" else flip_green(m.normal))
        assert measured["verdict"] in ("gl", "unsure"), (folder.name, measured)
        assert stored["verdict"] in (convention, "unsure"), (folder.name, stored)
        assert torch.isfinite(m.to_tensor()).all()


@pytest.mark.shared
@pytest.mark.slow
def test_info_and_convert_on_every_real_material(shared_data, tmp_path, capsys):
    for folder in materials(shared_data):
        meta = json.loads((folder / "meta.json").read_text())
        convention = meta["normal_convention"]["final"].lower()
        assert main(["info", str(folder), "--normal", convention]) == 0, folder.name
        out = capsys.readouterr().out
        assert "basecolor" in out
        dst = tmp_path / folder.name
        assert main(["convert", str(folder), str(dst), "--normal", convention, "--quiet"]) == 0
        src, back = read_material(folder, normal=convention), read_material(dst)
        assert back.meta["source"]["preset"] == "controlmat"
        for name in ("basecolor", "roughness", "metallic", "opacity"):
            assert torch.equal(getattr(src, name), getattr(back, name)), (folder.name, name)
        # DX sources are flipped to GL on write: equal up to float rounding of 1 - 2g.
        torch.testing.assert_close(src.normal, back.normal, atol=1e-6, rtol=0, msg=folder.name)


@pytest.mark.shared
def test_normal_auto_agrees_with_the_stated_convention(shared_data):
    for folder in materials(shared_data):
        meta = json.loads((folder / "meta.json").read_text())
        m = read_material(folder, normal="auto")
        assert m.meta["source"]["normal_convention"] == meta["normal_convention"]["final"].lower(), folder.name
