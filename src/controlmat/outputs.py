"""The output layout of `controlmat capture` and `controlmat generate` (a contract that
evaluation tools rely on): ``OUT/<name>[_k]/`` holding the maps in the controlmat preset,
``material.json``, previews (``render.png`` under the studio rig, ``clay.png``, ``tiled.png``
a 2 x 2 tiling) and the requested exports. Each folder is written atomically."""

from __future__ import annotations

import os
from pathlib import Path

import torch

from controlmat.material.export import write_exports
from controlmat.material.io import write_material
from controlmat.material.maps import MaterialMaps

PREVIEW_SIZE = 512


def write_previews(maps: MaterialMaps, folder: Path, size: int = PREVIEW_SIZE) -> list[Path]:
    """render.png (studio), clay.png (sun, grey clay) and tiled.png (2 x 2, sun)."""
    from controlmat.material.images import write_image
    from controlmat.render.previews import preview
    from controlmat.render.tonemap import to_display

    size = min(size, max(maps.shape))
    out = []
    jobs = (("render", {"light": "studio", "size": size}),
            ("clay", {"light": "sun", "clay_render": True, "size": size}),
            ("tiled", {"light": "sun", "tile": 2, "size": size}))
    with torch.no_grad():
        for name, kwargs in jobs:
            rgb = to_display(preview(maps, **kwargs))
            write_image(folder / f"{name}.png", rgb.numpy().transpose(1, 2, 0))
            out.append(folder / f"{name}.png")
    return out


def output_name(stem: str, k: int, samples: int) -> str:
    return stem if samples == 1 else f"{stem}_{k}"


def write_result(maps: MaterialMaps, dst: str | os.PathLike, *, meta: dict, exports: list[str],
                 previews: bool = True, overwrite: bool = False, bits: int | None = None) -> Path:
    """Write one material folder of the capture/generate layout."""
    dst = Path(dst)

    def hook(tmp: Path, files: dict[str, str]) -> None:
        if previews:
            write_previews(maps, tmp)
        write_exports(maps, tmp, files, exports, name=dst.name)

    return write_material(maps, dst, overwrite=overwrite, bits=bits, hook=hook,
                          extra={"options": meta.get("options", {}), "generation": meta})
