"""Training cost on this machine: seconds per optimizer step (forward + backward, batch 8,
float32, 2 threads) of each stage of the `small` preset at 128 and 256 px crops, and of the
VAE with the 32-channel top level it had before (the measurement behind the preset: see
models/presets.py). Steps on the CPU are what the shipped model's quality is bought with.
Run: .venv/bin/python bench/training.py
"""

from __future__ import annotations

import time

import torch
from diffusers import AutoencoderKL

from controlmat.models.bundle import build_bundle
from controlmat.models.controlnet import predict_noise
from controlmat.models.presets import VAEConfig


def per_step(fn, n: int = 3) -> float:
    fn()
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t) / n


def main() -> None:
    torch.manual_seed(0)
    b = build_bundle("small")
    old_vae = AutoencoderKL(**VAEConfig((32, 64, 128, 128), 1, 16).diffusers_kwargs())
    print("| stage | crop (px) | batch | s / step | samples / s |")
    print("|---|---|---|---|---|")
    for px in (128, 256):
        bs = 8
        x = torch.randn(bs, 9, px, px)
        for name, vae in (("vae (16-channel top level, shipped)", b.vae), ("vae (32-channel top level)", old_vae)):
            def vae_step(vae=vae, x=x):
                z = vae.encode(x).latent_dist.sample()
                ((vae.decode(z).sample - x) ** 2).mean().backward()
            s = per_step(vae_step, 2)
            print(f"| {name} | {px} | {bs} | {s:.2f} | {bs / s:.1f} |", flush=True)
        lat, tok = torch.randn(bs, 14, px // 8, px // 8), torch.randn(bs, 4, 192)
        cond, ts = torch.randn(bs, 4, px, px), torch.randint(0, 1000, (bs,))

        def enc(x=x):
            with torch.no_grad():
                b.vae.encode(x).latent_dist.mean  # noqa: B018

        e = per_step(enc)

        def unet_step(lat=lat, ts=ts, tok=tok):
            b.unet(lat, ts, encoder_hidden_states=tok).sample.pow(2).mean().backward()

        s = per_step(unet_step) + e
        print(f"| matgen (U-Net + VAE encode) | {px} | {bs} | {s:.2f} | {bs / s:.1f} |", flush=True)
        b.unet.requires_grad_(False)

        def cn_step(lat=lat, ts=ts, tok=tok, cond=cond):
            predict_noise(b.unet, b.controlnet, lat, ts, tok, cond).pow(2).mean().backward()

        s = per_step(cn_step) + e
        print(f"| controlnet (frozen U-Net, + VAE encode) | {px} | {bs} | {s:.2f} | {bs / s:.1f} |", flush=True)
        b.unet.requires_grad_(True)


if __name__ == "__main__":
    main()
