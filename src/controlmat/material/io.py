"""Reading and writing materials (folders of maps) and photos.

- :func:`read_material`: a folder of maps in any known naming preset (detected, or named)
  -> :class:`MaterialMaps`, with what was read and assumed in ``maps.meta["source"]``.
- :func:`write_material`: MaterialMaps -> a folder in a preset, with ``material.json``;
  atomic: a failed or interrupted write leaves nothing behind and keeps what was there.
- :func:`load_photo`: an input photograph -> (3, H, W) sRGB float tensor.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import shutil
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from controlmat.errors import InputError
from controlmat.material.images import (
    DEFAULT_MAX_PIXELS,
    ImageData,
    check_file,
    read_image,
    write_image,
)
from controlmat.material.maps import COLORSPACE, MAP_NAMES, MaterialMaps, flip_green
from controlmat.material.presets import (
    IGNORED_ROLES,
    PRESETS,
    WRITE_PRESETS,
    Preset,
    assign_roles,
    detect_preset,
    image_files,
)

MATERIAL_JSON = "material.json"
FORMAT_VERSION = 1


@dataclass
class SourceInfo:
    """What :func:`read_material` found: the preset, the file of each map, and notes."""

    folder: Path
    preset: str
    files: dict[str, Path] = field(default_factory=dict)  # role -> file
    bits: dict[str, int] = field(default_factory=dict)  # role -> bits per sample
    sizes: dict[str, tuple[int, int]] = field(default_factory=dict)  # role -> (w, h)
    normal_convention: str = "gl"
    normal_convention_from: str = "preset default"
    notes: list[str] = field(default_factory=list)
    material_json: dict | None = None

    def to_dict(self) -> dict:
        return {
            "folder": str(self.folder),
            "preset": self.preset,
            "files": {k: v.name for k, v in self.files.items()},
            "bits": self.bits,
            "normal_convention": self.normal_convention,
            "normal_convention_from": self.normal_convention_from,
            "notes": self.notes,
        }


# --------------------------------------------------------------------------- packing
def pack_arm(ao: torch.Tensor, roughness: torch.Tensor, metallic: torch.Tensor) -> torch.Tensor:
    """(..., 1, H, W) maps -> (..., 3, H, W) ARM/ORM: R occlusion, G roughness, B metallic."""
    return torch.cat([ao, roughness, metallic], dim=-3)


def unpack_arm(arm: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(..., 3, H, W) ARM/ORM -> (occlusion, roughness, metallic), each (..., 1, H, W)."""
    return arm[..., 0:1, :, :], arm[..., 1:2, :, :], arm[..., 2:3, :, :]


def _encode_normal(normal: torch.Tensor) -> torch.Tensor:
    return normal * 0.5 + 0.5


def _decode_normal(rgb: torch.Tensor) -> torch.Tensor:
    """A normal map's RGB in [0, 1] -> vectors in [-1, 1], exactly as stored (not
    renormalised), so that reading and writing round-trip bit for bit; shading code uses
    :meth:`MaterialMaps.unit_normal`."""
    return rgb * 2.0 - 1.0


# --------------------------------------------------------------------------- reading
def _to_tensor(img: ImageData) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(img.pixels.transpose(2, 0, 1)))


def _channels(t: torch.Tensor, n: int, path: Path, what: str) -> torch.Tensor:
    """Take ``n`` channels: gray -> RGB by repetition, RGB -> gray by the first channel."""
    c = t.shape[0]
    if n == 1:
        return t[:1]
    if c == 1:
        return t.expand(n, -1, -1).clone()
    if c >= n:
        return t[:n]
    raise InputError(f"{path}: the {what} map has {c} channels, {n} expected")


def _normal_override(value: str | None) -> str | None:
    if value is None:
        return None
    value = value.lower()
    if value not in ("gl", "dx", "auto"):
        raise InputError(f"normal convention must be 'gl', 'dx' or 'auto', got {value!r}")
    return value


