import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from controlmat.cli import main
from controlmat.material.images import read_image
from controlmat.material.io import write_material
from tests.conftest import random_material


@pytest.fixture
def folder(tmp_path):
    write_material(random_material(size=(24, 24)), tmp_path / "m")
    return tmp_path / "m"


@pytest.mark.parametrize("args", [
    ["--light", "flash"], ["--light", "sun", "--rotate", "90"], ["--light", "studio", "--clay"],
    ["--light", "overcast", "--tile", "2", "--size", "32"], ["--sphere", "--size", "32"],
    ["--fov", "50", "--ev", "0", "--tonemap", "reinhard"], ["--light", "sun", "--clay", "--shadows", "--tile", "2"],
])
def test_render_writes_an_image(folder, tmp_path, args):
    out = tmp_path / "out.png"
    assert main(["render", str(folder), "-o", str(out), "--quiet", *args]) == 0
    im = np.asarray(Image.open(out))
    assert im.ndim == 3 and im.shape[2] == 3
    assert im.std() > 1  # not blank
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_shadows_darken_the_hollows_of_a_clay_render(tmp_path):
    from tests.render.test_occlusion import pits

    write_material(pits(size=32), tmp_path / "pit")
    for name, extra in (("plain", []), ("shadows", ["--shadows"])):
        assert main(["render", str(tmp_path / "pit"), "-o", str(tmp_path / f"{name}.exr"), "--quiet", "--clay",
                     "--light", "overcast", *extra]) == 0
    plain, shadows = (read_image(tmp_path / f"{n}.exr").pixels.mean(-1) for n in ("plain", "shadows"))
    assert shadows[16, 16] < 0.9 * plain[16, 16] and abs(shadows[1, 1] - plain[1, 1]) < 0.02 * plain[1, 1]


def test_render_hdr_exr(folder, tmp_path):
    out = tmp_path / "out.exr"
    assert main(["render", str(folder), "-o", str(out), "--quiet", "--light", "sun"]) == 0
    img = read_image(out)
    assert img.bits == 32 and img.pixels.shape == (24, 24, 3) and img.pixels.max() > 0


def test_render_bad_input(folder, tmp_path):
    def run(*args):
        return subprocess.run([sys.executable, "-m", "controlmat.cli", "render", *args],
                              capture_output=True, text=True, timeout=120)

    r = run(str(folder), "-o", str(tmp_path / "x.gif"))
    assert r.returncode == 2 and "must be .png" in r.stderr
    r = run(str(folder), "-o", str(tmp_path / "x.png"), "--light", str(tmp_path / "missing.hdr"))
    assert r.returncode == 2 and "missing.hdr" in r.stderr
    r = run(str(folder), "-o", str(tmp_path / "x.png"), "--light", "moonlight")
    assert r.returncode == 2 and "unknown light" in r.stderr
    r = run(str(folder), "-o", str(tmp_path / "x.png"), "--size", "3")
    assert r.returncode == 2 and "--size" in r.stderr
    r = run(str(folder), "-o", str(tmp_path / "x.png"), "--sphere", "--shadows")
    assert r.returncode == 2 and "plane only" in r.stderr
    assert not (tmp_path / "x.png").exists()
