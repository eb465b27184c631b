"""How fast bad input is refused, and how much memory a huge photo costs.

1. Each bad input of `controlmat capture` (a missing photo, a text file named .jpg, an
   output path that is a file, --size 0, a 1x1 photo) in a fresh process: the wall time to
   the error and the exit code. The inputs are checked before torch loads, so each should
   take well under 2 s.
2. A 100-megapixel JPEG (10000 x 10000) captured at 512 px with the shipped model (2 steps:
   the decode, not the sampling, is what is measured): the process's peak resident memory.
   The photo decodes through JPEG's DCT scaling at 1/8, so the peak is bounded by the
   output size. Goal: under 3 GB.
Run: .venv/bin/python bench/inputs.py
"""

from __future__ import annotations

import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from PIL import Image


def controlmat(*args: str) -> tuple[int, float, str]:
    t = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "controlmat.cli", *args], capture_output=True, text=True)
    return r.returncode, time.perf_counter() - t, r.stderr.strip().splitlines()[-1] if r.stderr.strip() else ""


def main() -> None:
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        good = d / "good.png"
        Image.fromarray((np.random.default_rng(0).random((256, 256, 3)) * 255).astype(np.uint8)).save(good)
        (d / "notes.jpg").write_text("not a photo")
        Image.fromarray(np.zeros((1, 1, 3), np.uint8)).save(d / "dot.png")
        (d / "taken").write_text("")
        cases = {
            "a missing photo": [str(d / "missing.jpg"), "-o", str(d / "o")],
            "a text file named .jpg": [str(d / "notes.jpg"), "-o", str(d / "o")],
            "an output path that is a file": [str(good), "-o", str(d / "taken")],
            "--size 0": [str(good), "-o", str(d / "o"), "--size", "0"],
            "a 1x1 photo": [str(d / "dot.png"), "-o", str(d / "o")],
        }
        print("| bad input | exit code | seconds | message |")
        print("|---|---|---|---|")
        for name, args in cases.items():
            rc, s, msg = controlmat("capture", *args)
            print(f"| {name} | {rc} | {s:.2f} | {msg.replace(str(d) + '/', '')} |")

        big = d / "huge.jpg"
        rng = np.random.default_rng(1)
        tile = (rng.random((1000, 1000, 3)) * 255).astype(np.uint8)
        Image.fromarray(np.tile(tile, (10, 10, 1))).save(big, quality=90)
        before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
        rc, s, _ = controlmat("capture", str(big), "-o", str(d / "big"), "--size", "512", "--steps", "2",
                              "--quiet", "--no-preview")
        peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
        print(f"\n100 MP JPEG ({big.stat().st_size / 1e6:.0f} MB) at 512 px, 2 steps: exit {rc}, {s:.1f} s, "
              f"peak resident memory {max(peak, before) / 1e6:.2f} GB")


if __name__ == "__main__":
    main()
