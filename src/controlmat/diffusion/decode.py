"""Patched decoding and encoding (Sec. 5.4), and the spatial helpers of multiscale diffusion
(Sec. 5.3) and border inpainting (Sec. 5.2).

Patched decoding bounds the VAE's peak memory by decoding latent patches separately. Modes:

- ``full``: one decode of the whole latent;
- ``naive``: non-overlapping patches, stitched (seams);
- ``overlap``: overlapping patches blended with truncated Gaussian weights (zero at the
  patch borders), wrapping around the edges so tileability survives;
- ``mean-match`` (the paper's): as ``overlap``, after shifting each decoded patch so that
  its per-channel mean matches a low-resolution decode of the whole latent over the same
  region.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
import torch.nn.functional as F

from controlmat.choices import DECODE_MODES  # noqa: F401 (re-exported)
from controlmat.material.maps import resize_wrapped
from controlmat.material.seams import border_band  # noqa: F401 (re-exported)
from controlmat.models.presets import DOWNSAMPLE

Coder = Callable[[torch.Tensor], torch.Tensor]


def truncated_gaussian(size: int, sigma_frac: float = 0.25, dtype=torch.float32) -> torch.Tensor:
    """1-D weights over ``size`` pixel centres: a Gaussian of sigma = sigma_frac * size
    centred on the window, minus its value at the window's edge, so it is 0 at the border
    and positive inside."""
    u = torch.arange(size, dtype=torch.float64) + 0.5
    c, s = size / 2, sigma_frac * size
    g = torch.exp(-0.5 * ((u - c) / s) ** 2)
    edge = math.exp(-0.5 * (c / s) ** 2)
    return (g - edge).clamp_min(0).to(dtype)


def _starts(size: int, window: int, stride: int) -> list[int]:
    if window >= size:
        return [0]
    return [i * stride for i in range(-(-size // stride))]


def _take(x: torch.Tensor, top: int, left: int, h: int, w: int) -> torch.Tensor:
    rows = torch.arange(top, top + h, device=x.device) % x.shape[-2]
    cols = torch.arange(left, left + w, device=x.device) % x.shape[-1]
    return x.index_select(-2, rows).index_select(-1, cols)


def _accumulate(acc: torch.Tensor, weight_acc: torch.Tensor, patch: torch.Tensor, weight: torch.Tensor,
                top: int, left: int) -> None:
    H, W = acc.shape[-2:]
    ph, pw = patch.shape[-2:]
    rows = torch.arange(top, top + ph, device=acc.device) % H
    cols = torch.arange(left, left + pw, device=acc.device) % W
    idx = (rows[:, None] * W + cols[None, :]).reshape(-1)
    acc.view(acc.shape[0], acc.shape[1], -1).index_add_(2, idx, (patch * weight).reshape(*patch.shape[:2], -1))
    weight_acc.view(-1).index_add_(0, idx, weight.reshape(-1))


def decode_wrapped(decode: Coder, z: torch.Tensor, margin: int = 4) -> torch.Tensor:
    """Decode ``z`` in one piece with ``margin`` latent pixels of wrap-around on every side,
    cropped off again, so that the decoder's zero padding draws no seam at the tile border."""
    m = min(margin, *z.shape[-2:])
    if m == 0:
        return decode(z)
    x = decode(F.pad(z, (m, m, m, m), mode="circular"))
    return x[..., m * DOWNSAMPLE : -m * DOWNSAMPLE, m * DOWNSAMPLE : -m * DOWNSAMPLE].contiguous()


def lowres_decode(decode: Coder, z: torch.Tensor, max_latent: int, whole: Coder | None = None) -> tuple[torch.Tensor, int]:
    """Decode an area-downsampled copy of ``z`` whose longer side is at most ``max_latent``
    (wrapping around, as the patches do) with ``whole`` (default: ``decode_wrapped(decode,
    .)``); returns the decoded image and the downsampling factor (a power of 2)."""
    h, w = z.shape[-2:]
    k = 1
    while max(h, w) // k > max_latent and min(h, w) // (2 * k) >= 1:
        k *= 2
    small = z if k == 1 else F.avg_pool2d(z, k)
    return (whole(small) if whole is not None else decode_wrapped(decode, small)), k


