"""The Blender add-on, in Debian's `blender` run headless: the zip that `make blender-addon`
builds installs, loads a material folder made by the project onto a sphere with the right
nodes, links, colour spaces and displacement scale, and renders non-degenerate pixels with
Cycles on the CPU (tests/blender/check_addon.py). Skips, saying so, where Blender is not
installed, except under CI (CI=1), where .ci/run installs it and its absence fails. The
panel's capture runs too (its command line with the tiny model, then the material), without
the modal loop, which background mode has not."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def blender() -> str:
    path = shutil.which("blender")
    if path is None:
        if os.environ.get("CI"):
            pytest.fail("under CI the Blender test must run: install Debian's `blender`")
        pytest.skip("Blender is not installed (Debian's `blender` package; .ci/run installs it)")
    return path


def test_addon_builds_installs_and_renders_a_material(blender, tmp_path):
    from controlmat.material.io import write_material
    from controlmat.material.maps import MaterialMaps

    sys.path.insert(0, str(ROOT / "blender"))
    from build import build

    addon = build(tmp_path / "controlmat_blender.zip")
    g = torch.Generator().manual_seed(0)
    yy, xx = torch.meshgrid(torch.linspace(0, 6.28, 128), torch.linspace(0, 6.28, 128), indexing="ij")
    height = (0.5 + 0.25 * torch.sin(3 * xx) * torch.cos(2 * yy))[None]
    basecolor = torch.stack([0.6 + 0.2 * torch.sin(xx), 0.35 + 0.1 * torch.cos(yy), 0.2 + 0.05 * torch.rand(128, 128, generator=g)])
    maps = MaterialMaps.from_maps(basecolor.clamp(0, 1), height=height, roughness=torch.full((1, 128, 128), 0.6))
    folder = tmp_path / "bricks"
    write_material(maps, folder)
    scale = json.loads((folder / "material.json").read_text())["height"]["displacement_scale"]
    out = tmp_path / "render.png"
    from controlmat.models.bundle import build_bundle, save_bundle
    from tests.test_pipeline import write_photo

    model = save_bundle(build_bundle("tiny", seed=0), tmp_path / "tiny")
    photo = write_photo(tmp_path / "wall.png")
    exe = Path(sys.executable).with_name("controlmat")
    r = subprocess.run([blender, "-b", "--factory-startup", "--python-exit-code", "1", "--python",
                        str(ROOT / "tests" / "blender" / "check_addon.py"), "--", str(addon), str(folder), str(out),
                        str(scale), "64", str(exe), str(model), str(photo)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, (r.stdout[-3000:], r.stderr[-3000:])
    assert "add-on check passed" in r.stdout and out.is_file()
    art = ROOT / "test-artifacts" / "blender"
    art.mkdir(parents=True, exist_ok=True)
    shutil.copy(out, art / "sphere.png")
