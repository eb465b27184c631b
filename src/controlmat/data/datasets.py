"""Training data loaders: shards of (material, photo) pairs (`dataset synth`, `dataset
real`), alone or several mixed by share.

They yield dicts: ``material`` (9, S, S) in [-1, 1], ``photo`` (3, S, S) sRGB in [0, 1],
``caption`` and ``category``. Augmentation keeps maps and photo aligned: the same crop,
rotation and flip are applied to both (normals rotated as vectors). Real materials are
photographed when their shards are written rather than on the fly: a photo costs more than
a training step's share of a sample, and the shards serve every stage.
"""

from __future__ import annotations

import bisect
import dataclasses
import itertools
import json
import math
import random
from collections.abc import Iterator
from pathlib import Path

import torch
from torch.utils.data import IterableDataset, get_worker_info

from controlmat.data.augment import flip_horizontal, rot90, rotate_hue
from controlmat.data.photos import PhotoConfig, synthesize
from controlmat.data.procedural.mixes import redraw_levels, scale_relief
from controlmat.data.shards import decode_sample, iter_shard
from controlmat.errors import InputError
from controlmat.material.maps import MaterialMaps


def _rank() -> tuple[int, int]:
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


def augment_pair(m: MaterialMaps, photo: torch.Tensor, g: torch.Generator, size: int | None,
                 hue: float = 0.0, zoom: float = 0.0) -> tuple[MaterialMaps, torch.Tensor]:
    """The same random crop, rotation and flip for the material and its photo; with
    probability ``hue``, the same random hue turn of its basecolor and photo (rotate_hue);
    with probability ``zoom``, both halved in size before the crop (antialiased; the
    material wraps at its borders, the photo, lit unevenly, does not), where they are at
    least twice ``size``: the structures then look as small as in a photo
    taken from further away. ``zoom`` 0 draws nothing, so older streams are unchanged."""
    k = int(torch.randint(0, 4, (), generator=g))
    flip = bool(torch.randint(0, 2, (), generator=g))
    m = rot90(m, k)
    photo = torch.rot90(photo, k, dims=(-2, -1))
    if flip:
        m, photo = flip_horizontal(m), torch.flip(photo, dims=(-1,))
    if zoom > 0 and float(torch.rand((), generator=g)) < zoom and size is not None and min(m.shape) >= 2 * size:
        h, w = m.shape[0] // 2, m.shape[1] // 2
        m = m.resize(h, w)
        photo = torch.nn.functional.interpolate(photo[None], size=(h, w), mode="bilinear", antialias=True)[0]
    if size is not None and size < max(m.shape):
        h, w = m.shape
        top = int(torch.randint(0, h - size + 1, (), generator=g))
        left = int(torch.randint(0, w - size + 1, (), generator=g))
        m = m.crop(top, left, size, size, wrap=False)
        photo = photo[:, top : top + size, left : left + size]
    if hue > 0 and float(torch.rand((), generator=g)) < hue:
        angle = (2 * float(torch.rand((), generator=g)) - 1) * math.pi
        m = dataclasses.replace(m, basecolor=rotate_hue(m.basecolor, angle))
        photo = rotate_hue(photo, angle)
    return m, photo


def swap_relief(m: MaterialMaps, other: MaterialMaps) -> MaterialMaps:
    """``m``'s relief (normal, height; and its opacity) under ``other``'s basecolor,
    roughness and metallic: a material whose colour layout says nothing of where its
    relief is (ShardDataset's ``relief_swap``)."""
    if other.shape != m.shape:
        raise ValueError(f"swap_relief needs materials of one size, not {m.shape} and {other.shape}")
    return dataclasses.replace(m, basecolor=other.basecolor, roughness=other.roughness, metallic=other.metallic,
                               meta=dict(m.meta))


def flip_relief(m: MaterialMaps) -> MaterialMaps:
    """``m`` with its relief turned inside out (height 1 - h, the normals' slopes negated;
    colours and opacity kept): what was raised is sunk, so a colour layout that showed
    where the relief is no longer tells which way it goes (ShardDataset's ``relief_flip``)."""
    n = m.normal.clone()
    n[..., :2, :, :] = -n[..., :2, :, :]
    low, high = m.height_range
    return dataclasses.replace(m, normal=n, height=1.0 - m.height, height_range=(-high, -low), meta=dict(m.meta))


#: How flat relief_flatten makes a relief: its slopes scaled by a draw from U(0, FLATTEN_MAX).
FLATTEN_MAX = 0.1


