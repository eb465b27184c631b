"""Capture time and peak memory against resolution (tables), `small` preset.

`--shipped` (what the README quotes): the shipped model with its own defaults (its
recommended sampler, start and steps), a real photo-sized input, 512 to 4096 px, and the
steps each scale ran. Without it: random weights (which change nothing about time or
memory) and reduced steps, for the memory table. Each row runs in its own process; peak memory is that process's
maximum RSS. Rows above 512 use fewer DDIM steps (given in the table); per-step time is
also shown so that a 50-step run can be estimated. Rows marked `full` decode the whole
latent at once instead of by mean-matched patches. "working" is the peak less the input
photo and the returned maps (float32, which on a CPU must live in the same memory): the
memory the capture itself needs, the quantity the paper reports flat (14 GB at 2K and 4K).
Run: .venv/bin/python bench/pipeline.py [--shipped [--precision fp32|bf16]] [--quick] [SIZE ...]
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

ROWS = [  # (size, steps, decode mode)
    (512, 4, "mean-match"), (1024, 2, "mean-match"), (2048, 1, "mean-match"), (4096, 1, "mean-match"),
    (512, 4, "full"), (1024, 2, "full"), (2048, 1, "full"),
]


def maps_bytes(maps) -> int:
    """Bytes of the returned maps' storages (maps that share one storage counted once)."""
    storages = {}
    for name in ("basecolor", "normal", "height", "roughness", "metallic", "opacity"):
        st = getattr(maps, name).untyped_storage()
        storages[st.data_ptr()] = st.nbytes()
    return sum(storages.values())


def one(size: int, steps: int, decode_mode: str) -> dict:
    import resource

    import torch

    from controlmat.models.bundle import build_bundle
    from controlmat.pipeline import SamplingOptions, capture

    torch.set_grad_enabled(False)
    bundle = build_bundle("small").eval()
    photo = torch.rand(3, size, size, generator=torch.Generator().manual_seed(0))
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    t = time.perf_counter()
    r = capture(photo, bundle, SamplingOptions(size=(size, size), steps=steps, seed=0,
                                               decode_mode=decode_mode))[0]
    dt = time.perf_counter() - t
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    result = maps_bytes(r.maps)
    held = photo.untyped_storage().nbytes()
    return {"size": size, "steps": steps, "decode": decode_mode, "seconds": dt,
            "patches": r.meta["patches_denoised"], "scales": len(r.meta["scales"]),
            "peak_gb": peak / 1e9, "extra_gb": (peak - base) / 1e9, "result_gb": result / 1e9,
            "working_gb": (peak - result - held) / 1e9}


def shipped(size: int, precision: str | None = None) -> dict:
    """One capture with the shipped model's defaults: only the size and the seed (and
    ``precision``, if given) are given."""
    import resource

    import torch

    from controlmat.models.bundle import load_bundle
    from controlmat.models.shipped import default_model_dir
    from controlmat.pipeline import (
        SamplingOptions,
        capture,
        model_defaults,
        scale_timesteps,
        schedule_of,
    )

    torch.set_grad_enabled(False)
    bundle = load_bundle(default_model_dir()).channels_last()
    photo = torch.rand(3, size, size, generator=torch.Generator().manual_seed(0))
    options = SamplingOptions(size=(size, size), seed=0, precision=precision)
    o = model_defaults(options, bundle)
    sched = schedule_of(bundle)
    t = time.perf_counter()
    r = capture(photo, bundle, options)[0]
    dt = time.perf_counter() - t
    scales = r.meta["scales"]
    steps = [len(scale_timesteps(sched, o, k)) for k in range(len(scales))]
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    held = photo.untyped_storage().nbytes() + maps_bytes(r.maps)
    return {"size": size, "seconds": dt, "sampler": o.sampler, "steps": steps, "patches": r.meta["patches_denoised"],
            "peak_gb": peak / 1e9, "working_gb": (peak - held) / 1e9, "precision": o.precision}


