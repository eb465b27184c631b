"""Sharded datasets of (material, photo) pairs as WebDataset tar files.

Sample k is generated from a generator seeded by (seed, k) alone, so it is the same
whatever the sharding and however many processes run. Shard j holds samples
j * per_shard .. (j + 1) * per_shard - 1 and is named ``shard-{j:06d}.tar``; it is written
under a temporary name and renamed when complete, so an interrupted run leaves no corrupt
shard and a resumed one skips the finished shards.

Each sample (WebDataset convention: files ``{key}.{ext}`` in order) holds
``basecolor.png`` (8-bit sRGB), ``normal.png``, ``height.png`` (16-bit), ``roughness.png``,
``metallic.png``, ``opacity.png`` (8-bit), ``photo.png`` (or ``photo.jpg``) and ``json``
(category, caption, parameters, lighting).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import tarfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from controlmat.data.photos import PhotoConfig, synthesize
from controlmat.data.procedural.mixes import (
    check_mix,
    draw_category,
    mix_categories,
    mix_levels,
    recorded_mix,
)
from controlmat.data.procedural.recipes import make
from controlmat.errors import InputError
from controlmat.material.images import read_image, write_image
from controlmat.material.maps import MaterialMaps

MAP_BITS = {"basecolor": 8, "normal": 16, "height": 16, "roughness": 8, "metallic": 8, "opacity": 8}


def sample_generator(seed: int, k: int) -> torch.Generator:
    """The generator of sample k: seeded from (seed, k) only."""
    digest = hashlib.sha256(f"controlmat-sample:{seed}:{k}".encode()).digest()
    return torch.Generator().manual_seed(int.from_bytes(digest[:8], "little") & ((1 << 63) - 1))


def make_material(seed: int, k: int, size: int, categories: tuple[str, ...] | None = None, mix: int = 1):
    """Sample k's material without its photo: (generator, category, maps, caption,
    parameters), the generator left where the photo's draws begin. ``categories``
    defaults to the mix's (mixes.mix_categories)."""
    g = sample_generator(seed, k)
    category = draw_category(categories or mix_categories(mix), g, mix)
    maps, caption, params = make(category, size, g)
    maps, levels = mix_levels(maps, g, mix)
    if levels is not None:
        params["levels"] = levels
    return g, category, maps, caption, params


def make_sample(seed: int, k: int, size: int, config: PhotoConfig | None = None,
                categories: tuple[str, ...] | None = None, mix: int = 1) -> tuple[MaterialMaps, torch.Tensor, dict]:
    """Sample k: a procedural material, its photo and metadata; ``mix`` picks how the
    category and the overall levels are drawn (data.procedural.mixes)."""
    g, category, maps, caption, params = make_material(seed, k, size, categories, mix)
    photo, light = synthesize(maps, g, config)
    meta = {"key": f"{k:09d}", "seed": seed, "index": k, "category": category, "caption": caption,
            "params": params, "photo": light, "size": size}
    return maps, photo, meta


def _png(pixels: np.ndarray, bits: int) -> bytes:
    import tempfile

    with tempfile.NamedTemporaryFile(suffix=".png") as f:
        write_image(f.name, pixels, bits=bits)
        return Path(f.name).read_bytes()


def encode_sample(maps: MaterialMaps, photo: torch.Tensor, meta: dict, photo_format: str = "png") -> dict[str, bytes]:
    """The files of one sample, lossless maps (16-bit normal and height)."""
    files = {}
    for name, bits in MAP_BITS.items():
        t = getattr(maps, name)
        t = t * 0.5 + 0.5 if name == "normal" else t
        files[f"{name}.png"] = _png(t.numpy().transpose(1, 2, 0), bits)
    arr = np.rint(photo.clamp(0, 1).numpy().transpose(1, 2, 0) * 255).astype(np.uint8)
    buf = io.BytesIO()
    if photo_format == "jpg":
        Image.fromarray(arr).save(buf, format="JPEG", quality=95)
    else:
        Image.fromarray(arr).save(buf, format="PNG")
    files[f"photo.{photo_format}"] = buf.getvalue()
    files["json"] = json.dumps(meta).encode()
    return files


def decode_sample(files: dict[str, bytes]) -> tuple[MaterialMaps, torch.Tensor, dict]:
    """Inverse of :func:`encode_sample`."""
    import tempfile

    def img(data: bytes, ext: str) -> torch.Tensor:
        with tempfile.NamedTemporaryFile(suffix="." + ext) as f:
            f.write(data)
            f.flush()
            return torch.from_numpy(read_image(f.name).pixels.transpose(2, 0, 1).copy())

    maps = {name: img(files[f"{name}.png"], "png") for name in MAP_BITS}
    normal = maps.pop("normal") * 2 - 1
    photo_key = "photo.png" if "photo.png" in files else "photo.jpg"
    photo = img(files[photo_key], photo_key.split(".")[-1])
    meta = json.loads(files["json"])
    m = MaterialMaps(normal=normal, meta={"category": meta.get("category"), "caption": meta.get("caption")}, **maps)
    return m, photo, meta