def flatten_relief(m: MaterialMaps, factor: float) -> MaterialMaps:
    """``m`` with its relief ``factor`` times as deep (the normals' slopes and the height
    range scaled; the height map, normalised to [0, 1], its colours and opacity kept): near
    0, a flat material that still shows the colour layout of a bumpy one, so that a
    network learns colour edges alone are no relief (ShardDataset's ``relief_flatten``).
    The real set's shallow materials (terrazzo, glazed tiles) are such."""
    if not 0 <= factor <= 1:
        raise ValueError(f"flatten_relief needs a factor in [0, 1], not {factor}")
    low, high = m.height_range
    return dataclasses.replace(m, normal=scale_relief(m.normal, factor), height_range=(low * factor, high * factor),
                               meta=dict(m.meta))


def invert_albedo(m: MaterialMaps) -> MaterialMaps:
    """``m`` with its basecolor's brightness turned over: each pixel's luminance L becomes
    lo + hi - L (lo, hi: the map's darkest and lightest), its chroma (the channels' offsets
    from L) kept, clamped to [0, 1]; relief, roughness, metallic and opacity kept. The
    layout stays where it was (mortar and grout still low) while what was dark is light: a
    recipe's "the low parts are the dark ones" stops coming with the material, as on real
    sets, where the raised parts are as often the darker (ShardDataset's ``albedo_invert``).
    Without clamping it is its own inverse and turns the sign of the luminance's correlation
    with any map."""
    from controlmat.render.tonemap import luminance

    lum = luminance(m.basecolor)
    lo, hi = lum.amin(dim=(-2, -1), keepdim=True), lum.amax(dim=(-2, -1), keepdim=True)
    base = (m.basecolor + (lo + hi - 2 * lum)).clamp(0, 1)
    return dataclasses.replace(m, basecolor=base, meta=dict(m.meta))


def recorded_photo_config(root: str | Path) -> tuple[PhotoConfig, str | None]:
    """The photo settings a shard folder's dataset.json records (its environment-map
    folder, as given to ``dataset synth``, tried from the working directory and then from
    the folder, and whether the relief shadows itself: not in datasets made before that
    was recorded, whose photos had none), and the recorded folder when it is not found
    (then procedural skies only)."""
    p = Path(root) / "dataset.json"
    info = json.loads(p.read_text()) if p.is_file() else {}
    occluded = bool(info.get("self_occlusion", False)) if info else PhotoConfig.self_occlusion
    recorded = info.get("envmap_dir")
    if not recorded:
        return PhotoConfig(self_occlusion=occluded), None
    for base in (Path.cwd(), Path(root)):
        if (base / recorded).is_dir():
            return PhotoConfig(envmap_dir=str((base / recorded).resolve()), self_occlusion=occluded), None
    return PhotoConfig(self_occlusion=occluded), recorded


def _reader_slot() -> tuple[int, int, int]:
    """(this reader's index, the readers' count, its DataLoader worker id): rank x workers."""
    rank, world = _rank()
    info = get_worker_info()
    wid, nworkers = (info.id, info.num_workers) if info else (0, 1)
    return rank * nworkers + wid, world * nworkers, wid


