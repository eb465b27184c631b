"""`controlmat demo`: the main job on the shipped model, with nothing to download.

It makes a tileable procedural brick material (the project's own generator: no files
needed), renders a photo of it under a light that training never saw, captures a material
from that photo with the shipped model (tileable, 512 px by default), and writes the
captured material in the capture output layout (maps, material.json, previews, every
export), with the photo and the ground truth beside it and their differences printed.
Without a shipped model it writes the procedural material itself and says so.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import torch


def _photo(maps) -> torch.Tensor:
    import torch

    from controlmat.render.lights import procedural_sky
    from controlmat.render.shading import Camera, render
    from controlmat.render.tonemap import to_display

    sky = procedural_sky(128, sun_elevation=50, sun_azimuth=35, overcast=0.25)
    with torch.no_grad():
        return to_display(render(maps, [sky], Camera(fov=40.0))).clamp(0, 1)


def run(out: Path, size: int, seed: int, steps: int = 50) -> int:
    import torch

    from controlmat.data.procedural.recipes import make
    from controlmat.material.images import write_image
    from controlmat.material.info import describe
    from controlmat.models.shipped import SHIPPED
    from controlmat.outputs import write_result

    maps, caption, params = make("brick", size, torch.Generator().manual_seed(seed))
    maps.meta.update(seed=seed)
    out.mkdir(parents=True, exist_ok=True)
    truth = out / "demo_bricks_truth"
    write_result(maps, truth, meta={"task": "demo", "caption": caption, "params": params,
                                    "options": {"command": "controlmat demo", "size": size, "seed": seed}},
                 exports=[], overwrite=True)
    if not (SHIPPED / "bundle.json").is_file():
        print(describe(truth))
        print(f"\nwrote {truth}: {caption}")
        print("No trained model is shipped in this checkout: the demo wrote the procedural material only.")
        return 0
    from controlmat.eval.metrics import map_rmse, seam_score
    from controlmat.models.bundle import load_bundle
    from controlmat.pipeline import SamplingOptions, capture, scales, total_units
    from controlmat.progress import ProgressBar

    photo = _photo(maps)
    write_image(out / "demo_photo.png", photo.numpy().transpose(1, 2, 0))
    bundle = load_bundle(SHIPPED).channels_last()
    options = SamplingOptions(size=(size, size), steps=steps, seed=0, tileable=True)
    print(f"capturing a {size} px demo material from {out / 'demo_photo.png'} with the shipped model", flush=True)
    bar = ProgressBar(total_units(bundle, scales(bundle, (size, size), options), options), "demo")
    t0 = time.perf_counter()
    try:
        result = capture(photo, bundle, options, progress=bar)[0]
    finally:
        bar.close()
    seconds = time.perf_counter() - t0
    dst = out / "demo_bricks"
    result.meta["photo"] = str(out / "demo_photo.png")
    write_result(result.maps, dst, meta=result.meta, exports=["glb", "mtlx", "usda", "zip"], overwrite=True)
    err = map_rmse(result.maps, maps)
    print(describe(dst))
    print(f"\ncaptured {dst} from {out / 'demo_photo.png'} in {seconds:.1f} s ({caption}; ground truth in {truth})")
    print("  RMSE against the ground truth: " + ", ".join(f"{k} {err[k]:.3f}" for k in
                                                          ("basecolor", "normal", "height", "roughness", "metallic")))
    print(f"  seam score of the 2x2 tiling (1.0 = no seam): {seam_score(result.maps.basecolor):.3f}")
    print(f"  open {dst.name}.glb in any glTF viewer; render.png, clay.png and tiled.png are previews")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="capture a demo material from a rendered photo with the shipped model")
    p.add_argument("-o", "--out", default="demo_out", help="output folder (default: demo_out)")
    p.add_argument("--size", type=int, default=512)
    p.add_argument("--steps", type=int, default=50)
    p.add_argument("--seed", type=int, default=17, help="recipe seed (default 17: red running-bond bricks)")
    p.set_defaults(func=lambda a: run(Path(a.out), a.size, a.seed, a.steps))
