"""bench/studies/mask_fill.py and inpaint_start.py's per-material, flash-lit rows, run end to
end on a tiny model and a one-material validation folder: each configuration gets its row,
the numbers are finite, and a flash-lit photo is not the environment-lit one."""

import importlib.util
import json
import math
import re
import sys
from pathlib import Path

import pytest
import torch

from controlmat.data.shards import make_material
from controlmat.material.io import write_material
from controlmat.models.bundle import build_bundle, save_bundle

STUDIES = Path(__file__).parents[2] / "bench" / "studies"


def load(name: str):
    sys.path.insert(0, str(STUDIES))
    spec = importlib.util.spec_from_file_location(f"study_{name}", STUDIES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("studies")
    save_bundle(build_bundle("tiny", seed=0).eval(), root / "model")
    _, _, maps, _, _ = make_material(3, 0, 64, categories=("brick",))
    write_material(maps, root / "materials" / "bricks_a")
    (root / "materials" / "bricks_a" / "meta.json").write_text(json.dumps({"category": "bricks",
                                                                           "normal_convention": {"final": "GL"}}))
    (root / "materials" / "val.txt").write_text("bricks_a\n")
    return root


def rows(text: str) -> list[list[str]]:
    return [[c.strip() for c in line.strip("|").split("|")] for line in text.splitlines()
            if line.startswith("| ") and not line.startswith("| configuration")]


def test_mask_fill_prints_a_row_per_configuration(setup, capsys):
    study = load("mask_fill")
    assert study.main([str(setup / "model"), "--materials", str(setup / "materials"), "--size", "64",
                       "--config", "steps=2", "--config", "steps=2,inpaint_start=0.8"]) == 0
    table = rows(capsys.readouterr().out)
    assert [r[0] for r in table] == ["steps=2", "steps=2,inpaint_start=0.8"]
    for r in table:
        numbers = [float(x) for x in re.findall(r"\d+\.\d+", " ".join(r[1:]))]
        assert len(numbers) == 5 and all(math.isfinite(x) and x >= 0 for x in numbers)


def test_inpaint_start_per_material_and_flash(setup, capsys, monkeypatch):
    study = load("inpaint_start")
    shot = []
    real_photo = study.input_photo
    monkeypatch.setattr(study, "input_photo", lambda t, light, fov=None: shot.append((light, fov)) or real_photo(t, light, fov=fov))
    for light in ("env", "flash"):
        assert study.main([str(setup / "model"), "--materials", str(setup / "materials"), "--size", "64",
                           "--starts", "none", "--config", "steps=2", "--per-material", "--input-light", light]) == 0
        out = capsys.readouterr().out
        assert re.search(r"bricks_a \[inpaint_start=none,steps=2\]: seams [\d.]+ / [\d.]+ / [\d.]+, bands", out)
        assert f"lit by {light}" in out
    (env_light, env_fov), (flash_light, flash_fov) = shot
    assert env_fov is None and flash_fov == study.FLASH_FOV
    assert type(flash_light[0]).__name__ == "FlashLight" and type(env_light[0]).__name__ != "FlashLight"
    assert torch.is_tensor(real_photo(study.load_target(setup / "materials" / "bricks_a", 64), flash_light, fov=flash_fov))