def main_shipped(sizes: list[int], precision: str | None) -> None:
    print(f"shipped model, its default sampling{'; --precision ' + precision if precision else ''}; "
          f"{os.cpu_count()} cores, torch threads {os.environ.get('OMP_NUM_THREADS', 'default')}\n")
    print("| size | sampler | steps per scale | patches denoised | time (s) | peak RSS (GB) | working (GB) |")
    print("|---|---|---|---|---|---|---|")
    done = {}
    for size in sizes:
        proc = subprocess.run([sys.executable, __file__, "--shipped-row", str(size), precision or "default"],
                              capture_output=True, text=True, env={**os.environ, "PYTHONWARNINGS": "ignore"})
        if proc.returncode != 0:
            print(f"| {size} | failed: {(proc.stderr.strip().splitlines() or ['?'])[-1][:80]} | | | | | |", flush=True)
            continue
        r = done[size] = json.loads(proc.stdout.strip().splitlines()[-1])
        print(f"| {size} | {r['sampler']} | {' + '.join(map(str, r['steps']))} | {r['patches']} | {r['seconds']:.1f} "
              f"| {r['peak_gb']:.2f} | {r['working_gb']:.2f} |", flush=True)
    a, b = done.get(2048), done.get(4096)
    if a and b:
        print(f"\n4K / 2K: time {b['seconds'] / a['seconds']:.2f}x (goal at most 4.5x), peak RSS "
              f"{b['peak_gb'] / a['peak_gb']:.2f}x, working memory (less the photo and the returned maps) "
              f"{b['working_gb'] / a['working_gb']:.2f}x (goal 1.3x)")


def main() -> None:
    if sys.argv[1:2] == ["--shipped-row"]:
        print(json.dumps(shipped(int(sys.argv[2]), None if sys.argv[3] == "default" else sys.argv[3])))
        return
    if "--shipped" in sys.argv:
        precision = sys.argv[sys.argv.index("--precision") + 1] if "--precision" in sys.argv else None
        main_shipped([int(a) for a in sys.argv[1:] if a.isdigit()] or [512, 1024, 2048, 4096], precision)
        return
    if sys.argv[1:2] == ["--row"]:
        print(json.dumps(one(int(sys.argv[2]), int(sys.argv[3]), sys.argv[4])))
        return
    rows = ROWS[:2] + ROWS[4:6] if "--quick" in sys.argv else ROWS
    only = [int(a) for a in sys.argv[1:] if a.isdigit()]  # e.g. `pipeline.py 2048 4096`
    if only:
        rows = [r for r in rows if r[0] in only]
    print("| size | decode | DDIM steps per scale | scales | patches denoised | time (s) | peak RSS (GB) "
          "| maps returned (GB) | working (GB) |")
    print("|---|---|---|---|---|---|---|---|---|")
    done = {}
    for size, steps, mode in rows:
        proc = subprocess.run([sys.executable, __file__, "--row", str(size), str(steps), mode], capture_output=True,
                              text=True, env={**os.environ, "PYTHONWARNINGS": "ignore"})
        if proc.returncode != 0:
            tail = (proc.stderr.strip().splitlines() or ["?"])[-1][:80]
            print(f"| {size} | {mode} | {steps} | - | - | failed: {tail} | - |", flush=True)
            continue
        r = json.loads(proc.stdout.strip().splitlines()[-1])
        print(f"| {r['size']} | {r['decode']} | {r['steps']} (refinements {max(1, round(r['steps'] * 0.5))}) | "
              f"{r['scales']} | {r['patches']} | {r['seconds']:.1f} | {r['peak_gb']:.2f} | {r['result_gb']:.2f} "
              f"| {r['working_gb']:.2f} |", flush=True)
        done[(size, mode)] = r
    a, b = done.get((2048, "mean-match")), done.get((4096, "mean-match"))
    if a and b:
        print(f"\n4K / 2K (mean-match): peak RSS {b['peak_gb'] / a['peak_gb']:.2f}x, working memory "
              f"{b['working_gb'] / a['working_gb']:.2f}x (goal 1.3x); time {b['seconds'] / a['seconds']:.2f}x for 4x "
              f"the pixels (goal at most {4 * 1.4:.1f}x)")


if __name__ == "__main__":
    main()
