"""Exports of a written material: glTF 2.0 binary, MaterialX, USD and a zip.

- :func:`export_glb`: a self-contained .glb (images embedded) of a tiled plane or a
  sphere; ORM packed (R occlusion = 1, G roughness, B metallic), OpenGL normals (glTF's
  convention), opacity in the basecolor's alpha.
- :func:`export_mtlx`: a MaterialX document (``standard_surface`` + ``surfacematerial``
  with a height displacement) referencing the PNG maps beside it.
- :func:`export_usda`: a USD stage with a ``UsdPreviewSurface`` material bound to a plane,
  its texture inputs connected to ``UsdUVTexture`` readers of the PNG maps beside it.
- :func:`export_zip`: every file of the material folder in one zip.

The MaterialX and USD files are written with the MaterialX and OpenUSD libraries
themselves (packages ``materialx`` and ``usd-core``), so they follow the current schemas.
"""

from __future__ import annotations

import io
import math
import zipfile
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from controlmat.choices import EXPORT_FORMATS, parse_exports  # noqa: F401 (re-exported)
from controlmat.errors import InputError
from controlmat.material.io import pack_arm, read_material_json
from controlmat.material.maps import DEFAULT_DEPTH, MaterialMaps, has_cutouts


# --------------------------------------------------------------------------- glTF
def _png_bytes(t: torch.Tensor) -> bytes:
    arr = np.rint(t.detach().cpu().float().clamp(0, 1).numpy().transpose(1, 2, 0) * 255).astype(np.uint8)
    buf = io.BytesIO()
    Image.fromarray(arr[..., 0] if arr.shape[2] == 1 else arr).save(buf, format="PNG")
    return buf.getvalue()


def plane_mesh(aspect: float = 1.0, tile: int = 1):
    """A quad facing +Z, 1 unit wide and ``aspect`` (height/width) tall, UVs repeating
    ``tile`` times; glTF UV origin is the top-left of the image."""
    w, h = 0.5, 0.5 * aspect
    pos = np.array([[-w, -h, 0], [w, -h, 0], [w, h, 0], [-w, h, 0]], np.float32)
    nrm = np.tile(np.array([[0, 0, 1]], np.float32), (4, 1))
    tan = np.tile(np.array([[1, 0, 0, 1]], np.float32), (4, 1))
    uv = np.array([[0, tile], [tile, tile], [tile, 0], [0, 0]], np.float32)
    idx = np.array([0, 1, 2, 0, 2, 3], np.uint32)
    return pos, nrm, tan, uv, idx


def sphere_mesh(segments: int = 64, rings: int = 32, tile: int = 1):
    """A UV sphere of radius 0.5; u follows longitude (``tile`` repeats around it)."""
    theta = np.linspace(0, math.pi, rings + 1)  # from the top
    phi = np.linspace(0, 2 * math.pi, segments + 1)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    n = np.stack([np.sin(t) * np.sin(p), np.cos(t), np.sin(t) * np.cos(p)], -1).reshape(-1, 3)
    tangent = np.stack([np.cos(p), np.zeros_like(p), -np.sin(p)], -1).reshape(-1, 3)
    tan = np.concatenate([tangent, np.ones((len(tangent), 1))], 1)
    uv = np.stack([p / (2 * math.pi) * tile, t / math.pi * tile / 2], -1).reshape(-1, 2)
    idx = []
    for r in range(rings):
        for s in range(segments):
            a, b = r * (segments + 1) + s, (r + 1) * (segments + 1) + s
            idx += [a, b, a + 1, a + 1, b, b + 1]
    return ((n * 0.5).astype(np.float32), n.astype(np.float32), tan.astype(np.float32),
            uv.astype(np.float32), np.array(idx, np.uint32))


