"""Training data loaders: shards of (material, photo) pairs, and folders of real materials
rendered on the fly.

Both yield dicts: ``material`` (9, S, S) in [-1, 1], ``photo`` (3, S, S) sRGB in [0, 1],
``caption`` and ``category``. Augmentation keeps maps and photo aligned: for shards the
same crop, rotation and flip are applied to both (normals rotated as vectors); for folders
the material is augmented first and the photo rendered from it.
"""

from __future__ import annotations

import random
from collections.abc import Iterator
from pathlib import Path

import torch
from torch.utils.data import IterableDataset, get_worker_info

from controlmat.data.augment import flip_horizontal, rot90
from controlmat.data.photos import PhotoConfig, synthesize
from controlmat.data.shards import decode_sample, iter_shard
from controlmat.errors import InputError
from controlmat.material.maps import MaterialMaps


def _rank() -> tuple[int, int]:
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


def augment_pair(m: MaterialMaps, photo: torch.Tensor, g: torch.Generator, size: int | None
                 ) -> tuple[MaterialMaps, torch.Tensor]:
    """The same random crop, rotation and flip for the material and its photo."""
    k = int(torch.randint(0, 4, (), generator=g))
    flip = bool(torch.randint(0, 2, (), generator=g))
    m = rot90(m, k)
    photo = torch.rot90(photo, k, dims=(-2, -1))
    if flip:
        m, photo = flip_horizontal(m), torch.flip(photo, dims=(-1,))
    if size is not None and size < max(m.shape):
        h, w = m.shape
        top = int(torch.randint(0, h - size + 1, (), generator=g))
        left = int(torch.randint(0, w - size + 1, (), generator=g))
        m = m.crop(top, left, size, size, wrap=False)
        photo = photo[:, top : top + size, left : left + size]
    return m, photo


class ShardDataset(IterableDataset):
    """Iterate over shard files: split across distributed ranks and DataLoader workers
    (shard j goes to the worker j mod (ranks x workers)), decoded, augmented, shuffled
    through a buffer; ``epoch`` reseeds the shard order and the augmentation."""

    def __init__(self, root: str | Path, *, size: int | None = None, shuffle_buffer: int = 256,
                 seed: int = 0, augment: bool = True, loop: bool = False):
        self.root = Path(root)
        self.shards = sorted(self.root.glob("shard-*.tar")) if self.root.is_dir() else []
        if not self.shards:
            raise InputError(f"{root}: no shard-*.tar files (make them with `controlmat dataset synth`)")
        self.size, self.buffer, self.seed, self.augment, self.loop = size, shuffle_buffer, seed, augment, loop
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def my_shards(self) -> list[Path]:
        rank, world = _rank()
        info = get_worker_info()
        wid, nworkers = (info.id, info.num_workers) if info else (0, 1)
        slot, slots = rank * nworkers + wid, world * nworkers
        order = list(self.shards)
        random.Random(self.seed + self.epoch).shuffle(order)
        return order[slot::slots]

    def _samples(self) -> Iterator[dict]:
        rank, _ = _rank()
        info = get_worker_info()
        g = torch.Generator().manual_seed(hash((self.seed, self.epoch, rank, info.id if info else 0)) & 0xFFFFFFFF)
        for path in self.my_shards():
            for files in iter_shard(path):
                m, photo, meta = decode_sample(files)
                if self.augment:
                    m, photo = augment_pair(m, photo, g, self.size)
                yield {"material": m.to_tensor(), "photo": photo, "caption": meta.get("caption", ""),
                       "category": meta.get("category", ""), "key": meta.get("key", "")}

    def __iter__(self) -> Iterator[dict]:
        rng = random.Random(self.seed * 7919 + self.epoch)
        while True:
            buf: list[dict] = []
            for item in self._samples():
                if len(buf) < self.buffer:
                    buf.append(item)
                    continue
                i = rng.randrange(len(buf))
                yield buf[i]
                buf[i] = item
            rng.shuffle(buf)
            yield from buf
            if not self.loop:
                return
            self.epoch += 1


class FolderMaterials(IterableDataset):
    """Real materials (ambientCG, Poly Haven, MatSynth or controlmat folders, detected by
    the foundation's reader) under ``root``, cropped and augmented, with a photo rendered on
    the fly. ``normal`` forces a convention (else 'auto', measured per material)."""

    def __init__(self, root: str | Path, *, size: int = 256, seed: int = 0, normal: str | None = "auto",
                 photo_config: PhotoConfig | None = None, loop: bool = True):
        from controlmat.material.presets import image_files

        self.root = Path(root)
        self.folders = sorted(p for p in self.root.iterdir() if p.is_dir() and image_files(p)) if self.root.is_dir() else []
        if not self.folders:
            raise InputError(f"{root}: no material folders found")
        self.size, self.seed, self.normal, self.config, self.loop = size, seed, normal, photo_config, loop

    def __iter__(self) -> Iterator[dict]:
        from controlmat.data.augment import random_augment
        from controlmat.material.io import read_material

        info = get_worker_info()
        rank, world = _rank()
        slot, slots = rank * (info.num_workers if info else 1) + (info.id if info else 0), world * (info.num_workers if info else 1)
        g = torch.Generator().manual_seed(self.seed + slot)
        folders = self.folders[slot::slots] or self.folders
        cache: dict[Path, MaterialMaps] = {}
        while True:
            for folder in folders:
                if folder not in cache:
                    m = read_material(folder, normal=self.normal, resize=True)
                    cache[folder] = m.resize(min(m.shape[0], 2 * self.size)) if max(m.shape) > 2 * self.size else m
                m = random_augment(cache[folder], g, size=self.size)
                photo, _ = synthesize(m, g, self.config)
                yield {"material": m.to_tensor(), "photo": photo, "caption": "", "category": folder.name,
                       "key": folder.name}
            if not self.loop:
                return
