"""Real materials as a training source: views of scanned or authored PBR sets (a folder of
material folders, as ``../shared/data/train_materials``), each photographed as the
procedural samples are.

Sample k of a real dataset depends on (seed, k) and the list of materials alone, as a
procedural one does (data.shards): its generator picks a material (uniformly, or a category
uniformly and then one of its materials with ``balance="category"``), a rotation by a
multiple of 90 degrees and a mirror (the normals turned with the pixels), a scale from
``scale`` (0.5-1: a 512 px material gives many 256 px views, and at 0.5 the whole of it) and
a wrap-around crop (the materials tile), then the photo (data.photos.synthesize: training
HDRIs, flash, skies, self-occlusion, camera tilt, sensor noise, JPEG).

A folder's split comes from ``val.txt`` beside the materials (one id a line): ``train`` is
every folder not named there, ``val`` the named ones, ``all`` both.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import torch

from controlmat.data.augment import random_augment
from controlmat.data.photos import PhotoConfig, synthesize
from controlmat.errors import InputError
from controlmat.material.maps import MaterialMaps

SPLITS = ("train", "val", "all")
BALANCES = ("none", "category")
#: The file beside the material folders that names the validation materials.
VAL_LIST = "val.txt"
#: The scales of a view: the material resized by a draw from this range, then cropped.
VIEW_SCALE = (0.5, 1.0)


def read_list(path: str | Path) -> list[str]:
    """The names in a list file: one a line, blank lines and ``#`` comments skipped."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such list file")
    names = [line.split("#", 1)[0].strip() for line in p.read_text(encoding="utf-8").splitlines()]
    return [n for n in names if n]


def material_folders(root: str | Path, split: str = "train") -> list[Path]:
    """The material folders under ``root`` (those holding a basecolor image) of ``split``."""
    from controlmat.material.presets import image_files

    if split not in SPLITS:
        raise InputError(f"--split must be one of {', '.join(SPLITS)}, not {split!r}")
    root = Path(root)
    if not root.is_dir():
        raise InputError(f"{root}: no such folder of materials")
    folders = sorted(p for p in root.iterdir() if p.is_dir() and image_files(p))
    if not folders:
        raise InputError(f"{root}: no material folders (each needs at least a basecolor image)")
    if split != "all":
        if not (root / VAL_LIST).is_file():
            raise InputError(f"{root}: no {VAL_LIST} to split the materials by; give --split all, or write the "
                             "validation materials' names into it, one a line")
        val = set(read_list(root / VAL_LIST))
        folders = [p for p in folders if (p.name in val) == (split == "val")]
        if not folders:
            raise InputError(f"{root}: no {split} materials ({VAL_LIST} names {len(val)})")
    return folders


def material_category(folder: Path) -> str:
    """The category a folder's ``meta.json`` gives, else its name's first token."""
    meta = folder / "meta.json"
    if meta.is_file():
        try:
            category = json.loads(meta.read_text(encoding="utf-8")).get("category")
            if isinstance(category, str) and category:
                return category
        except (json.JSONDecodeError, UnicodeDecodeError, AttributeError):
            pass
    return folder.name.split("_")[0]


def read_training_material(folder: Path) -> MaterialMaps:
    """A real material as training and evaluation read it: the normal convention its
    meta.json records (else measured), sizes reconciled, the height the right way up."""
    from controlmat.material.io import read_material, upright_height

    normal = "auto"
    meta = folder / "meta.json"
    if meta.is_file():
        try:
            normal = json.loads(meta.read_text(encoding="utf-8"))["normal_convention"]["final"].lower()
        except (KeyError, TypeError, AttributeError, json.JSONDecodeError):
            normal = "auto"
    return upright_height(read_material(folder, normal=normal, resize=True), folder.name)


@dataclass
class RealSource:
    """The samples of a real dataset: ``source(k)`` is sample k as (maps, photo, meta).
    Picklable (a list of paths and settings), so that shard workers can each build their
    own; each keeps the materials it has read."""

    folders: list[Path]
    seed: int
    size: int
    config: PhotoConfig | None = None
    balance: str = "none"
    scale: tuple[float, float] = VIEW_SCALE
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self):
        if self.balance not in BALANCES:
            raise InputError(f"--balance must be one of {', '.join(BALANCES)}, not {self.balance!r}")
        self.categories = [material_category(f) for f in self.folders]
        self.by_category: dict[str, list[int]] = {}
        for i, c in enumerate(self.categories):
            self.by_category.setdefault(c, []).append(i)

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_cache"] = {}
        return state

    def pick(self, g: torch.Generator) -> int:
        """The index of the material a sample's generator picks."""
        if self.balance == "category":
            names = sorted(self.by_category)
            members = self.by_category[names[int(torch.randint(0, len(names), (), generator=g))]]
            return members[int(torch.randint(0, len(members), (), generator=g))]
        return int(torch.randint(0, len(self.folders), (), generator=g))

    def material(self, i: int) -> MaterialMaps:
        folder = self.folders[i]
        if folder not in self._cache:
            m = read_training_material(folder)
            # no view is smaller than half the material: keep it at most twice the view
            if min(m.shape) > 2 * self.size:
                h, w = m.shape
                f = 2 * self.size / min(h, w)
                m = m.resize(round(h * f), round(w * f))
            self._cache[folder] = m
        return self._cache[folder]

    def __call__(self, k: int) -> tuple[MaterialMaps, torch.Tensor, dict]:
        from controlmat.data.shards import sample_generator

        g = sample_generator(self.seed, k)
        i = self.pick(g)
        m = self.material(i)
        # the scale is relative to a material twice the view: 0.5 shows all of it
        lo, hi = self.scale
        full = 2 * self.size / min(m.shape)
        view = random_augment(m, g, size=self.size, scale=(lo * full, hi * full))
        photo, light = synthesize(view, g, self.config)
        folder = self.folders[i]
        category = self.categories[i]
        meta = {"key": f"{k:09d}", "seed": self.seed, "index": k, "category": category,
                "caption": f"{category.replace('_', ' ')} material", "source": folder.name, "real": True,
                "photo": light, "size": self.size}
        return view, photo, meta