def read_material(
    folder: str | os.PathLike,
    *,
    preset: str | None = None,
    normal: str | None = None,
    resize: bool = False,
    max_pixels: int = DEFAULT_MAX_PIXELS,
) -> MaterialMaps:
    """Read a folder of maps into MaterialMaps (one material, unbatched, float32).

    ``preset`` forces a naming preset (default: ``material.json`` if present, else detected);
    ``normal`` ('gl' or 'dx') overrides the normal convention where detection is wrong;
    ``resize`` resamples maps whose size differs from the basecolor's instead of refusing.
    A basecolor map is required; what else is missing is filled in by
    :meth:`MaterialMaps.from_maps`. ``maps.meta["source"]`` says what was read.
    """
    folder = Path(folder)
    if not folder.exists():
        raise InputError(f"{folder}: no such folder")
    if not folder.is_dir():
        raise InputError(f"{folder}: not a folder (give the folder that holds the maps)")
    info = _find_files(folder, preset)
    normal_override = _normal_override(normal)
    if normal_override in ("gl", "dx"):
        info.normal_convention, info.normal_convention_from = normal_override, "--normal option"

    raw: dict[str, torch.Tensor] = {}
    for role, path in info.files.items():
        if role in IGNORED_ROLES:
            info.notes.append(f"{path.name}: ignored ({IGNORED_ROLES[role]})")
            continue
        img = read_image(path, max_pixels=max_pixels)
        info.bits[role] = img.bits
        info.sizes[role] = img.size
        raw[role] = _to_tensor(img)

    size = raw["basecolor"].shape[-2:]
    for role, t in raw.items():
        if t.shape[-2:] != size:
            if not resize:
                raise InputError(
                    f"{info.files[role]}: {t.shape[-1]}x{t.shape[-2]} but the basecolor "
                    f"{info.files['basecolor'].name} is {size[1]}x{size[0]}; "
                    "pass --resize to resample every map to the basecolor's size"
                )
            from controlmat.material.maps import resize_wrapped

            raw[role] = resize_wrapped(t, size[0], size[1])
            info.notes.append(f"{info.files[role].name}: resized to {size[1]}x{size[0]}")
    maps = _assemble(raw, info)
    maps.check_finite(str(folder))
    if normal_override == "auto":
        _auto_convention(maps, info)
    return maps


def _auto_convention(maps: MaterialMaps, info: SourceInfo) -> None:
    """``--normal auto``: flip the normals where their curl clearly says the other
    convention (:func:`measure_normal_convention`); keep the named one when unsure."""
    from controlmat.material.maps import measure_normal_convention

    if not any(r.startswith("normal") for r in info.files):
        return
    verdict = measure_normal_convention(maps.normal)["verdict"]
    if verdict == "dx":  # the normals as read are not GL: the file was the other convention
        maps.normal = flip_green(maps.normal)
        info.normal_convention = "dx" if info.normal_convention == "gl" else "gl"
    info.normal_convention_from = "measured (--normal auto)" if verdict != "unsure" else (
        f"{info.normal_convention_from}; measurement unsure")
    maps.meta["source"] = info.to_dict()


