"""`controlmat info`: what a material folder holds and what looks wrong with it."""

from __future__ import annotations

import json
from pathlib import Path

from controlmat.material.images import image_size
from controlmat.material.io import read_material
from controlmat.material.maps import (
    DEPTH_AGREEMENT,
    MAP_NAMES,
    MaterialMaps,
    has_cutouts,
    height_normal_agreement,
    measure_normal_convention,
)
from controlmat.material.presets import IGNORED_ROLES, ROLES
from controlmat.material.seams import band_sharpness, seam_score

#: Above this 2x2-tiling seam score a map is reported as not tiling (DESIGN.md: library
#: "seamless" maps score 1.2-2.3, non-tileable crops 3-8).
SEAM_WARNING = 2.5
#: Below this border-band sharpness a map is reported as having a blurred tile border (a real
#: texture scores about 1; a band inpainted as a blur 0.5-0.6).
BAND_WARNING = 0.85


def inspect_material(folder: Path, *, preset: str | None = None, normal: str | None = None,
            resize: bool = False) -> dict:
    """A description of a material folder as a JSON-ready dict."""
    maps = read_material(folder, preset=preset, normal=normal, resize=True)
    source = maps.meta["source"]
    files = {}
    sizes = set()
    order = {role: i for i, role in enumerate(ROLES)}
    for role, name in sorted(source["files"].items(), key=lambda kv: order.get(kv[0], 99)):
        w, h, mode = image_size(folder / name)
        sizes.add((w, h))
        files[role] = {"file": name, "width": w, "height": h, "mode": mode,
                       "bits": source["bits"].get(role)}
    warnings = list(source["notes"])
    if len(sizes) > 1:
        listing = ", ".join(f"{f['file']} {f['width']}x{f['height']}" for f in files.values())
        warnings.append(f"maps of different sizes ({listing}); reading refuses them unless "
                        "--resize is given" if not resize else "maps of different sizes, resized")
    seams, bands = _tiling_scores(maps, source)
    for name, score in seams.items():
        if score > SEAM_WARNING:
            warnings.append(f"{name}: edges do not tile (seam score {score:.2f}, "
                            f"above {SEAM_WARNING}; 1.0 = seamless)")
    for name, score in bands.items():
        if score < BAND_WARNING:
            warnings.append(f"{name}: the band along the tile border is blurred (border-band sharpness {score:.2f}, "
                            f"below {BAND_WARNING}; 1.0 = as sharp as the rest)")
    measured = None
    if _has_normal_file(source):
        # Measure the normal map as stored in the file: undo the convention applied at read.
        stored = maps.normal if source["normal_convention"] == "gl" else maps.to_dx()
        measured = measure_normal_convention(stored)
        used = source["normal_convention"]
        if measured["verdict"] in ("gl", "dx") and measured["verdict"] != used:
            warnings.append(
                f"the normal map is read as {used.upper()} ({source['normal_convention_from']}) "
                f"but its curl suggests {measured['verdict'].upper()}; if shading looks "
                f"inverted, pass --normal {measured['verdict']}"
            )
    agreement = None
    if _has_normal_file(source) and "height" in source["files"]:
        small = maps.at_most(1024)
        agreement = height_normal_agreement(small.height, small.normal)
        if agreement < DEPTH_AGREEMENT:
            warnings.append(
                f"{source['files']['height']}: its slopes run against the normal map's (correlation "
                f"{agreement:+.2f}), as a depth map's (dark = high) do; if displacement looks inside out, "
                "invert the height (controlmat eval reads such a height inverted)"
            )
    h, w = maps.shape
    return {
        "folder": str(folder),
        "preset": source["preset"],
        "resolution": [w, h],
        "files": files,
        "derived": maps.meta.get("derived", []),
        "normal_convention": source["normal_convention"],
        "normal_convention_from": source["normal_convention_from"],
        "normal_convention_measured": measured,
        "height_range": list(maps.height_range),
        "height_normal_agreement": agreement,
        "metallic_fraction": float((maps.metallic > 0.5).float().mean()),
        "opaque": not has_cutouts(maps.opacity),
        "seam_scores": seams,
        "band_sharpness": bands,
        "warnings": warnings,
    }


def _has_normal_file(source: dict) -> bool:
    return any(r.startswith("normal") for r in source["files"])


#: A map whose values span at most this (two steps of an 8-bit file) is constant for the
#: tiling scores: a few pixels one step off (an opacity of 255 with a handful at 254) would
#: make a seam or band ratio of quantisation noise.
CONSTANT_RANGE = 2 / 255


def _tiling_scores(maps: MaterialMaps, source: dict) -> tuple[dict[str, float], dict[str, float]]:
    """The 2x2-tiling seam score and the border-band sharpness of each map that came from a
    file and is not constant (CONSTANT_RANGE)."""
    roles = set(source["files"])
    out, bands = {}, {}
    for name in MAP_NAMES:
        from_file = name in roles or (name == "normal" and _has_normal_file(source)) or (
            name in ("roughness", "metallic") and "arm" in roles)
        value = maps.maps()[name]
        if from_file and float(value.max() - value.min()) > CONSTANT_RANGE + 1e-6:
            out[name] = round(seam_score(value), 3)
            bands[name] = round(band_sharpness(value), 3)
    return out, bands


def describe(folder: Path, *, preset: str | None = None, normal: str | None = None,
             resize: bool = False, as_json: bool = False) -> str:
    """`controlmat info` output: text for people, or JSON."""
    d = inspect_material(folder, preset=preset, normal=normal, resize=resize)
    if as_json:
        return json.dumps(d, indent=2)
    w, h = d["resolution"]
    lines = [f"{d['folder']}", f"  preset      {d['preset']}", f"  resolution  {w}x{h}", "  maps"]
    for role, f in d["files"].items():
        bits = f"{f['bits']}-bit" if f["bits"] else ""
        bits = "(not used)" if role in IGNORED_ROLES else bits
        lines.append(f"    {role:<10} {f['file']}  {f['width']}x{f['height']} {f['mode']} {bits}")
    for name in d["derived"]:
        lines.append(f"    {name:<10} (derived)")
    m = d["normal_convention_measured"]
    conv = f"{d['normal_convention'].upper()} ({d['normal_convention_from']})"
    if m:
        conv += f"; measured {m['verdict'].upper()} (curl GL/DX = {m['ratio_gl_over_dx']:.2f})"
    lines.append(f"  normals     {conv}")
    lo, hi = d["height_range"]
    lines.append(f"  height      range [{lo:g}, {hi:g}]")
    lines.append(f"  metallic    {100 * d['metallic_fraction']:.0f}% of pixels above 0.5")
    lines.append(f"  opacity     {'opaque' if d['opaque'] else 'has transparency'}")
    if d["seam_scores"]:
        seams = ", ".join(f"{k} {v:.2f}" for k, v in d["seam_scores"].items())
        lines.append(f"  seams       {seams}  (2x2 tiling; 1.0 = seamless)")
    if d["band_sharpness"]:
        bands = ", ".join(f"{k} {v:.2f}" for k, v in d["band_sharpness"].items())
        lines.append(f"  border band {bands}  (detail along the tile border; 1.0 = as the rest)")
    if d["warnings"]:
        lines.append("  warnings")
        lines += [f"    - {w}" for w in d["warnings"]]
    return "\n".join(lines)