def shard_name(j: int) -> str:
    return f"shard-{j:06d}.tar"


@dataclass
class ProceduralSource:
    """The samples of a procedural dataset: ``source(k)`` is make_sample's sample k."""

    seed: int
    size: int
    config: PhotoConfig | None = None
    mix: int = 1

    def __call__(self, k: int) -> tuple[MaterialMaps, torch.Tensor, dict]:
        return make_sample(self.seed, k, self.size, self.config, mix=self.mix)


def write_shard(out: Path, j: int, source, per_shard: int, count: int, photo_format: str = "png") -> Path:
    """Write shard j (samples ``source(k)``) atomically; returns its path."""
    path = out / shard_name(j)
    tmp = out / f".{shard_name(j)}.tmp-{os.getpid()}"
    try:
        with tarfile.open(tmp, "w") as tar:
            for k in range(j * per_shard, min(count, (j + 1) * per_shard)):
                maps, photo, meta = source(k)
                for ext, data in encode_sample(maps, photo, meta, photo_format).items():
                    info = tarfile.TarInfo(f"{meta['key']}.{ext}")
                    info.size, info.mtime = len(data), 0
                    tar.addfile(info, io.BytesIO(data))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def check_shard_args(count: int, size: int, shard: tuple[int, int], jobs: int) -> None:
    """Refuse what no dataset command can make, before anything is written."""
    if count < 1:
        raise InputError("--count must be at least 1")
    if jobs < 1:
        raise InputError(f"--jobs must be at least 1, got {jobs}")
    if not 16 <= size <= 2048 or size % 8:
        raise InputError(f"--size must be a multiple of 8 between 16 and 2048, got {size}")
    i, n = shard
    if not 0 <= i < n:
        raise InputError(f"--shard I/N needs 0 <= I < N, got {i}/{n}")