def _find_files(folder: Path, preset_name: str | None) -> SourceInfo:
    files = image_files(folder)
    doc = read_material_json(folder)
    if preset_name is not None and preset_name not in PRESETS:
        raise InputError(f"unknown preset {preset_name!r}; choose one of {', '.join(PRESETS)}")
    if preset_name is None and doc is not None and isinstance(doc.get("maps"), dict):
        info = _files_from_json(folder, doc)
        if info is not None:
            return info
    if preset_name is not None:
        preset = PRESETS[preset_name]
        roles = assign_roles(files, preset)
    else:
        preset, roles = detect_preset(folder, files)
    if "basecolor" not in roles:
        tried = ", ".join(sorted({"/".join(s) for p in PRESETS.values()
                                  for s in p.match.get("basecolor", ())}))
        listing = ", ".join(p.name for p in files) or "no image files"
        raise InputError(
            f"{folder}: no basecolor map found (names tried: {tried}; the folder holds: "
            f"{listing}); rename the colour map or name the preset with --preset"
        )
    unused = [p.name for p in files if p not in roles.values()]
    info = SourceInfo(folder=folder, preset=preset.name, files=roles, material_json=doc)
    info.normal_convention = preset.normal
    normals = [r for r in ("normal_gl", "normal", "normal_dx") if r in roles]
    if normals:
        chosen = normals[0]
        for other in normals[1:]:
            info.notes.append(f"{roles[other].name}: not used ({roles[chosen].name} is)")
            del roles[other]
        if chosen != "normal":
            info.normal_convention = chosen[-2:]
            info.normal_convention_from = "file name"
        elif doc and doc.get("normal_convention") in ("gl", "dx"):
            info.normal_convention, info.normal_convention_from = doc["normal_convention"], MATERIAL_JSON
    if "roughness" in roles and "gloss" in roles:
        info.notes.append(f"{roles['gloss'].name}: not used ({roles['roughness'].name} is)")
        del roles["gloss"]
    if unused:
        info.notes.append(f"not recognised, not used: {', '.join(unused)}")
    return info


def read_material_json(folder: Path) -> dict | None:
    """The folder's material.json as a dict, None without one; InputError when it is not valid."""
    path = folder / MATERIAL_JSON
    if not path.exists():
        return None
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise InputError(f"{path}: not valid JSON ({e}); fix or delete it") from None
    if not isinstance(doc, dict):
        raise InputError(f"{path}: expected a JSON object")
    return doc


def _files_from_json(folder: Path, doc: dict) -> SourceInfo | None:
    """The map files that a material.json lists, or None if it lists none that exist."""
    roles: dict[str, Path] = {}
    for role, entry in doc["maps"].items():
        name = entry.get("file") if isinstance(entry, dict) else None
        if name and (folder / name).is_file() and Path(name).name == name:
            roles[role] = folder / name
    if "basecolor" not in roles:
        return None
    info = SourceInfo(folder=folder, preset=str(doc.get("preset", "controlmat")), files=roles,
                      material_json=doc)
    if doc.get("normal_convention") in ("gl", "dx"):
        info.normal_convention, info.normal_convention_from = doc["normal_convention"], MATERIAL_JSON
    if "normal_dx" in roles:
        info.normal_convention = "dx"
    return info


def _assemble(raw: dict[str, torch.Tensor], info: SourceInfo) -> MaterialMaps:
    files = info.files
    base = raw["basecolor"]
    basecolor = _channels(base, 3, files["basecolor"], "basecolor")
    opacity = None
    if "opacity" in raw:
        opacity = _channels(raw["opacity"], 1, files["opacity"], "opacity")
    elif base.shape[0] == 4 and bool((base[3] < 1.0).any()):
        opacity = base[3:4].clone()
        info.notes.append(f"{files['basecolor'].name}: its alpha channel is used as opacity")

    normal = None
    for role in ("normal_gl", "normal", "normal_dx"):
        if role in raw:
            normal = _decode_normal(_channels(raw[role], 3, files[role], "normal"))
            if info.normal_convention == "dx":
                normal = flip_green(normal)
    roughness = metallic = None
    if "roughness" in raw:
        roughness = _channels(raw["roughness"], 1, files["roughness"], "roughness")
    elif "gloss" in raw:
        roughness = 1.0 - _channels(raw["gloss"], 1, files["gloss"], "gloss")
        info.notes.append(f"{files['gloss'].name}: roughness = 1 - gloss")
    if "metallic" in raw:
        metallic = _channels(raw["metallic"], 1, files["metallic"], "metallic")
    if "arm" in raw:
        _, r, m = unpack_arm(_channels(raw["arm"], 3, files["arm"], "ARM/ORM"))
        roughness = r if roughness is None else roughness
        metallic = m if metallic is None else metallic

    height = height_range = None
    if "height" in raw:
        height = _channels(raw["height"], 1, files["height"], "height")
        height_range = _height_range(info.material_json)
        lo, hi = float(height.min()), float(height.max())
        if lo < 0.0 or hi > 1.0:  # a float (EXR) height in its own units
            height = (height - lo) / max(hi - lo, 1e-12)
            height_range = (lo, hi)
            info.notes.append(f"{files['height'].name}: height range [{lo:g}, {hi:g}] "
                              "normalised to [0, 1]")
    maps = MaterialMaps.from_maps(
        basecolor, normal, height, roughness, metallic, opacity,
        height_range=height_range, meta={"source": info.to_dict()},
    )
    for derived in maps.meta.get("derived", []):
        info.notes.append(f"no {derived} map: {derived} derived from the "
                          f"{'normals' if derived == 'height' else 'height'}")
    maps.meta["source"] = info.to_dict()
    if info.material_json:
        for key in ("tileable", "seed", "model"):
            if key in info.material_json:
                maps.meta[key] = info.material_json[key]
    return maps


