"""Map file naming presets: how each library names its maps, for reading and for writing.

A preset maps *roles* to file-name patterns. Roles are the maps of a material plus the
packed and alternative maps that libraries ship:

- ``basecolor``, ``height``, ``roughness``, ``metallic``, ``opacity``;
- ``normal_gl``, ``normal_dx`` (the convention is in the name), ``normal`` (the preset's
  default convention, or the one in material.json);
- ``gloss`` (roughness = 1 - gloss, used only without a roughness map);
- ``arm`` / ``orm``: packed R ambient occlusion, G roughness, B metallic (Poly Haven's
  ``arm`` and glTF's ``occlusionRoughnessMetallic`` share the layout);
- ``ao``, ``specular``, ``diffuse``: recognised so that they are reported, not used.

Matching works on the lower-case file stem split into tokens at ``_ - . space``, with
trailing resolution and format tokens (``1k``, ``2K``, ``jpg``) removed: ``Bricks076_1K-
JPG_NormalGL`` -> ``[bricks076, 1k, jpg, normalgl]`` ends with ``normalgl``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

from controlmat.material.images import IMAGE_EXTENSIONS

#: Roles in the order of preference when several files could give the same map.
ROLES = (
    "basecolor",
    "normal_gl",
    "normal",
    "normal_dx",
    "height",
    "roughness",
    "gloss",
    "metallic",
    "arm",
    "opacity",
    "ao",
    "specular",
    "diffuse",
)
#: Roles that are recognised but not turned into maps.
IGNORED_ROLES = {"ao": "ambient occlusion is not part of a ControlMat material",
                 "specular": "specular maps belong to the diffuse/specular workflow",
                 "diffuse": "a diffuse albedo map (basecolor is used instead)"}

_NOISE_TOKEN = re.compile(r"^(\d+k|\d+|jpg|jpeg|png|exr|tif|tiff|8bit|16bit|hd|sd)$")


def stem_tokens(path: Path) -> list[str]:
    """Lower-case tokens of a file stem, without trailing resolution/format tokens."""
    tokens = [t for t in re.split(r"[_\-.\s]+", path.stem.lower()) if t]
    while len(tokens) > 1 and _NOISE_TOKEN.match(tokens[-1]):
        tokens.pop()
    return tokens


@dataclass(frozen=True)
class Preset:
    """A naming scheme. ``match`` holds, per role, token suffixes that identify a file; with
    ``exact`` the whole stem must equal the suffix. ``write`` holds, per map, the stem to
    write (``{name}`` is the material name) and the file extension."""

    name: str
    description: str
    match: dict[str, tuple[tuple[str, ...], ...]]
    write: dict[str, str] = field(default_factory=dict)
    exact: bool = False
    normal: str = "gl"  # the convention of files matched by the plain ``normal`` role
    #: How the preset stores roughness and metallic: "separate" maps, or "orm"/"arm" packed.
    packing: str = "separate"
    #: basecolor's alpha channel carries opacity (glTF).
    alpha_in_basecolor: bool = False

    def role_of(self, path: Path) -> str | None:
        tokens = stem_tokens(path)
        for role in ROLES:
            for suffix in self.match.get(role, ()):
                n = len(suffix)
                if self.exact and tuple(tokens) == suffix:
                    return role
                if not self.exact and len(tokens) >= n and tuple(tokens[-n:]) == suffix:
                    return role
        return None


def _t(*names: str) -> tuple[tuple[str, ...], ...]:
    return tuple(tuple(n.split()) for n in names)


PRESETS: dict[str, Preset] = {
    p.name: p
    for p in [
        Preset(
            name="controlmat",
            description="controlmat's own: basecolor.png, normal.png (GL), height.png, "
            "roughness.png, metallic.png, opacity.png + material.json",
            match={
                "basecolor": _t("basecolor"),
                "normal": _t("normal"),
                "height": _t("height"),
                "roughness": _t("roughness"),
                "metallic": _t("metallic"),
                "opacity": _t("opacity"),
            },
            write={"basecolor": "basecolor", "normal": "normal", "height": "height",
                   "roughness": "roughness", "metallic": "metallic", "opacity": "opacity"},
            exact=True,
        ),
        Preset(
            name="ambientcg",
            description="ambientCG: *_Color, *_NormalGL/*_NormalDX, *_Roughness, *_Metalness, "
            "*_Displacement, *_Opacity",
            match={
                "basecolor": _t("color"),
                "normal_gl": _t("normalgl"),
                "normal_dx": _t("normaldx"),
                "height": _t("displacement"),
                "roughness": _t("roughness"),
                "metallic": _t("metalness"),
                "opacity": _t("opacity"),
                "ao": _t("ambientocclusion"),
            },
            write={"basecolor": "{name}_Color", "normal_gl": "{name}_NormalGL",
                   "normal_dx": "{name}_NormalDX", "height": "{name}_Displacement",
                   "roughness": "{name}_Roughness", "metallic": "{name}_Metalness",
                   "opacity": "{name}_Opacity"},
        ),
        Preset(
            name="polyhaven",
            description="Poly Haven: *_diff, *_nor_gl/*_nor_dx, *_rough, *_arm (R AO, G rough, "
            "B metal), *_disp",
            match={
                "basecolor": _t("diff", "col"),
                "normal_gl": _t("nor gl"),
                "normal_dx": _t("nor dx"),
                "height": _t("disp"),
                "roughness": _t("rough"),
                "metallic": _t("metal"),
                "arm": _t("arm"),
                "opacity": _t("alpha", "opacity"),
                "ao": _t("ao"),
            },
            write={"basecolor": "{name}_diff", "normal_gl": "{name}_nor_gl",
                   "normal_dx": "{name}_nor_dx", "height": "{name}_disp",
                   "arm": "{name}_arm", "opacity": "{name}_alpha"},
            packing="arm",
        ),
        Preset(
            name="gltf",
            description="glTF 2.0: *_baseColor (alpha = opacity), *_normal (GL), "
            "*_occlusionRoughnessMetallic (ORM packed), *_height",
            match={
                "basecolor": _t("basecolor", "base color"),
                "normal": _t("normal"),
                "arm": _t("occlusionroughnessmetallic", "orm", "metallicroughness"),
                "height": _t("height"),
                "ao": _t("occlusion"),
            },
            write={"basecolor": "{name}_baseColor", "normal": "{name}_normal",
                   "arm": "{name}_occlusionRoughnessMetallic", "height": "{name}_height"},
            packing="orm",
            alpha_in_basecolor=True,
        ),
        Preset(
            name="matsynth",
            description="MatSynth: basecolor, normal (GL), height or displacement, roughness, "
            "metallic, opacity (+ diffuse, specular) and metadata.json",
            match={
                "basecolor": _t("basecolor"),
                "normal": _t("normal"),
                "height": _t("height", "displacement"),
                "roughness": _t("roughness"),
                "metallic": _t("metallic"),
                "opacity": _t("opacity"),
                "specular": _t("specular"),
                "diffuse": _t("diffuse"),
            },
            write={"basecolor": "basecolor", "normal": "normal", "height": "height",
                   "roughness": "roughness", "metallic": "metallic", "opacity": "opacity"},
            exact=True,
        ),
        Preset(
            name="loose",
            description="common loose names: albedo/diffuse/base_color/col, normal(_gl|_dx)/nor/"
            "nrm, rough, gloss/smoothness, metal/metalness, disp/height/bump, opacity/alpha, "
            "ao, arm/orm",
            match={
                "basecolor": _t("basecolor", "base color", "basecolour", "base colour", "albedo",
                                "color", "colour", "col", "diff", "diffuse color"),
                "normal_gl": _t("normal gl", "normalgl", "nor gl", "nrm gl", "normal opengl",
                                "normal ogl"),
                "normal_dx": _t("normal dx", "normaldx", "nor dx", "nrm dx", "normal directx"),
                "normal": _t("normal", "normals", "nor", "nrm", "norm", "normalmap"),
                "height": _t("height", "disp", "displacement", "bump", "heightmap"),
                "roughness": _t("roughness", "rough", "rgh"),
                "gloss": _t("gloss", "glossiness", "smoothness"),
                "metallic": _t("metallic", "metalness", "metal", "mtl"),
                "arm": _t("arm", "orm"),
                "opacity": _t("opacity", "alpha", "transparency"),
                "ao": _t("ao", "ambientocclusion", "ambient occlusion", "occlusion"),
                "specular": _t("specular", "spec"),
                "diffuse": _t("diffuse"),
            },
        ),
    ]
}

#: Presets a material can be written in (``loose`` is for reading only: it has no single
#: way to name files).
WRITE_PRESETS = tuple(name for name, p in PRESETS.items() if p.write)


def image_files(folder: Path) -> list[Path]:
    """Image files directly inside ``folder``, sorted by name."""
    return sorted(p for p in folder.iterdir()
                  if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS and not p.name.startswith("."))


def assign_roles(files: list[Path], preset: Preset) -> dict[str, Path]:
    """The file for each role under ``preset`` (the first in name order when several match)."""
    found: dict[str, Path] = {}
    for path in files:
        role = preset.role_of(path)
        if role and role not in found:
            found[role] = path
    return found


def detect_preset(folder: Path, files: list[Path] | None = None) -> tuple[Preset, dict[str, Path]]:
    """The preset that explains the most files of ``folder`` and finds a basecolor.

    Ties go to the earlier preset in PRESETS; ``matsynth`` needs its metadata.json.
    """
    files = image_files(folder) if files is None else files
    best: tuple[int, int, Preset, dict[str, Path]] | None = None
    for order, preset in enumerate(PRESETS.values()):
        if preset.name == "matsynth" and not (folder / "metadata.json").exists():
            continue
        roles = assign_roles(files, preset)
        if "basecolor" not in roles:
            continue
        score = (len(roles), -order)
        if best is None or score > best[:2]:
            best = (*score, preset, roles)
    if best is None:
        return PRESETS["loose"], assign_roles(files, PRESETS["loose"])
    return best[2], best[3]
