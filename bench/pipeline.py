"""Capture time and peak memory against resolution (a table), `small` preset.

The weights are random (the trained model is the training issue's), which changes nothing
about time or memory. Each row runs in its own process; peak memory is that process's
maximum RSS. Rows above 512 use fewer DDIM steps (given in the table); per-step time is
also shown so that a 50-step run can be estimated. Rows marked `full` decode the whole
latent at once instead of by mean-matched patches.
Run: .venv/bin/python bench/pipeline.py [--quick]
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
    return {"size": size, "steps": steps, "decode": decode_mode, "seconds": dt,
            "patches": r.meta["patches_denoised"], "scales": len(r.meta["scales"]),
            "peak_gb": peak / 1e9, "extra_gb": (peak - base) / 1e9}


def main() -> None:
    if len(sys.argv) == 4:
        print(json.dumps(one(int(sys.argv[1]), int(sys.argv[2]), sys.argv[3])))
        return
    rows = ROWS[:2] + ROWS[4:6] if "--quick" in sys.argv else ROWS
    print("| size | decode | DDIM steps per scale | scales | patches denoised | time (s) | peak RSS (GB) |")
    print("|---|---|---|---|---|---|---|")
    for size, steps, mode in rows:
        proc = subprocess.run([sys.executable, __file__, str(size), str(steps), mode], capture_output=True,
                              text=True, env={**os.environ, "PYTHONWARNINGS": "ignore"})
        if proc.returncode != 0:
            tail = (proc.stderr.strip().splitlines() or ["?"])[-1][:80]
            print(f"| {size} | {mode} | {steps} | - | - | failed: {tail} | - |", flush=True)
            continue
        r = json.loads(proc.stdout.strip().splitlines()[-1])
        print(f"| {r['size']} | {r['decode']} | {r['steps']} (refinements {max(1, round(r['steps'] * 0.5))}) | "
              f"{r['scales']} | {r['patches']} | {r['seconds']:.1f} | {r['peak_gb']:.2f} |", flush=True)


if __name__ == "__main__":
    main()