def _height_range(doc: dict | None) -> tuple[float, float] | None:
    try:
        lo, hi = doc["height"]["range"]  # type: ignore[index]
        return float(lo), float(hi)
    except (TypeError, KeyError, ValueError):
        return None


# --------------------------------------------------------------------------- writing
@contextlib.contextmanager
def atomic_folder(dst: str | os.PathLike, *, overwrite: bool = False):
    """Build a folder under a temporary name and move it to ``dst`` only on success.

    Yields the temporary folder. On any exception (Ctrl-C included) the temporary folder is
    removed and ``dst`` is untouched. An existing ``dst`` is refused unless ``overwrite``.
    """
    dst = Path(dst)
    if dst.exists() and not overwrite:
        raise InputError(f"{dst}: already exists; pass --overwrite to replace it")
    if dst.exists() and not dst.is_dir():
        raise InputError(f"{dst}: exists and is not a folder")
    parent = dst.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"{parent}: cannot create the destination folder ({e.strerror})") from None
    tmp = parent / f".{dst.name}.tmp-{secrets.token_hex(4)}"
    try:
        tmp.mkdir()
    except OSError as e:
        raise InputError(f"{parent}: cannot write there ({e.strerror}); choose another destination") from None
    try:
        yield tmp
        if dst.exists():
            old = parent / f".{dst.name}.old-{secrets.token_hex(4)}"
            dst.rename(old)
            tmp.rename(dst)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(dst)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _hwc(t: torch.Tensor) -> np.ndarray:
    return t.detach().to("cpu", torch.float32).numpy().transpose(1, 2, 0)


def material_files(maps: MaterialMaps, preset: Preset, name: str, *, normal: str = "gl",
                   bits: int | None = None, height_exr: bool = False) -> dict[str, tuple[str, np.ndarray, int]]:
    """What :func:`write_material` writes: role -> (file name, HWC pixels, bits)."""
    if maps.batch_shape:
        raise ValueError("write one material at a time (use MaterialMaps.unbind())")
    w = preset.write
    out: dict[str, tuple[str, np.ndarray, int]] = {}

    source_bits = _source_bits(maps)

    def add(role: str, t: torch.Tensor, default_bits: int) -> None:
        b = bits or max(default_bits, source_bits.get(role.split("_")[0], 8))
        ext = ".exr" if role == "height" and height_exr else ".png"
        out[role] = (w[role].format(name=name) + ext, _hwc(t), 32 if ext == ".exr" else b)

    base = maps.basecolor
    if preset.alpha_in_basecolor:
        base = torch.cat([base, maps.opacity], dim=-3)
    add("basecolor", base, 8)
    normal_t = _encode_normal(flip_green(maps.normal) if normal == "dx" else maps.normal)
    role = "normal" if "normal" in w else f"normal_{normal}"
    add(role, normal_t, 8)
    add("height", maps.height, 16)
    if preset.packing == "separate":
        add("roughness", maps.roughness, 8)
        add("metallic", maps.metallic, 8)
    else:
        add("arm", pack_arm(torch.ones_like(maps.roughness), maps.roughness, maps.metallic), 8)
    if "opacity" in w:
        add("opacity", maps.opacity, 8)
    return out


