"""`controlmat demo`: what the project can show before the shipped model lands.

It makes a tileable procedural brick material (the project's own generator, no files
needed), writes it in the capture output layout (maps, material.json, previews: studio
render, clay, 2 x 2 tiling; every export), and describes it with `controlmat info`.
When the trained model ships, the demo captures a material from a photo instead.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch


def run(out: Path, size: int, seed: int) -> int:
    from controlmat.data.procedural.recipes import make
    from controlmat.material.info import describe
    from controlmat.outputs import write_result

    maps, caption, params = make("brick", size, torch.Generator().manual_seed(seed))
    maps.meta.update(seed=seed)
    dst = out / "demo_bricks"
    write_result(maps, dst, meta={"task": "demo", "caption": caption, "params": params,
                                  "options": {"command": "controlmat demo", "size": size, "seed": seed}},
                 exports=["glb", "mtlx", "usda", "zip"], overwrite=True)
    print(describe(dst))
    print(f"\nwrote {dst}: {caption}")
    print(f"  files: {', '.join(sorted(p.name for p in dst.iterdir()))}")
    print("  open demo_bricks.glb in any glTF viewer; render.png, clay.png and tiled.png are previews")
    print("The trained capture model is not shipped yet: this demo shows the procedural data generator, "
          "the renderer's previews, the exports and `controlmat info`.")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="write and describe a procedural demo material")
    p.add_argument("-o", "--out", default="demo_out", help="output folder (default: demo_out)")
    p.add_argument("--size", type=int, default=512)
    p.add_argument("--seed", type=int, default=17, help="recipe seed (default 17: red running-bond bricks)")
    p.set_defaults(func=lambda a: run(Path(a.out), a.size, a.seed))