def export_glb(maps: MaterialMaps, path: str | Path, *, shape: str = "plane", tile: int = 1,
               name: str = "material") -> Path:
    """Write a glTF 2.0 binary of a plane or a sphere with the material (images embedded)."""
    import pygltflib as g

    if shape not in ("plane", "sphere"):
        raise InputError(f"glb shape must be 'plane' or 'sphere', got {shape!r}")
    h, w = maps.shape
    pos, nrm, tan, uv, idx = plane_mesh(h / w, tile) if shape == "plane" else sphere_mesh(tile=tile)
    opaque = not has_cutouts(maps.opacity)  # noise below 1 is no reason to blend
    base = maps.basecolor if opaque else torch.cat([maps.basecolor, maps.opacity], dim=0)
    orm = pack_arm(torch.ones_like(maps.roughness), maps.roughness, maps.metallic)
    images = [_png_bytes(base), _png_bytes(maps.normal * 0.5 + 0.5), _png_bytes(orm)]

    blob = bytearray()
    views, accessors = [], []

    def add_view(data: bytes, target=None) -> int:
        while len(blob) % 4:
            blob.append(0)
        views.append(g.BufferView(buffer=0, byteOffset=len(blob), byteLength=len(data), target=target))
        blob.extend(data)
        return len(views) - 1

    def add_accessor(arr: np.ndarray, kind: str, target, minmax: bool = False) -> int:
        comp = g.UNSIGNED_INT if arr.dtype == np.uint32 else g.FLOAT
        view = add_view(arr.tobytes(), target)
        acc = g.Accessor(bufferView=view, componentType=comp, count=len(arr), type=kind)
        if minmax:
            acc.min, acc.max = arr.min(0).tolist(), arr.max(0).tolist()
        accessors.append(acc)
        return len(accessors) - 1

    a_pos = add_accessor(pos, g.VEC3, g.ARRAY_BUFFER, minmax=True)
    a_nrm = add_accessor(nrm, g.VEC3, g.ARRAY_BUFFER)
    a_tan = add_accessor(tan, g.VEC4, g.ARRAY_BUFFER)
    a_uv = add_accessor(uv, g.VEC2, g.ARRAY_BUFFER)
    a_idx = add_accessor(idx, g.SCALAR, g.ELEMENT_ARRAY_BUFFER)
    image_views = [add_view(b) for b in images]
    while len(blob) % 4:
        blob.append(0)

    if opaque:
        alpha_mode = g.OPAQUE
    else:
        binary = bool(((maps.opacity == 0) | (maps.opacity == 1)).all())
        alpha_mode = g.MASK if binary else g.BLEND
    material = g.Material(
        name=name,
        pbrMetallicRoughness=g.PbrMetallicRoughness(
            baseColorTexture=g.TextureInfo(index=0), metallicRoughnessTexture=g.TextureInfo(index=2),
            metallicFactor=1.0, roughnessFactor=1.0,
        ),
        normalTexture=g.NormalMaterialTexture(index=1),
        alphaMode=alpha_mode,
    )
    gltf = g.GLTF2(
        asset=g.Asset(generator="controlmat", version="2.0"),
        scene=0,
        scenes=[g.Scene(nodes=[0])],
        nodes=[g.Node(mesh=0, name=shape)],
        meshes=[g.Mesh(name=shape, primitives=[g.Primitive(
            attributes=g.Attributes(POSITION=a_pos, NORMAL=a_nrm, TANGENT=a_tan, TEXCOORD_0=a_uv),
            indices=a_idx, material=0)])],
        materials=[material],
        samplers=[g.Sampler(magFilter=g.LINEAR, minFilter=g.LINEAR_MIPMAP_LINEAR,
                            wrapS=g.REPEAT, wrapT=g.REPEAT)],
        textures=[g.Texture(source=i, sampler=0) for i in range(3)],
        images=[g.Image(bufferView=v, mimeType="image/png", name=n)
                for v, n in zip(image_views, ["basecolor", "normal", "orm"], strict=True)],
        accessors=accessors,
        bufferViews=views,
        buffers=[g.Buffer(byteLength=len(blob))],
    )
    gltf.set_binary_blob(bytes(blob))
    path = Path(path)
    gltf.save_binary(str(path))
    return path


# --------------------------------------------------------------------------- MaterialX
def _channel_sources(files: dict[str, str]) -> dict[str, tuple[str, int]]:
    """Where each scalar map lives in the written files: name -> (file, channel index)."""
    out = {}
    for name, packed_channel in (("roughness", 1), ("metallic", 2)):
        if name in files:
            out[name] = (files[name], 0)
        elif "arm" in files:
            out[name] = (files["arm"], packed_channel)
    for name in ("height", "opacity"):
        if name in files:
            out[name] = (files[name], 0)
    return out


def _normal_file(files: dict[str, str]) -> str:
    for role in ("normal", "normal_gl", "normal_dx"):
        if role in files:
            return files[role]
    raise ValueError("no normal map among the written files")