def _items_to_skip(start_batches: tuple[int, int] | None, start: int) -> int:
    """The items this reader skips to resume: ``start`` without a batch position; with
    (batches consumed, batch size), this DataLoader worker's share, the batches coming
    from the workers in turn."""
    if start_batches is None:
        return start
    n, bs = start_batches
    info = get_worker_info()
    if info is None:
        return n * bs
    return -(-(n - info.id) // info.num_workers) * bs if n > info.id else 0


def _hit(share: float, g: torch.Generator) -> bool:
    """Whether this sample is among the ``share`` that an augmentation changes; a share of 0
    draws nothing from ``g``, so the streams made before an augmentation existed stay as they were."""
    return share > 0 and float(torch.rand((), generator=g)) < share


class ShardDataset(IterableDataset):
    """Iterate over shard files: split across distributed ranks and DataLoader workers
    (shard j goes to the worker j mod (ranks x workers)), shuffled through a buffer of
    undecoded samples, then decoded and augmented (``hue``: the share of samples whose
    basecolor and photo are hue-turned; ``zoom``: the share shown at half size;
    ``relief_swap``: the share whose relief is put under the previous sample's basecolor,
    roughness and metallic (swap_relief) and photographed anew with ``photo_config``
    (data.photos.synthesize; default: the folder's recorded settings), so that a network
    must find the relief in the shading, not in the colour layout; ``relief_flip``: the
    share whose relief is turned inside out (flip_relief, after any swap) and photographed
    anew, so that the layout may still say where the relief is but only the shading which
    way it goes; ``relief_flatten``: the share whose relief is made nearly flat
    (flatten_relief, after any swap and flip, slopes times U(0, FLATTEN_MAX)) and
    photographed anew, so that colour edges without shading are not taken for relief;
    ``level_redraw``: the share whose overall levels (albedo brightness and chroma,
    roughness, relief depth) are redrawn as mix 2 draws them (data.procedural.mixes.
    redraw_levels, after any swap) and photographed anew, so that the levels no longer
    come with the category and must be read from the photo; ``albedo_invert``: the share
    whose basecolor's brightness is turned over (invert_albedo, after any level redraw,
    light parts dark and dark light, the relief kept) and photographed anew, so that the
    layout may still say where the low parts are but not whether they are the dark ones;
    ``normalize_height``:
    each crop's height stretched to [0, 1]); ``epoch`` reseeds the shard order.

    The stream is a pure function of (seed, epoch, rank, worker): the augmentation of the
    i-th item is seeded from i, so ``start`` (items to skip, a resumed training run's data
    position) skips without decoding and the run continues exactly where it stopped.
    """

    def __init__(self, root: str | Path, *, size: int | None = None, shuffle_buffer: int = 256,
                 seed: int = 0, augment: bool = True, loop: bool = False, start: int = 0,
                 start_batches: tuple[int, int] | None = None, hue: float = 0.0,
                 normalize_height: bool = False, zoom: float = 0.0, relief_swap: float = 0.0,
                 relief_flip: float = 0.0, relief_flatten: float = 0.0, level_redraw: float = 0.0,
                 albedo_invert: float = 0.0, photo_config: PhotoConfig | None = None):
        self.root = Path(root)
        self.shards = sorted(self.root.glob("shard-*.tar")) if self.root.is_dir() else []
        if not self.shards:
            raise InputError(f"{root}: no shard-*.tar files (make them with `controlmat dataset synth`)")
        self.size, self.buffer, self.seed, self.augment, self.loop = size, shuffle_buffer, seed, augment, loop
        self.epoch, self.start, self.hue, self.zoom = 0, start, hue, zoom
        self.normalize_height = normalize_height
        self.relief_swap, self.relief_flip, self.relief_flatten = relief_swap, relief_flip, relief_flatten
        self.level_redraw, self.albedo_invert = level_redraw, albedo_invert
        #: whether some samples change and are photographed anew
        self.reshoots = max(relief_swap, relief_flip, relief_flatten, level_redraw, albedo_invert) > 0
        #: the recorded environment-map folder when it is not found (new photos then use skies only)
        self.missing_envmaps: str | None = None
        self.photo_config = photo_config
        if photo_config is None and self.reshoots:
            self.photo_config, self.missing_envmaps = recorded_photo_config(self.root)
        #: (batches already consumed, batch size): with DataLoader workers the batches come
        #: from the workers in turn, so worker w skips its own share.
        self.start_batches = start_batches

    def _slot(self) -> tuple[int, int, int]:
        return _reader_slot()

    def my_shards(self, epoch: int | None = None) -> list[Path]:
        slot, slots, _ = self._slot()
        order = list(self.shards)
        random.Random(self.seed + (self.epoch if epoch is None else epoch)).shuffle(order)
        mine = order[slot::slots]
        return mine or [order[slot % len(order)]]  # more readers than shards: share some

    def _raw(self) -> Iterator[dict[str, bytes]]:
        """Undecoded samples, shuffled through the buffer, epoch after epoch if looping."""
        epoch = self.epoch
        while True:
            rng = random.Random(self.seed * 7919 + epoch)
            buf: list[dict[str, bytes]] = []
            for path in self.my_shards(epoch):
                for files in iter_shard(path):
                    if len(buf) < self.buffer:
                        buf.append(files)
                        continue
                    i = rng.randrange(len(buf))
                    yield buf[i]
                    buf[i] = files
            rng.shuffle(buf)
            yield from buf
            if not self.loop:
                return
            epoch += 1

    def _skip(self) -> int:
        return _items_to_skip(self.start_batches, self.start)

    def __iter__(self) -> Iterator[dict]:
        slot, _, _ = self._slot()
        skip = self._skip()
        swapping = self.augment and self.relief_swap > 0
        reshooting = self.augment and self.reshoots
        previous: MaterialMaps | None = None  # the stream's previous material, as decoded
        for i, files in enumerate(self._raw()):
            if i < skip:
                if swapping and i == skip - 1:  # a resumed stream swaps with the same partner
                    previous = decode_sample(files)[0]
                continue
            m, photo, meta = decode_sample(files)
            if self.augment:
                g = torch.Generator().manual_seed((self.seed * 1_000_003 + slot * 7_919 + i) & 0x7FFFFFFFFFFFFFFF)
                if reshooting:  # its own generator: the crops and turns stay those of the plain stream
                    gs = torch.Generator().manual_seed((self.seed * 1_000_033 + slot * 7_927 + i) & 0x7FFFFFFFFFFFFFFF)
                    decoded, changed = m, False
                    if _hit(self.relief_swap, gs) and previous is not None and previous.shape == m.shape:
                        m, changed = swap_relief(m, previous), True
                    if _hit(self.level_redraw, gs):
                        m, changed = redraw_levels(m, gs)[0], True
                    if _hit(self.albedo_invert, gs):
                        m, changed = invert_albedo(m), True
                    if _hit(self.relief_flip, gs):
                        m, changed = flip_relief(m), True
                    if _hit(self.relief_flatten, gs):
                        m, changed = flatten_relief(m, FLATTEN_MAX * float(torch.rand((), generator=gs))), True
                    if changed:
                        photo, _ = synthesize(m, gs, self.photo_config)
                    previous = decoded
                m, photo = augment_pair(m, photo, g, self.size, self.hue, self.zoom)
            if self.normalize_height:
                m = m.normalized_height()
            yield {"material": m.to_tensor(), "photo": photo, "caption": meta.get("caption", ""),
                   "category": meta.get("category", ""), "key": meta.get("key", "")}


def parse_data_mix(text: str) -> list[tuple[str, float]]:
    """``DIR[@W],DIR[@W],...`` as (folder, share) pairs, the shares normalised to sum to 1
    (a folder without ``@W`` weighs 1): ``real256@0.8,proc256@0.2`` trains on 80% real
    and 20% procedural samples. One folder is the plain ``--data DIR``."""
    parts = []
    for item in (p.strip() for p in text.split(",")):
        if not item:
            raise InputError(f"--data {text!r}: an empty entry; give DIR or DIR@WEIGHT, separated by commas")
        path, at, weight = item.rpartition("@") if "@" in item else (item, "", "1")
        try:
            w = float(weight)
        except ValueError:
            raise InputError(f"--data {item!r}: the weight after @ must be a number, not {weight!r}") from None
        if not math.isfinite(w) or w <= 0:
            raise InputError(f"--data {item!r}: the weight after @ must be above 0")
        parts.append((path, w))
    total = sum(w for _, w in parts)
    return [(p, w / total) for p, w in parts]


class MixedDataset(IterableDataset):
    """Samples drawn from several datasets by share: item i of the stream comes from the
    dataset that a draw seeded by (seed, reader, i) picks, so the stream is a pure function
    of (seed, epoch, reader) as each part's is, and a resumed run (``start_batches``) replays
    the draws of the items it skips to start each part where it stopped."""

    def __init__(self, parts: list[tuple[IterableDataset, float]], *, seed: int = 0,
                 start_batches: tuple[int, int] | None = None):
        if not parts:
            raise ValueError("MixedDataset needs at least one dataset")
        self.parts, self.seed, self.start_batches = parts, seed, start_batches
        self.cumulative = list(itertools.accumulate(w for _, w in parts))

    def _pick(self, slot: int, i: int) -> int:
        u = random.Random(f"controlmat-mix:{self.seed}:{slot}:{i}").random() * self.cumulative[-1]
        return min(bisect.bisect_right(self.cumulative, u), len(self.parts) - 1)

    def __iter__(self) -> Iterator[dict]:
        slot = _reader_slot()[0]
        skip = _items_to_skip(self.start_batches, 0)
        counts = [0] * len(self.parts)
        for i in range(skip):
            counts[self._pick(slot, i)] += 1
        streams = []
        for (ds, _), n in zip(self.parts, counts, strict=True):
            ds.start, ds.start_batches = n, None  # this reader's copy: start where it stopped
            streams.append(iter(ds))
        i = skip
        while True:
            try:
                yield next(streams[self._pick(slot, i)])
            except StopIteration:
                return
            i += 1
