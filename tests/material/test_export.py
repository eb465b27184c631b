import json
import shutil
import subprocess
import zipfile
from pathlib import Path

import pytest
import torch

from controlmat.material.export import export_glb, validate_mtlx, write_exports
from controlmat.material.io import read_material, write_material
from tests.conftest import REPO, random_material


def gltf_validator():
    node = shutil.which("node")
    script = REPO / "tools" / "validate_gltf.mjs"
    if node is None or not (REPO / "node_modules" / "gltf-validator").is_dir():
        pytest.skip("node or the npm package gltf-validator is missing (run `make setup`)")
    return [node, str(script)]


def written(tmp_path, preset="controlmat", opacity=True, formats=("glb", "mtlx", "usda", "zip")):
    m = random_material(opacity=opacity)
    dst = tmp_path / "mat"

    def hook(tmp, files):
        write_exports(m, tmp, files, list(formats), name="mat")

    write_material(m, dst, preset=preset, hook=hook)
    return m, dst


@pytest.mark.parametrize("opacity", [True, False])
def test_glb_passes_the_khronos_validator(tmp_path, opacity):
    cmd = gltf_validator()
    _, dst = written(tmp_path, opacity=opacity, formats=("glb",))
    for f in ("mat.glb", "mat_sphere.glb"):
        out = subprocess.run([*cmd, str(dst / f)], capture_output=True, text=True, timeout=120)
        report = json.loads(out.stdout.strip().splitlines()[-1])
        assert report["numErrors"] == 0, report["messages"]
        assert out.returncode == 0


def test_glb_contents(tmp_path):
    import pygltflib

    m = random_material()
    path = export_glb(m, tmp_path / "m.glb", tile=3)
    g = pygltflib.GLTF2().load_binary(str(path))
    mat = g.materials[0]
    assert mat.alphaMode == "BLEND"  # random opacity
    assert mat.normalTexture.index == 1
    assert mat.pbrMetallicRoughness.metallicRoughnessTexture.index == 2
    assert [im.name for im in g.images] == ["basecolor", "normal", "orm"]
    assert g.samplers[0].wrapS == pygltflib.REPEAT
    # opaque but for noise (a decoded 0.957 here and there): no cut-outs, so no blending
    import dataclasses

    noisy = dataclasses.replace(m, opacity=torch.where(torch.rand_like(m.opacity) < 0.02, 0.957, 1.0))
    g = pygltflib.GLTF2().load_binary(str(export_glb(noisy, tmp_path / "n.glb")))
    assert g.materials[0].alphaMode == "OPAQUE"


@pytest.mark.parametrize("preset", ["controlmat", "polyhaven", "gltf"])
def test_mtlx_validates(tmp_path, preset):
    _, dst = written(tmp_path, preset=preset, formats=("mtlx",))
    ok, message = validate_mtlx(dst / "mat.mtlx")
    assert ok, message
    import MaterialX as mx

    doc = mx.createDocument()
    mx.readFromXmlFile(doc, str(dst / "mat.mtlx"))
    files = {n.getInput("file").getValueString() for n in doc.getNodes() if n.getCategory() == "image"}
    for f in files:
        assert (dst / f).is_file(), f
    assert doc.getMaterialNodes()


@pytest.mark.parametrize("preset", ["controlmat", "polyhaven"])
def test_usda_opens_with_inputs_connected(tmp_path, preset):
    from pxr import Usd, UsdShade

    _, dst = written(tmp_path, preset=preset, formats=("usda",))
    stage = Usd.Stage.Open(str(dst / "mat.usda"))
    assert stage is not None
    surface = UsdShade.Shader(stage.GetPrimAtPath("/Root/Looks/mat/PreviewSurface"))
    assert surface.GetIdAttr().Get() == "UsdPreviewSurface"
    for name in ("diffuseColor", "normal", "roughness", "metallic", "displacement", "opacity"):
        inp = surface.GetInput(name)
        assert inp and inp.HasConnectedSource(), name
        source = inp.GetConnectedSources()[0][0].source
        tex = UsdShade.Shader(source.GetPrim())
        file = tex.GetInput("file").Get().path
        assert (dst / file).resolve().is_file(), file
    binding = UsdShade.MaterialBindingAPI(stage.GetPrimAtPath("/Root/Plane")).ComputeBoundMaterial()[0]
    assert binding.GetPath() == "/Root/Looks/mat"


def test_exports_displace_by_the_relief_the_normals_imply(tmp_path):
    # random_material derives its normals from its height at depth 0.01: the relief the
    # exports and material.json give (the paper's displacement factor, Sec. 6)
    import MaterialX as mx
    from pxr import Usd, UsdShade

    _, dst = written(tmp_path, formats=("mtlx", "usda"))
    doc = json.loads((dst / "material.json").read_text())
    assert doc["height"]["displacement_scale"] == pytest.approx(0.01, rel=1e-4)
    mdoc = mx.createDocument()
    mx.readFromXmlFile(mdoc, str(dst / "mat.mtlx"))
    disp = [n for n in mdoc.getNodes() if n.getCategory() == "displacement"]
    assert len(disp) == 1 and disp[0].getInput("scale").getValue() == pytest.approx(0.01, rel=1e-4)
    stage = Usd.Stage.Open(str(dst / "mat.usda"))
    surface = UsdShade.Shader(stage.GetPrimAtPath("/Root/Looks/mat/PreviewSurface"))
    tex = UsdShade.Shader(surface.GetInput("displacement").GetConnectedSources()[0][0].source.GetPrim())
    assert tex.GetInput("scale").Get()[0] == pytest.approx(0.01, rel=1e-4)


def test_the_relief_is_fitted_once_per_write_and_the_exports_use_material_json_s(tmp_path, monkeypatch):
    from controlmat.material.maps import MaterialMaps

    calls = []
    fit = MaterialMaps.relief

    def counted(self, *args, **kwargs):
        calls.append(1)
        return fit(self, *args, **kwargs)

    monkeypatch.setattr(MaterialMaps, "relief", counted)
    _, dst = written(tmp_path, formats=("mtlx", "usda"))
    assert len(calls) == 1
    # a folder whose material.json records another scale: the exports follow the record
    doc = json.loads((dst / "material.json").read_text())
    doc["height"]["displacement_scale"] = 0.05
    (dst / "material.json").write_text(json.dumps(doc))
    files = {role: entry["file"] for role, entry in doc["maps"].items()}
    write_exports(random_material(), dst, files, ["mtlx"], name="again")
    assert len(calls) == 1
    assert 'value="0.05"' in (dst / "again.mtlx").read_text()


def test_zip_holds_everything(tmp_path):
    _, dst = written(tmp_path)
    with zipfile.ZipFile(dst / "mat.zip") as zf:
        names = {Path(n).name for n in zf.namelist()}
    expected = {p.name for p in dst.iterdir()} - {"mat.zip"}
    assert names == expected
    assert {"basecolor.png", "material.json", "mat.glb", "mat.mtlx", "mat.usda"} <= names


def test_exports_do_not_change_the_maps(tmp_path):
    m, dst = written(tmp_path)
    plain = tmp_path / "plain"
    write_material(m, plain)
    a, b = read_material(dst), read_material(plain)
    for name in ("basecolor", "normal", "roughness"):
        assert (getattr(a, name) == getattr(b, name)).all()
