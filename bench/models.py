"""Network sizes and the speed of one denoising step on this CPU (a table).

Parameter counts per component and preset (``paper`` built on the meta device); the time
of one denoising step of the U-Net + ControlNet with a classifier-free-guidance batch of 2
at a 64 x 64 latent (512 px) for ``small``; FLOPs counted with torch.utils.flop_counter
divided by that time, beside the machine's measured float32 matmul rate. Variants:
channels_last, bfloat16 autocast, torch.compile. "patches per call": the time per patch of
a patched capture's calls (16 x 16 latent patches through U-Net + ControlNet, 40 x 40 ones
through the VAE decoder) against the batch, on 1 thread and all, which sizes the default
batches (diffusion.options.patch_batch, decode_batch). Run: .venv/bin/python bench/models.py
"""

from __future__ import annotations

import time

import torch

from controlmat.models.bundle import build_bundle
from controlmat.models.controlnet import predict_noise
from controlmat.models.presets import PRESETS


def count(m) -> float:
    return sum(p.numel() for p in m.parameters()) / 1e6


def param_table() -> None:
    from diffusers import AutoencoderKL, ControlNetModel, UNet2DConditionModel

    print("| preset | VAE | U-Net | ControlNet | encoder | prior | total (M params) |")
    print("|---|---|---|---|---|---|---|")
    for name in ("tiny", "small"):
        b = build_bundle(name)
        parts = [count(m) for m in (b.vae, b.unet, b.controlnet, b.encoder, b.prior)]
        print(f"| {name} | " + " | ".join(f"{p:.3f}" for p in parts) + f" | {sum(parts):.2f} |")
    p = PRESETS["paper"]
    with torch.device("meta"):
        vae = AutoencoderKL(**p.vae.diffusers_kwargs())
        unet = UNet2DConditionModel(**p.unet.diffusers_kwargs())
        cn = ControlNetModel.from_unet(unet, conditioning_embedding_out_channels=p.controlnet.conditioning_channels,
                                       conditioning_channels=4, load_weights_from_unet=False)
    parts = [count(vae), count(unet), count(cn)]
    print(f"| paper | {parts[0]:.1f} | {parts[1]:.1f} | {parts[2]:.1f} | (CLIP ViT-L/14, external) | - | "
          f"{sum(parts):.1f} |")


def matmul_rate(n: int = 1024, reps: int = 10) -> float:
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    t = time.perf_counter()
    for _ in range(reps):
        a @ b
    return 2 * n**3 * reps / (time.perf_counter() - t) / 1e9


def step_time(fn, reps: int = 3) -> float:
    fn()
    best = float("inf")
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def step_table() -> None:
    from torch.utils.flop_counter import FlopCounterMode

    torch.set_grad_enabled(False)
    b = build_bundle("small").eval()
    z = torch.randn(2, 14, 64, 64)
    cond = torch.randn(2, 4, 512, 512)
    tokens = b.encoder(torch.rand(2, 3, 128, 128))
    t = torch.tensor([500, 500])

    def step():
        return predict_noise(b.unet, b.controlnet, z, t, tokens, cond)

    with FlopCounterMode(display=False) as fc:
        step()
    flops = fc.get_total_flops()
    rate = matmul_rate()
    rows = [("float32", step_time(step))]
    b.unet.to(memory_format=torch.channels_last)
    b.controlnet.to(memory_format=torch.channels_last)
    zc, cc = z.to(memory_format=torch.channels_last), cond.to(memory_format=torch.channels_last)
    rows.append(("float32 channels_last", step_time(lambda: predict_noise(b.unet, b.controlnet, zc, t, tokens, cc))))
    b.unet.to(memory_format=torch.contiguous_format)
    b.controlnet.to(memory_format=torch.contiguous_format)

    def bf16():
        with torch.autocast("cpu", dtype=torch.bfloat16):
            return step()

    rows.append(("bfloat16 autocast", step_time(bf16)))
    try:
        compiled_unet = torch.compile(b.unet)
        compiled_cn = torch.compile(b.controlnet)
        rows.append(("float32 torch.compile", step_time(
            lambda: predict_noise(compiled_unet, compiled_cn, z, t, tokens, cond))))
    except Exception as e:  # a compiler missing on the machine: say so in the table
        rows.append((f"torch.compile failed: {type(e).__name__}", float("nan")))
    print(f"\none denoising step, small preset, U-Net + ControlNet, CFG batch 2, 64x64 latent, "
          f"{torch.get_num_threads()} threads; {flops / 1e9:.1f} GFLOP per step; "
          f"float32 matmul rate {rate:.1f} GFLOP/s")
    print("| variant | time (s) | GFLOP/s | of matmul rate |")
    print("|---|---|---|---|")
    for name, s in rows:
        print(f"| {name} | {s:.3f} | {flops / s / 1e9:.1f} | {100 * flops / s / 1e9 / rate:.0f}% |")


def batch_table() -> None:
    from controlmat.models.vae import decode as vae_decode

    torch.set_grad_enabled(False)
    b = build_bundle("small").eval().channels_last()
    p = b.preset.unet.sample_size
    threads = torch.get_num_threads()
    print(f"\npatches per call, small preset: ms per patch ({p} x {p} latent patches through U-Net + ControlNet, "
          "40 x 40 through the VAE decoder)")
    print("| threads | network | " + " | ".join(f"batch {n}" for n in (1, 2, 4, 8, 16, 32, 64)) + " |")
    print("|---|---|" + "---|" * 7)
    for n_threads in sorted({1, threads}):
        torch.set_num_threads(n_threads)
        cells = []
        for n in (1, 2, 4, 8, 16, 32, 64):
            z = torch.randn(n, 14, p, p).to(memory_format=torch.channels_last)
            cond = torch.rand(n, 4, 8 * p, 8 * p)
            tokens = b.encoder(torch.rand(n, 3, 128, 128))
            t = torch.full((n,), 500)
            cells.append(step_time(lambda z=z, t=t, tokens=tokens, cond=cond: predict_noise(
                b.unet, b.controlnet, z, t, tokens, cond)) / n)
        print(f"| {n_threads} | denoiser | " + " | ".join(f"{1000 * c:.1f}" for c in cells) + " |", flush=True)
        cells = []
        for n in (1, 2, 4, 8):
            z = torch.randn(n, 14, 40, 40)
            cells.append(step_time(lambda z=z: vae_decode(b.vae, z)) / n)
        print(f"| {n_threads} | decoder | " + " | ".join(f"{1000 * c:.0f}" for c in cells) + " | | | |", flush=True)
    torch.set_num_threads(threads)


if __name__ == "__main__":
    param_table()
    step_table()
    batch_table()