def _source_bits(maps: MaterialMaps) -> dict[str, int]:
    """Bits per sample of the files a material was read from, by map (16 where any file
    behind the map had 16 or more), so that conversions keep the precision they were given."""
    out: dict[str, int] = {}
    for role, b in maps.meta.get("source", {}).get("bits", {}).items():
        targets = {"arm": ("roughness", "metallic", "arm"), "gloss": ("roughness",)}.get(
            role, (role.split("_")[0],))
        for t in targets:
            out[t] = max(out.get(t, 8), 16 if b and b >= 16 else 8)
    return out


def write_material(
    maps: MaterialMaps,
    dst: str | os.PathLike,
    *,
    preset: str = "controlmat",
    bits: int | None = None,
    normal: str = "gl",
    height_exr: bool = False,
    overwrite: bool = False,
    name: str | None = None,
    extra: dict | None = None,
    hook=None,
) -> Path:
    """Write a material folder atomically; returns its path.

    ``bits`` (8 or 16) applies to every map; by default maps are 8-bit, height 16-bit, and
    maps read from 16-bit (or float) files stay 16-bit.
    ``normal`` is the convention of the written normal map ('gl' or 'dx'; the presets with
    a convention in the name name the file accordingly; glTF requires GL). ``height_exr``
    writes height as 32-bit float EXR. ``extra`` goes into material.json (seed, model,
    options...). ``hook(tmp_folder, files)``, with ``files`` the written file name of each
    role, may add files (exports) before the folder is moved into place.
    """
    if preset not in WRITE_PRESETS:
        raise InputError(f"cannot write preset {preset!r}; choose one of {', '.join(WRITE_PRESETS)}")
    p = PRESETS[preset]
    normal = _normal_override(normal) or "gl"
    if p.name == "gltf" and normal != "gl":
        raise InputError("glTF requires OpenGL normals; drop --out-normal dx for the gltf preset")
    if bits not in (None, 8, 16):
        raise InputError(f"--bits must be 8 or 16, got {bits}")
    maps.check_finite("material to write")
    dst = Path(dst)
    name = name or dst.name
    files = material_files(maps, p, name, normal=normal, bits=bits, height_exr=height_exr)
    with atomic_folder(dst, overwrite=overwrite) as tmp:
        for _role, (fname, pixels, b) in files.items():
            write_image(tmp / fname, pixels, bits=8 if b == 32 else b)
        doc = material_json(maps, p, files, normal=normal, extra=extra)
        (tmp / MATERIAL_JSON).write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
        if p.name == "matsynth":
            meta = {"name": name, "maps": sorted(r for r in files), "source": "controlmat"}
            (tmp / "metadata.json").write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")
        if hook is not None:
            hook(tmp, {role: fname for role, (fname, _px, _b) in files.items()})
    return dst


