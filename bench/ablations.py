"""The ablations of the paper's Sec. 6.4 as numbers, with the shipped model (or --model DIR).

1. Patched diffusion at SIZE without multiscale: naive fixed patches, overlapping windows
   averaged (MultiDiffusion), and noise rolling (ours): seam score at the patch grid of
   the basecolor and normal maps (1.0 = no seam), patches denoised, time.
2. Patched decoding of one latent at SIZE: naive, overlap, mean-match (ours) against the
   full decode: seam score at the decode grid, RMSE against the full decode, peak memory
   of the decode (each in its own process).
3. Native against multiscale at SIZE: low-frequency energy of the normal map (the share of
   its spectral energy at wavelengths above a quarter of the image, which patches alone
   cannot coordinate), time.

The input photo is a procedural stone wall (irregular, so that no joint lines up with the
patch grids) rendered under a sky. Every seam score is given beside the same score on the
grid shifted by half a patch ("off-grid"): what the image's content alone scores.
Run: .venv/bin/python bench/ablations.py [--size 1024] [--steps 20] [--model DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import torch


def photo(size: int) -> torch.Tensor:
    from controlmat.data.procedural.recipes import make
    from controlmat.demo import _photo

    maps, _, _ = make("stone_wall", size, torch.Generator().manual_seed(17))
    return _photo(maps)


def load(model: str | None):
    from controlmat.models.bundle import load_bundle
    from controlmat.models.shipped import default_model_dir

    return load_bundle(model or default_model_dir()).channels_last()


def seams(m, grid: int, shift: int = 0) -> float:
    """Mean patch-seam score of basecolor and normal at a ``grid``-pixel grid (moved by
    ``shift`` pixels: the image rolled so that grid lines fall elsewhere)."""
    from controlmat.eval.metrics import patch_seam_score

    maps = [m.basecolor, m.unit_normal()]
    if shift:
        maps = [torch.roll(x, (shift, shift), dims=(-2, -1)) for x in maps]
    return 0.5 * sum(patch_seam_score(x, grid) for x in maps)


def seam_cell(m, grid: int) -> str:
    return f"{seams(m, grid):.3f} | {seams(m, grid, grid // 2):.3f}"


class PeakRSS:
    """The highest resident memory above the starting point while the block runs
    (sampled every 2 ms from /proc; ru_maxrss cannot see below an earlier peak)."""

    def __enter__(self):
        import threading

        self.start = self.peak = self._rss()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, daemon=True)
        self._thread.start()
        return self

    def _rss(self) -> int:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")

    def _poll(self):
        while not self._stop.wait(0.002):
            self.peak = max(self.peak, self._rss())

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, self._rss())

    @property
    def extra_gb(self) -> float:
        return (self.peak - self.start) / 1e9


def patched_diffusion(bundle, size: int, steps: int) -> list[str]:
    from controlmat.eval.metrics import seam_score
    from controlmat.pipeline import SamplingOptions, capture

    p = photo(size)
    grid = bundle.preset.unet.sample_size * 8
    rows = ["| patching | seam score at the patch grid | off-grid | tiling seam score | patches denoised | time (s) |",
            "|---|---|---|---|---|---|"]
    for name, kw in (("naive (fixed grid)", {"patch_mode": "grid", "rolling": False}),
                     ("overlap (MultiDiffusion)", {"patch_mode": "overlap", "rolling": False}),
                     ("rolling (ours)", {"patch_mode": "grid", "rolling": True})):
        t = time.perf_counter()
        r = capture(p, bundle, SamplingOptions(size=(size, size), steps=steps, seed=0, multiscale=False,
                                               decode_mode="full" if size <= 1024 else "mean-match", **kw))[0]
        dt = time.perf_counter() - t
        rows.append(f"| {name} | {seam_cell(r.maps, grid)} | {seam_score(r.maps.basecolor):.3f} | "
                    f"{r.meta['patches_denoised']} | {dt:.1f} |")
        print(rows[-1], file=sys.stderr, flush=True)
    return rows


def _decode_one(latent_path: str, mode: str, out_path: str, model: str | None) -> None:
    from safetensors.torch import load_file, save_file

    from controlmat.diffusion.decode import patched_decode
    from controlmat.models.vae import decode as vae_decode
    from controlmat.pipeline import MIN_DECODE_PATCH

    torch.set_grad_enabled(False)
    bundle = load(model)
    z = load_file(latent_path)["z"]
    t = time.perf_counter()
    with PeakRSS() as mem:
        x = patched_decode(lambda v: vae_decode(bundle.vae, v), z, mode=mode, patch=MIN_DECODE_PATCH)
    dt = time.perf_counter() - t
    save_file({"x": x.contiguous()}, out_path)
    print(json.dumps({"seconds": dt, "extra_gb": mem.extra_gb}))


def patched_decoding(bundle, size: int, steps: int, model: str | None) -> list[str]:
    from safetensors.torch import load_file, save_file

    import controlmat.pipeline as pl
    from controlmat.material.maps import MaterialMaps
    from controlmat.pipeline import MIN_DECODE_PATCH

    # the latent of a capture at SIZE (kept instead of decoded; decoded several ways below)
    captured = {}
    real_decode = pl._decode

    def keep(b, z, options, progress=None):
        captured["z"] = z.detach().float().clone()
        return torch.zeros(z.shape[0], 9, z.shape[-2] * 8, z.shape[-1] * 8)

    pl._decode = keep
    try:
        pl.capture(photo(size), bundle, pl.SamplingOptions(size=(size, size), steps=steps, seed=0))
    finally:
        pl._decode = real_decode
    rows = ["| decoding | seam score at the decode grid | off-grid | RMSE against the full decode | "
            "peak memory of the decode (GB) | time (s) |", "|---|---|---|---|---|---|"]
    grid = MIN_DECODE_PATCH * 8
    with tempfile.TemporaryDirectory() as d:
        save_file({"z": captured["z"].contiguous()}, f"{d}/z.safetensors")
        outs = {}
        for mode in ("full", "naive", "overlap", "mean-match"):
            cmd = [sys.executable, __file__, "--decode-one", f"{d}/z.safetensors", mode, f"{d}/{mode}.safetensors"]
            if model:
                cmd += ["--model", model]
            proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "PYTHONWARNINGS": "ignore"})
            if proc.returncode != 0:
                rows.append(f"| {mode} | failed: {(proc.stderr.strip().splitlines() or ['?'])[-1][:60]} | | | | |")
                continue
            stats = json.loads(proc.stdout.strip().splitlines()[-1])
            outs[mode] = load_file(f"{d}/{mode}.safetensors")["x"]
            m = MaterialMaps.from_tensor(outs[mode][0])
            rmse = float((outs[mode] - outs["full"]).pow(2).mean().sqrt() / 2) if "full" in outs else float("nan")
            rows.append(f"| {mode} | {seam_cell(m, grid)} | {rmse:.4f} | {stats['extra_gb']:.2f} | {stats['seconds']:.1f} |")
            print(rows[-1], file=sys.stderr, flush=True)
    return rows


def multiscale(bundle, size: int, steps: int) -> list[str]:
    from controlmat.eval.metrics import low_frequency_share
    from controlmat.pipeline import SamplingOptions, capture

    p = photo(size)
    rows = ["| sampling | low-frequency share of the normal map | scales | patches denoised | time (s) |",
            "|---|---|---|---|---|"]
    for name, ms in (("native (patches at the target size)", False), ("multiscale (ours)", True)):
        t = time.perf_counter()
        r = capture(p, bundle, SamplingOptions(size=(size, size), steps=steps, seed=0, multiscale=ms))[0]
        dt = time.perf_counter() - t
        rows.append(f"| {name} | {low_frequency_share(r.maps.unit_normal()):.4f} | {len(r.meta['scales'])} | "
                    f"{r.meta['patches_denoised']} | {dt:.1f} |")
        print(rows[-1], file=sys.stderr, flush=True)
    return rows


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--decode-one":
        model = sys.argv[sys.argv.index("--model") + 1] if "--model" in sys.argv else None
        _decode_one(sys.argv[2], sys.argv[3], sys.argv[4], model)
        return
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=1024)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--model", default=None)
    a = ap.parse_args()
    torch.set_grad_enabled(False)
    bundle = load(a.model)
    print(f"Model: {a.model or 'shipped'} ({bundle.preset.name}); photo: procedural stone wall, {a.size} px, "
          f"{a.steps} DDIM steps.\n")
    print("### Patched diffusion (Sec. 5.1, Fig. 11)\n")
    print("\n".join(patched_diffusion(bundle, a.size, a.steps)))
    print("\n### Patched decoding (Sec. 5.4, Fig. 13)\n")
    print("\n".join(patched_decoding(bundle, a.size, a.steps, a.model)))
    print("\n### Native against multiscale diffusion (Sec. 5.3, Fig. 12)\n")
    print("\n".join(multiscale(bundle, a.size, a.steps)))


if __name__ == "__main__":
    main()