def patched_decode(
    decode: Coder,
    z: torch.Tensor,
    *,
    mode: str = "mean-match",
    patch: int = 32,
    overlap: int | None = None,
    max_batch: int = 4,
    lowres_max: int | None = None,
    on_batch: Callable[[], None] | None = None,
    whole: Coder | None = None,
) -> torch.Tensor:
    """Decode latent (B, C, h, w) to (B, 9, 8h, 8w) by ``patch`` x ``patch`` latent patches.

    ``overlap`` (latent pixels, default patch / 4) sets the stride patch - overlap of the
    blended modes; ``lowres_max`` (default ``patch``) bounds the whole-latent decode of
    ``mean-match``, made by ``whole`` (a decoder of one period of a tiling; default:
    ``decode_wrapped(decode, .)``). Everything wraps around the edges.
    """
    if mode not in DECODE_MODES:
        raise ValueError(f"decode mode must be one of {DECODE_MODES}, got {mode!r}")
    b, _, h, w = z.shape
    if mode == "full" or (h <= patch and w <= patch):
        return (whole or decode)(z)
    overlap = patch // 4 if overlap is None else overlap
    stride = patch if mode == "naive" else max(1, patch - overlap)
    starts = [(t, l) for t in _starts(h, patch, stride) for l in _starts(w, patch, stride)]  # noqa: E741
    ph, pw = min(patch, h), min(patch, w)
    px_h, px_w = ph * DOWNSAMPLE, pw * DOWNSAMPLE
    if mode == "naive":
        weight = torch.ones(px_h, px_w, dtype=z.dtype, device=z.device)
    else:
        weight = truncated_gaussian(px_h, dtype=z.dtype)[:, None] * truncated_gaussian(px_w, dtype=z.dtype)[None, :]
        weight = weight.to(z.device)
    low, k = (None, 1)
    if mode == "mean-match":
        low, k = lowres_decode(decode, z, lowres_max or patch, whole)
    out = None
    wacc = torch.zeros(h * DOWNSAMPLE, w * DOWNSAMPLE, dtype=z.dtype, device=z.device)
    for i in range(0, len(starts), max_batch):
        group = starts[i : i + max_batch]
        lat = torch.cat([_take(z, t, l, ph, pw) for t, l in group])  # noqa: E741
        dec = decode(lat).reshape(len(group), b, -1, px_h, px_w)
        if on_batch is not None:
            on_batch()
        for j, (t, l) in enumerate(group):  # noqa: E741
            d = dec[j]
            if low is not None:
                lt, ll = t * DOWNSAMPLE // k, l * DOWNSAMPLE // k
                region = _take(low, lt, ll, max(1, px_h // k), max(1, px_w // k))
                d = d - d.mean(dim=(-2, -1), keepdim=True) + region.mean(dim=(-2, -1), keepdim=True)
            if out is None:
                out = torch.zeros(b, d.shape[1], h * DOWNSAMPLE, w * DOWNSAMPLE, dtype=d.dtype, device=d.device)
            if mode == "naive":
                out[..., t * DOWNSAMPLE : t * DOWNSAMPLE + px_h, l * DOWNSAMPLE : l * DOWNSAMPLE + px_w] = \
                    d[..., : h * DOWNSAMPLE - t * DOWNSAMPLE, : w * DOWNSAMPLE - l * DOWNSAMPLE]
            else:
                _accumulate(out, wacc, d, weight, t * DOWNSAMPLE, l * DOWNSAMPLE)
    if mode == "naive":
        return out
    return out.div_(wacc.clamp_min_(1e-12))


def patched_encode(encode: Coder, x: torch.Tensor, *, patch_px: int = 256, overlap_px: int | None = None,
                   max_batch: int = 4) -> torch.Tensor:
    """Encode (B, 9, H, W) to latents by overlapping pixel patches, blended with truncated
    Gaussian weights in latent space (wrapping around)."""
    b, _, H, W = x.shape
    if H <= patch_px and W <= patch_px:
        return encode(x)
    overlap_px = patch_px // 4 if overlap_px is None else overlap_px
    stride = max(DOWNSAMPLE, (patch_px - overlap_px) // DOWNSAMPLE * DOWNSAMPLE)
    starts = [(t, l) for t in _starts(H, patch_px, stride) for l in _starts(W, patch_px, stride)]  # noqa: E741
    ph, pw = min(patch_px, H), min(patch_px, W)
    lh, lw = ph // DOWNSAMPLE, pw // DOWNSAMPLE
    weight = (truncated_gaussian(lh, dtype=x.dtype)[:, None] * truncated_gaussian(lw, dtype=x.dtype)[None, :]).to(x.device)
    out = None
    wacc = torch.zeros(H // DOWNSAMPLE, W // DOWNSAMPLE, dtype=x.dtype, device=x.device)
    for i in range(0, len(starts), max_batch):
        group = starts[i : i + max_batch]
        enc = encode(torch.cat([_take(x, t, l, ph, pw) for t, l in group]))  # noqa: E741
        enc = enc.reshape(len(group), b, -1, lh, lw)
        for j, (t, l) in enumerate(group):  # noqa: E741
            if out is None:
                out = torch.zeros(b, enc.shape[2], H // DOWNSAMPLE, W // DOWNSAMPLE, dtype=enc.dtype, device=enc.device)
            _accumulate(out, wacc, enc[j], weight, t // DOWNSAMPLE, l // DOWNSAMPLE)
    return out / wacc.clamp_min(1e-12)


def upsample_latent(z: torch.Tensor, factor: int = 2) -> torch.Tensor:
    """Bilinear upsampling of a latent with wrap-around borders (multiscale, Sec. 5.3)."""
    h, w = z.shape[-2:]
    return resize_wrapped(z, h * factor, w * factor)


def border_mask(height: int, width: int, fraction: float = 1 / 16, dtype=torch.float32) -> torch.Tensor:
    """(1, H, W) mask that is 1 on a border band of ``fraction`` of each side (Sec. 5.2)."""
    by, bx = border_band(height, width, fraction)
    m = torch.ones(1, height, width, dtype=dtype)
    m[:, by : height - by, bx : width - bx] = 0
    return m