def export_mtlx(files: dict[str, str], path: str | Path, *, name: str = "material",
                normal: str = "gl", depth: float = DEFAULT_DEPTH) -> Path:
    """Write a MaterialX document referencing the map files (names relative to ``path``)."""
    import MaterialX as mx

    doc = mx.createDocument()
    ident = mx.createValidName(name)
    scalars = _channel_sources(files)

    def image(node_name: str, file: str, kind: str, colorspace: str | None = None):
        node = doc.addNode("image", f"{node_name}_{ident}", kind)
        inp = node.addInput("file", "filename")
        inp.setValueString(file)
        if colorspace:
            inp.setColorSpace(colorspace)
        node.addInput("uaddressmode", "string").setValueString("periodic")
        node.addInput("vaddressmode", "string").setValueString("periodic")
        return node

    def scalar(map_name: str):
        file, channel = scalars[map_name]
        if channel == 0:
            return image(map_name, file, "float")
        packed = image(f"{map_name}_packed", file, "color3")
        ext = doc.addNode("extract", f"{map_name}_{ident}", "float")
        ext.addInput("in", "color3").setConnectedNode(packed)
        ext.addInput("index", "integer").setValue(channel)
        return ext

    surface = doc.addNode("standard_surface", f"SR_{ident}", "surfaceshader")
    surface.addInput("base", "float").setValue(1.0)
    base = image("basecolor", files["basecolor"], "color3", "srgb_texture")
    surface.addInput("base_color", "color3").setConnectedNode(base)
    surface.addInput("specular_roughness", "float").setConnectedNode(scalar("roughness"))
    surface.addInput("metalness", "float").setConnectedNode(scalar("metallic"))
    nimg = image("normal", _normal_file(files), "vector3")
    if normal == "dx":
        flip = doc.addNode("multiply", f"normal_flip_{ident}", "vector3")
        flip.addInput("in1", "vector3").setConnectedNode(nimg)
        flip.addInput("in2", "vector3").setValueString("1, -1, 1")
        nimg = flip
    nmap = doc.addNode("normalmap", f"normalmap_{ident}", "vector3")
    nmap.addInput("in", "vector3").setConnectedNode(nimg)
    surface.addInput("normal", "vector3").setConnectedNode(nmap)
    if "opacity" in scalars:
        op = scalar("opacity")
        conv = doc.addNode("convert", f"opacity_color_{ident}", "color3")
        conv.addInput("in", "float").setConnectedNode(op)
        surface.addInput("opacity", "color3").setConnectedNode(conv)
    material = doc.addMaterialNode(f"M_{ident}", surface)
    if "height" in scalars:
        disp = doc.addNode("displacement", f"displacement_{ident}", "displacementshader")
        disp.addInput("displacement", "float").setConnectedNode(scalar("height"))
        disp.addInput("scale", "float").setValue(depth)
        material.addInput("displacementshader", "displacementshader").setConnectedNode(disp)
    path = Path(path)
    mx.writeToXmlFile(doc, str(path))
    return path


def validate_mtlx(path: str | Path) -> tuple[bool, str]:
    """Load a .mtlx with the standard libraries and run MaterialX's ``validate()``."""
    import MaterialX as mx

    doc = mx.createDocument()
    mx.readFromXmlFile(doc, str(path))
    lib = mx.createDocument()
    mx.loadLibraries(mx.getDefaultDataLibraryFolders(), mx.getDefaultDataSearchPath(), lib)
    doc.setDataLibrary(lib)
    ok, message = doc.validate()
    return ok, message


