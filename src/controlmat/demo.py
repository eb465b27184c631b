"""`controlmat demo`: what the project can show before the shipped model lands.

It makes a tileable procedural brick material (the project's own, no files needed),
writes it with material.json, renders previews (studio render, clay, 2 x 2 tiling) and
every export, and describes it with `controlmat info`.
When the trained model ships, the demo captures a material from a photo instead.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from controlmat.data.procedural.noise import fbm
from controlmat.material.maps import MaterialMaps, srgb_to_linear


def procedural_bricks(size: int = 512, seed: int = 0, rows: int = 8) -> MaterialMaps:
    """Running-bond bricks with mortar, periodic by construction (a demo recipe)."""
    g = torch.Generator().manual_seed(seed)
    y = (torch.arange(size, dtype=torch.float32) + 0.5) / size
    x = y.clone()
    yy, xx = torch.meshgrid(y, x, indexing="ij")
    row = torch.floor(yy * rows)
    cols = rows // 2
    xs = xx * cols + 0.5 * (row % 2)
    col = torch.floor(xs) % cols
    fy = yy * rows - row
    fx = xs - torch.floor(xs)
    mortar_w = 0.06
    edge = torch.minimum(torch.minimum(fx, 1 - fx) * 2 / rows * cols, torch.minimum(fy, 1 - fy))
    brick = torch.clamp((edge - mortar_w / 2) / 0.03, 0, 1)
    # One random tone per brick, periodic because (row, col) indices wrap.
    tones = torch.rand(rows, cols, generator=g)
    tone = tones[row.long() % rows, col.long()]
    grain = fbm(size, 8, 5, generator=g)
    dirt = fbm(size, 2, 4, generator=g)
    red = torch.stack([0.55 + 0.15 * tone, 0.22 + 0.08 * tone, 0.15 + 0.05 * tone])
    mortar = torch.stack([torch.full_like(tone, v) for v in (0.62, 0.60, 0.56)])
    base = red * brick + mortar * (1 - brick)
    base = base * (0.8 + 0.4 * grain) * (0.85 + 0.3 * dirt)
    height = 0.35 + 0.55 * brick * (0.9 + 0.1 * grain) + 0.05 * grain
    roughness = 0.75 + 0.15 * (1 - brick) + 0.08 * (grain - 0.5)
    return MaterialMaps.from_maps(
        basecolor=base.clamp(0, 1),
        height=height[None].clamp(0, 1),
        roughness=roughness[None].clamp(0, 1),
        meta={"tileable": True, "seed": seed, "source": {"procedural": "demo bricks"}},
    )


def write_previews(maps: MaterialMaps, folder: Path) -> None:
    """render.png (studio), clay.png (sun) and tiled.png (2 x 2, seams would show)."""
    from controlmat.material.images import write_image
    from controlmat.render.previews import preview
    from controlmat.render.tonemap import to_display

    size = max(maps.shape)
    for name, kwargs in (("render", {"light": "studio"}), ("clay", {"light": "sun", "clay_render": True}),
                         ("tiled", {"light": "sun", "tile": 2, "size": size})):
        rgb = to_display(preview(maps, **kwargs))
        write_image(folder / f"{name}.png", rgb.numpy().transpose(1, 2, 0))


def run(out: Path, size: int, seed: int) -> int:
    from controlmat.material.export import write_exports
    from controlmat.material.info import describe
    from controlmat.material.io import write_material

    maps = procedural_bricks(size, seed)
    dst = out / "demo_bricks"

    def hook(tmp: Path, files: dict[str, str]) -> None:
        write_previews(maps, tmp)
        write_exports(maps, tmp, files, ["glb", "mtlx", "usda", "zip"], name="demo_bricks")

    write_material(maps, dst, overwrite=True, hook=hook,
                   extra={"options": {"command": "controlmat demo", "size": size}})
    print(describe(dst))
    mean_lin = float(srgb_to_linear(maps.basecolor).mean())
    print(f"\nwrote {dst}: {', '.join(sorted(p.name for p in dst.iterdir()))}")
    print(f"(mean linear albedo {mean_lin:.3f}; open demo_bricks.glb in any glTF viewer)")
    print("The trained capture model is not shipped yet: this demo shows the material format, "
          "the renderer's previews, the exports and `controlmat info` on a procedural material.")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="write and describe a procedural demo material")
    p.add_argument("-o", "--out", default="demo_out", help="output folder (default: demo_out)")
    p.add_argument("--size", type=int, default=512)
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=lambda a: run(Path(a.out), a.size, a.seed))
