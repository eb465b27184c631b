"""Renderer speed and peak memory at 512, 1K, 2K and 4K on this machine (a table), and the
one-off cost of an environment map's split-sum prefiltering (a second table: the whole
prefiltering, and its irradiance part by FFT and by the brute-force sum it equals).

Each row runs in its own process so that peak memory (max RSS) is that row's alone; the
material tensor of a size is 9 x H x W float32. Run: .venv/bin/python bench/render.py
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

SIZES = (512, 1024, 2048, 4096)


def one(light: str, size: int) -> dict:
    import resource

    import torch

    from controlmat.material.maps import MaterialMaps
    from controlmat.render.envmap import get_prefiltered
    from controlmat.render.lights import named_light
    from controlmat.render.shading import render

    torch.set_grad_enabled(False)
    g = torch.Generator().manual_seed(0)
    normal = torch.rand(3, size, size, generator=g) * 0.4 - 0.2
    normal[2] = 1.0
    m = MaterialMaps(*(torch.rand(c, size, size, generator=g) if i != 1 else normal
                       for i, c in enumerate((3, 3, 1, 1, 1, 1))))
    lights = named_light(light)
    for lt in lights:
        if hasattr(lt, "radiance"):
            get_prefiltered(lt)  # once per environment map; not part of the per-image time
    render(m.crop(0, 0, 64, 64), lights)  # warm-up
    import gc

    gc.collect()
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    t = time.perf_counter()
    render(m, lights)
    dt = time.perf_counter() - t
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    material_bytes = 9 * size * size * 4
    return {"light": light, "size": size, "seconds": dt, "mp_per_s": size * size / 1e6 / dt,
            "peak_extra_mb": max(0, peak - base) / 1e6, "material_mb": material_bytes / 1e6}


def main() -> None:
    if len(sys.argv) == 3:
        print(json.dumps(one(sys.argv[1], int(sys.argv[2]))))
        return
    rows = []
    for light in ("flash", "studio"):
        for size in SIZES:
            out = subprocess.run([sys.executable, __file__, light, str(size)], capture_output=True,
                                 text=True, check=True, env={**os.environ, "PYTHONWARNINGS": "ignore"})
            rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
    import torch

    print(f"renderer, float32, {torch.get_num_threads()} threads, orthographic camera")
    print("| light | size | time (s) | MP/s | peak extra memory (MB) | x material tensor |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        name = "flash" if r["light"] == "flash" else "environment (split-sum)"
        print(f"| {name} | {r['size']} | {r['seconds']:.2f} | {r['mp_per_s']:.1f} | "
              f"{r['peak_extra_mb']:.0f} | {r['peak_extra_mb'] / r['material_mb']:.2f} |")
    prefilter_table()


def prefilter_table(repeats: int = 3) -> None:
    """Seconds (best of ``repeats``) of each part of one environment map's prefiltering."""
    import torch

    from controlmat.render.envmap import (
        extract_sun,
        irradiance_brute_force,
        irradiance_map,
        prefilter,
    )
    from controlmat.render.lights import procedural_sky

    env = procedural_sky(256, sun_elevation=40, sun_azimuth=120).radiance
    residual, _ = extract_sun(env)

    def best(fn) -> float:
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t)
        return min(times)

    print(f"\nprefiltering of one environment map (256 x 512 sky), {torch.get_num_threads()} threads, "
          f"best of {repeats}")
    print("| part | time (s) |")
    print("|---|---|")
    print(f"| whole prefiltering (specular levels + irradiance) | {best(lambda: prefilter(residual)):.2f} |")
    print(f"| irradiance map, FFT along longitude (used) | {best(lambda: irradiance_map(residual)):.3f} |")
    print(f"| irradiance map, brute-force sum (reference) | {best(lambda: irradiance_brute_force(residual)):.3f} |")


if __name__ == "__main__":
    main()