# --------------------------------------------------------------------------- USD
def export_usda(files: dict[str, str], path: str | Path, *, name: str = "material",
                normal: str = "gl", aspect: float = 1.0, depth: float = DEFAULT_DEPTH) -> Path:
    """Write a USD stage: /Root/Plane bound to /Root/Looks/<name>, a UsdPreviewSurface whose
    inputs read the map files through UsdUVTexture."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, Vt

    path = Path(path)
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    root = UsdGeom.Xform.Define(stage, "/Root")
    stage.SetDefaultPrim(root.GetPrim())

    mesh = UsdGeom.Mesh.Define(stage, "/Root/Plane")
    h = 0.5 * aspect
    mesh.CreatePointsAttr([(-0.5, -h, 0), (0.5, -h, 0), (0.5, h, 0), (-0.5, h, 0)])
    mesh.CreateFaceVertexCountsAttr([4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    mesh.CreateNormalsAttr([(0, 0, 1)] * 4)
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    mesh.CreateExtentAttr([(-0.5, -h, 0), (0.5, h, 0)])
    st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                 UsdGeom.Tokens.vertex)
    st.Set(Vt.Vec2fArray([(0, 0), (1, 0), (1, 1), (0, 1)]))  # USD: v up, image row 0 at v=1

    ident = Sdf.Path.MakeValidIdentifier if hasattr(Sdf.Path, "MakeValidIdentifier") else None
    mat_name = ident(name) if ident else "".join(c if c.isalnum() else "_" for c in name) or "material"
    if mat_name[0].isdigit():
        mat_name = "_" + mat_name
    mat_path = f"/Root/Looks/{mat_name}"
    UsdGeom.Scope.Define(stage, "/Root/Looks")
    material = UsdShade.Material.Define(stage, mat_path)
    surface = UsdShade.Shader.Define(stage, f"{mat_path}/PreviewSurface")
    surface.CreateIdAttr("UsdPreviewSurface")
    material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    reader = UsdShade.Shader.Define(stage, f"{mat_path}/stReader")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
    st_out = reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)

    def texture(tex_name: str, file: str, colorspace: str, scale=None, bias=None):
        tex = UsdShade.Shader.Define(stage, f"{mat_path}/{tex_name}")
        tex.CreateIdAttr("UsdUVTexture")
        tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(f"./{file}"))
        tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(st_out)
        tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set("repeat")
        tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set("repeat")
        tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(colorspace)
        if scale is not None:
            tex.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*scale))
            tex.CreateInput("bias", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*bias))
        return tex

    base = texture("basecolorTexture", files["basecolor"], "sRGB")
    surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(
        base.CreateOutput("rgb", Sdf.ValueTypeNames.Float3))
    sy = -2.0 if normal == "dx" else 2.0
    nrm = texture("normalTexture", _normal_file(files), "raw", (2, sy, 2, 1), (-1, -sy / 2, -1, 0))
    surface.CreateInput("normal", Sdf.ValueTypeNames.Normal3f).ConnectToSource(
        nrm.CreateOutput("rgb", Sdf.ValueTypeNames.Float3))
    channels = "rgb"
    readers = {}
    for map_name, (file, channel) in _channel_sources(files).items():
        key = (file, map_name == "height")
        if key not in readers:
            scale = (depth,) * 4 if map_name == "height" else None
            bias = (-0.5 * depth,) * 4 if map_name == "height" else None
            readers[key] = texture(f"{map_name}Texture", file, "raw", scale, bias)
        tex = readers[key]
        out = tex.CreateOutput(channels[channel], Sdf.ValueTypeNames.Float)
        usd_input = {"roughness": "roughness", "metallic": "metallic", "height": "displacement",
                     "opacity": "opacity"}[map_name]
        surface.CreateInput(usd_input, Sdf.ValueTypeNames.Float).ConnectToSource(out)
    surface.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(0)
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)
    stage.GetRootLayer().Save()
    return path


# --------------------------------------------------------------------------- zip
def export_zip(folder: str | Path, path: str | Path) -> Path:
    """Zip every file of ``folder`` (except the zip itself) under the folder's name."""
    folder, path = Path(folder), Path(path)
    arc_root = path.stem
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for f in sorted(folder.iterdir()):
            if f.is_file() and f.resolve() != path.resolve() and not f.name.startswith("."):
                zf.write(f, f"{arc_root}/{f.name}")
    return path


def _recorded_relief(folder: Path) -> float | None:
    """The displacement scale the folder's material.json records, or None without one."""
    height = (read_material_json(Path(folder)) or {}).get("height")
    scale = height.get("displacement_scale") if isinstance(height, dict) else None
    return float(scale) if isinstance(scale, (int, float)) and scale > 0 else None


def write_exports(maps: MaterialMaps, folder: Path, files: dict[str, str], formats: list[str], *,
                  name: str, normal: str = "gl") -> list[Path]:
    """Write the chosen exports into a material folder whose maps are already written.
    They displace by the scale its material.json records (fitted once, when it was written)."""
    out = []
    h, w = maps.shape
    depth = _recorded_relief(folder)
    if depth is None:
        depth = maps.relief()
    if "glb" in formats:
        out.append(export_glb(maps.to("cpu", torch.float32), folder / f"{name}.glb", name=name))
        out.append(export_glb(maps.to("cpu", torch.float32), folder / f"{name}_sphere.glb",
                              shape="sphere", name=name))
    if "mtlx" in formats:
        out.append(export_mtlx(files, folder / f"{name}.mtlx", name=name, normal=normal, depth=depth))
    if "usda" in formats:
        out.append(export_usda(files, folder / f"{name}.usda", name=name, normal=normal, aspect=h / w,
                               depth=depth))
    if "zip" in formats:
        out.append(export_zip(folder, folder / f"{name}.zip"))
    return out