def material_json(maps: MaterialMaps, preset: Preset, files: dict, *, normal: str,
                  extra: dict | None = None) -> dict:
    """The material.json document of DESIGN.md ("Conventions")."""
    from controlmat import __version__

    h, w = maps.shape
    entries = {}
    for role, (fname, _pixels, b) in files.items():
        target = "normal" if role.startswith("normal") else role
        entries[role] = {
            "file": fname,
            "colorspace": COLORSPACE.get(target, "linear"),
            "bits": b,
        }
        if role == "arm":
            entries[role]["channels"] = {"r": "occlusion (1)", "g": "roughness", "b": "metallic"}
        if role == "basecolor" and preset.alpha_in_basecolor:
            entries[role]["channels"] = {"rgb": "basecolor (sRGB)", "a": "opacity (linear)"}
    doc = {
        "format": "controlmat-material",
        "version": FORMAT_VERSION,
        "preset": preset.name,
        "maps": entries,
        "normal_convention": normal,
        "roughness": "perceptual (GGX alpha = roughness^2)",
        "height": {"range": list(maps.height_range), "mid_level": 0.5,
                   "note": "file value 0 is range[0] and 1 is range[1], in source units",
                   "displacement_scale": round(maps.relief(), 6),
                   "displacement_note": "the relief of file values 0 to 1 as a fraction of the width, fitted to the "
                                        "normal map (exports displace by it)"},
        "resolution": [w, h],
        "tileable": maps.meta.get("tileable"),
        "seed": maps.meta.get("seed"),
        "model": maps.meta.get("model"),
        "options": {},
        "created_by": f"controlmat {__version__}",
    }
    if "source" in maps.meta:
        doc["source"] = maps.meta["source"]
    if extra:
        doc.update(extra)
    return doc


# --------------------------------------------------------------------------- photos
def load_photo(path: str | os.PathLike, *, max_pixels: int = DEFAULT_MAX_PIXELS,
               reduce_to: int | None = None) -> torch.Tensor:
    """A photograph as a (3, H, W) float32 sRGB tensor in [0, 1].

    Applies the EXIF orientation, converts an embedded ICC profile to sRGB, expands
    grayscale and palette images, converts CMYK, drops alpha (with a warning when it is
    not opaque) and scales 16-bit input. ``reduce_to``: decode a large photo at a reduced
    size whose shorter side keeps at least that many pixels (images.read_image). Errors
    name the file and the problem.
    """
    path = Path(path)
    check_file(path)
    img = read_image(path, max_pixels=max_pixels, exif_transpose=True, to_srgb=True, reduce_to=reduce_to)
    t = _to_tensor(img)
    if img.bits == 32:  # float (EXR/TIFF): treat as linear HDR, tonemap softly into sRGB
        from controlmat.material.maps import linear_to_srgb

        t = linear_to_srgb(t / (1.0 + t.clamp_min(0)))
    if t.shape[0] == 4:
        if bool((t[3] < 1.0).any()):
            warnings.warn(f"{path.name}: the photo's alpha channel is ignored", stacklevel=2)
        t = t[:3]
    elif t.shape[0] == 1:
        t = t.expand(3, -1, -1)
    elif t.shape[0] != 3:
        t = t[:3] if t.shape[0] > 3 else t[:1].expand(3, -1, -1)
    t = t.contiguous().clamp(0.0, 1.0)
    if not torch.isfinite(t).all():
        raise InputError(f"{path}: the photo holds NaN or infinite values")
    return t


__all__ = [
    "MAP_NAMES",
    "SourceInfo",
    "atomic_folder",
    "load_photo",
    "pack_arm",
    "read_material",
    "unpack_arm",
    "write_material",
]


def upright_height(m: MaterialMaps, name: str) -> MaterialMaps:
    """``m`` with its height the right way up: some sets ship a depth map (dark = high) as
    their height (godot_rock's rock_depth.jpg), which would train or score against an
    upside-down truth. The normals decide: a given height whose own normals anti-correlate
    with the set's normal map is inverted, and ``meta["eval_notes"]`` says so (``name``
    names the material there). A height derived from the normals is kept."""
    from dataclasses import replace

    from controlmat.material.maps import DEPTH_AGREEMENT, height_normal_agreement

    if "height" in m.meta.get("derived", []):
        return m
    agreement = height_normal_agreement(m.height, m.normal)
    if agreement > DEPTH_AGREEMENT:
        return m
    note = (f"{name}: the height map's slopes anti-correlate with the normal map's ({agreement:+.2f}): "
            "read as a depth map and inverted")
    return replace(m, height=1.0 - m.height, meta={**m.meta, "eval_notes": [*m.meta.get("eval_notes", []), note]})
