import json
import subprocess
import sys

import pytest
import torch

from controlmat.cli import main
from controlmat.material.io import write_material
from tests.conftest import random_material


def run(*args):
    return subprocess.run([sys.executable, "-m", "controlmat.cli", *args], capture_output=True,
                          text=True, timeout=300)


def test_info_text_and_json(tmp_path, capsys):
    write_material(random_material(), tmp_path / "m")
    assert main(["info", str(tmp_path / "m")]) == 0
    out = capsys.readouterr().out
    assert "preset      controlmat" in out and "basecolor" in out and "normals" in out
    assert main(["info", "--json", str(tmp_path / "m")]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["resolution"] == [48, 32] and d["preset"] == "controlmat"
    assert d["normal_convention"] == "gl"
    assert set(d["seam_scores"]) >= {"basecolor", "roughness"}
    assert set(d["band_sharpness"]) == set(d["seam_scores"])
    assert all(0.8 < v < 1.2 for v in d["band_sharpness"].values())  # random maps: the band as sharp as the rest


def test_info_warns_about_a_blurred_tile_border(tmp_path, capsys):
    import dataclasses

    import torch.nn.functional as F

    m = random_material(size=(64, 64))
    blurred = F.avg_pool2d(m.basecolor[None], 9, stride=1, padding=4, count_include_pad=False)[0]
    band = torch.ones(1, 64, 64, dtype=torch.bool)
    band[:, 4:-4, 4:-4] = False
    write_material(dataclasses.replace(m, basecolor=torch.where(band, blurred, m.basecolor)), tmp_path / "m")
    assert main(["info", str(tmp_path / "m")]) == 0
    out = capsys.readouterr().out
    assert "basecolor: the band along the tile border is blurred" in out and "border band" in out


def test_info_scores_no_tiling_on_a_map_one_step_from_constant(tmp_path, capsys):
    # an opacity of 255 with a few pixels at 254 (as a capture's snapped opacity can be): its
    # band "sharpness" would be quantisation noise, and no warning may come of it
    m = random_material(size=(64, 64))
    opacity = torch.ones(1, 64, 64)
    opacity[0, 30, 2:5] = 254 / 255
    m.opacity = opacity
    write_material(m, tmp_path / "m")
    assert main(["info", "--json", str(tmp_path / "m")]) == 0
    d = json.loads(capsys.readouterr().out)
    assert "opacity" not in d["band_sharpness"] and "opacity" not in d["seam_scores"]
    assert "basecolor" in d["band_sharpness"] and not any(w.startswith("opacity") for w in d["warnings"])


def test_info_warns_about_edges_that_do_not_tile(tmp_path, capsys):
    import torch

    m = random_material(size=(64, 64))
    ramp = torch.linspace(0, 1, 64).view(1, 1, 64).expand(1, 64, 64).contiguous()
    m.roughness = ramp  # 0 at the left edge, 1 at the right: a seam when tiled
    write_material(m, tmp_path / "m")
    main(["info", str(tmp_path / "m")])
    assert "roughness: edges do not tile" in capsys.readouterr().out


def test_info_warns_about_a_depth_map_given_as_height(tmp_path, capsys):
    m = random_material(size=(64, 64))  # its normals are made from its height
    write_material(m, tmp_path / "up")
    m.height = 1.0 - m.height  # a depth map: dark = high
    write_material(m, tmp_path / "depth")
    assert main(["info", "--json", str(tmp_path / "up")]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["height_normal_agreement"] > 0.9
    assert not any("depth map" in w for w in d["warnings"])
    assert main(["info", str(tmp_path / "depth")]) == 0
    assert "height.png: its slopes run against the normal map's" in capsys.readouterr().out


def test_convert_with_exports(tmp_path):
    write_material(random_material(), tmp_path / "src")
    r = run("convert", str(tmp_path / "src"), str(tmp_path / "dst"), "--preset", "ambientcg",
            "--out-normal", "dx", "--bits", "16", "--export", "glb,mtlx,usda,zip")
    assert r.returncode == 0, r.stderr
    names = {p.name for p in (tmp_path / "dst").iterdir()}
    assert {"dst_Color.png", "dst_NormalDX.png", "dst.glb", "dst.mtlx", "dst.usda", "dst.zip",
            "material.json"} <= names


def test_bad_input_exit_codes(tmp_path):
    r = run("info", str(tmp_path / "nowhere"))
    assert r.returncode == 2 and "no such folder" in r.stderr and "Traceback" not in r.stderr
    write_material(random_material(), tmp_path / "src")
    (tmp_path / "dst").mkdir()
    r = run("convert", str(tmp_path / "src"), str(tmp_path / "dst"))
    assert r.returncode == 2 and "--overwrite" in r.stderr
    r = run("convert", str(tmp_path / "src"), str(tmp_path / "d2"), "--export", "fbx")
    assert r.returncode == 2 and "unknown export format" in r.stderr
    assert not (tmp_path / "d2").exists()


def test_debug_shows_tracebacks(tmp_path):
    r = run("--debug", "info", str(tmp_path / "nowhere"))
    assert r.returncode != 0 and "Traceback" in r.stderr


def test_demo_runs(tmp_path):
    from controlmat.models.shipped import SHIPPED

    r = run("demo", "-o", str(tmp_path), "--size", "128", "--steps", "10")
    assert r.returncode == 0, r.stderr
    truth = {p.name for p in (tmp_path / "demo_bricks_truth").iterdir()}
    assert {"basecolor.png", "normal.png", "height.png", "material.json"} <= truth
    if (SHIPPED / "bundle.json").is_file():  # the captured material, from the rendered photo
        names = {p.name for p in (tmp_path / "demo_bricks").iterdir()}
        assert {"basecolor.png", "normal.png", "height.png", "material.json", "demo_bricks.glb"} <= names
        assert (tmp_path / "demo_photo.png").is_file()
        assert "RMSE against the ground truth" in r.stdout


def test_demo_without_a_shipped_model_writes_the_procedural_material(tmp_path, monkeypatch, capsys):
    from controlmat import demo

    monkeypatch.setattr("controlmat.models.shipped.SHIPPED", tmp_path / "no-model")
    assert demo.run(tmp_path / "out", 64, 17) == 0
    assert (tmp_path / "out" / "demo_bricks_truth" / "basecolor.png").is_file()
    assert not (tmp_path / "out" / "demo_bricks").exists()
    assert "No trained model is shipped" in capsys.readouterr().out


@pytest.mark.parametrize("argv", [["--version"], ["info", "--help"], ["convert", "--help"]])
def test_help_and_version(argv):
    r = run(*argv)
    assert r.returncode == 0 and r.stdout


def test_help_imports_no_torch():
    """`controlmat --help` and each command's --help build the parser without torch (it takes
    seconds to import): the package, the CLI module and the parser stay light."""
    code = "import sys; from controlmat.cli import build_parser; build_parser(); print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "False", out.stderr
    for cmd in ([], ["capture"], ["train"], ["eval"]):
        r = subprocess.run([sys.executable, "-m", "controlmat.cli", *cmd, "--help"], capture_output=True, text=True,
                           timeout=120)
        assert r.returncode == 0 and "usage: controlmat" in r.stdout, (cmd, r.stderr)


def test_every_command_and_flag_is_in_the_reference():
    """docs/cli.md names every command and every flag the parser has."""
    import argparse
    from pathlib import Path

    from controlmat.cli import build_parser

    text = (Path(__file__).resolve().parents[1] / "docs" / "cli.md").read_text()
    missing = []

    def walk(parser: argparse.ArgumentParser, prefix: str) -> None:
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    if f"controlmat {prefix}{name}" not in text:
                        missing.append(f"command `{prefix}{name}`")
                    walk(sub, f"{prefix}{name} ")
            names = [f for f in action.option_strings if f.startswith("--") or f == "-o"]
            if names and "--help" not in names and not any(f in text for f in names):
                missing.append(f"{prefix or '(global) '}{names[0]}")

    walk(build_parser(), "")
    assert not missing, "docs/cli.md lacks: " + ", ".join(missing)