def write_dataset(out: str | os.PathLike, info: dict, source, *, keys: tuple[str, ...], shard: tuple[int, int],
                  per_shard: int, config: PhotoConfig, photo_format: str = "png", progress=None,
                  jobs: int = 1, old_info=None) -> list[Path]:
    """The shards of ``shard`` (I, N) not yet written (every shard j with j % N == I),
    ``source(k)`` giving sample k, in ``jobs`` one-thread processes; ``info`` goes to
    dataset.json, and a folder whose dataset.json differs from it on ``keys`` is refused
    (``old_info`` normalises an older record first)."""
    count = info["count"]
    i, n = shard
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    info_path = out / "dataset.json"
    if info_path.exists():
        old = json.loads(info_path.read_text())
        if old_info is not None:
            old = old_info(old)
        for key in keys:
            if old.get(key) != info[key]:
                raise InputError(f"{out} holds a dataset made with {key}={old.get(key)}, not {info[key]}; "
                                 "use another --out or the same settings to resume")
    else:
        tmp = out / f".dataset.json.tmp-{os.getpid()}"
        tmp.write_text(json.dumps(info, indent=2) + "\n")
        os.replace(tmp, info_path)
    shards = [j for j in range(i, -(-count // per_shard), n) if not (out / shard_name(j)).exists()]
    if shards and count >= 2 * per_shard:
        from controlmat.data.photos import warm_up

        warm_up(config)  # the one-off prefiltering, before the first shard
    tasks = [(out, j, source, per_shard, count, photo_format) for j in shards]
    written = []
    with _shard_pool(min(jobs, len(tasks))) as pool:
        for path, j, seconds in (pool.imap_unordered if pool else map)(_timed_shard, tasks):
            written.append(path)
            if progress:
                progress(j, seconds)
    return sorted(written)


def synth(out: str | os.PathLike, count: int, size: int = 256, seed: int = 0, *, shard: tuple[int, int] = (0, 1),
          per_shard: int = 100, envmap_dir: str | None = None, photo_format: str = "png",
          progress=None, mix: int = 1, jobs: int = 1, self_occlusion: bool = True) -> list[Path]:
    """Generate the shards of a dataset of ``count`` samples that belong to ``shard``
    (I, N): every shard j with j % N == I; finished shards are skipped (resume). ``mix``
    is the data mix, data.procedural.mixes; ``self_occlusion``: the photos' relief shadows
    itself (data.photos.PhotoConfig; datasets made before it record none, and had none).

    ``jobs`` > 1 writes that many shards at once, each in a worker process of one thread.
    A sample's ops are small, so one thread each uses the cores best, while processes of
    several threads each on the same cores spin against each other (beside a two-thread
    job on two cores, a sample took 7-9 s at two threads and 1.1 s at one). Whatever
    ``jobs`` is, the materials, metadata and captions are the same byte for byte (sample k
    depends on (seed, k) only); a photo can differ by an 8-bit step or two, because the
    renderer's float sums run in another order at another thread count."""
    check_shard_args(count, size, shard, jobs)
    check_mix(mix)
    info = {"format": "controlmat-shards", "version": 1, "count": count, "size": size, "seed": seed,
            "per_shard": per_shard, "mix": mix, "categories": list(mix_categories(mix)), "envmap_dir": envmap_dir,
            "self_occlusion": bool(self_occlusion)}

    def normalised(old: dict) -> dict:
        return {**old, "mix": recorded_mix(old), "self_occlusion": bool(old.get("self_occlusion", False))}

    config = PhotoConfig(envmap_dir=envmap_dir, self_occlusion=bool(self_occlusion))
    return write_dataset(out, info, ProceduralSource(seed, size, config, mix),
                         keys=("count", "size", "seed", "per_shard", "mix", "self_occlusion"), shard=shard,
                         per_shard=per_shard, config=config, photo_format=photo_format, progress=progress,
                         jobs=jobs, old_info=normalised)


def real(materials: str | os.PathLike, out: str | os.PathLike, count: int, size: int = 256, seed: int = 0, *,
         split: str = "train", balance: str = "none", shard: tuple[int, int] = (0, 1), per_shard: int = 100,
         envmap_dir: str | None = None, photo_format: str = "png", progress=None, jobs: int = 1,
         self_occlusion: bool = True) -> list[Path]:
    """Generate the shards of a dataset of ``count`` views of the real materials under
    ``materials`` (data.real: the ``split`` by its val.txt, a material per sample drawn
    uniformly or by category with ``balance``), sharded, resumable and deterministic as
    :func:`synth` is. dataset.json records the materials' names, so that a resumed run
    over another set of materials is refused."""
    from controlmat.data.real import RealSource, material_category, material_folders

    check_shard_args(count, size, shard, jobs)
    folders = material_folders(materials, split)
    config = PhotoConfig(envmap_dir=envmap_dir, self_occlusion=bool(self_occlusion))
    source = RealSource(folders, seed, size, config, balance)
    names = [f.name for f in folders]
    info = {"format": "controlmat-shards", "version": 1, "source": "real", "count": count, "size": size,
            "seed": seed, "per_shard": per_shard, "materials_dir": str(materials), "split": split,
            "balance": balance, "materials": names,
            "categories": sorted({material_category(f) for f in folders}), "envmap_dir": envmap_dir,
            "self_occlusion": bool(self_occlusion)}
    return write_dataset(out, info, source,
                         keys=("source", "count", "size", "seed", "per_shard", "split", "balance", "materials",
                               "self_occlusion"),
                         shard=shard, per_shard=per_shard, config=config, photo_format=photo_format,
                         progress=progress, jobs=jobs)


@contextlib.contextmanager
def _shard_pool(workers: int):
    """A pool of ``workers`` one-thread processes, or (for one) no pool: the caller maps in
    this process. Finished, the pool is closed and joined, so its workers end on their own:
    a terminated pool ends them by SIGTERM, which the CLI's handler (inherited) raises in
    each, and their tracebacks were printed after every dataset. Interrupted, it is
    terminated: a worker then removes its unfinished shard as it unwinds."""
    import multiprocessing

    if workers <= 1:
        yield None
        return
    # fork where there is one: the workers inherit the environments prefiltered before
    ctx = multiprocessing.get_context("fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn")
    pool = ctx.Pool(workers, initializer=_one_thread)
    try:
        yield pool
    except BaseException:
        pool.terminate()
        raise
    else:
        pool.close()
    finally:
        pool.join()


def _one_thread() -> None:
    torch.set_num_threads(1)


def _timed_shard(task: tuple) -> tuple[Path, int, float]:
    t = time.perf_counter()
    path = write_shard(*task)
    return path, task[1], time.perf_counter() - t


def iter_shard(path: Path) -> Iterator[dict[str, bytes]]:
    """The samples of one tar shard as {ext: bytes} dicts (grouped by key)."""
    current, files = None, {}
    with tarfile.open(path, "r") as tar:
        for member in tar:
            if not member.isfile():
                continue
            key, _, ext = member.name.partition(".")
            if current is not None and key != current:
                yield files
                files = {}
            current = key
            f = tar.extractfile(member)
            files[ext] = f.read() if f is not None else b""
    if files:
        yield files
