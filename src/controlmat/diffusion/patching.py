"""Noise rolling and patched diffusion (Sec. 5.1, Alg. 1), and classifier-free guidance,
as wrappers of the denoise callable.

A *model function* ``fn(x, t, cond) -> eps`` takes a latent batch (B, C, h, w), a timestep
and a :class:`Condition` whose spatial part (photo and mask, (B, 4, 8h, 8w)) lines up with
the latent, and returns what the networks predict: the noise, or v for a v-prediction model
(``NoiseSchedule.prediction``). Every wrapper is linear in that output (a guidance mix, a
mean over windows, a shift), so they hold for both. The wrappers below return functions of
the same signature:

- :func:`guided`: classifier-free guidance (the condition's tokens against the empty ones);
- :func:`patched`: split into p x p patches and denoise them in batches of at most
  ``max_batch``; modes ``grid`` (non-overlapping; "naive" without rolling), ``overlap``
  (MultiDiffusion-style averaging of windows at stride p / 2) and ``full`` (no patches);
- :func:`rolled`: a random circular shift (rx, ry) of the latent *and* the spatial
  condition before, and back after, every call (noise rolling).

``bind`` turns the result into the sampler's ``denoise(x, t)``.

The spatial condition may be a tensor or a :class:`PhotoCondition`, which holds only the
photo and cuts (and rolls) the condition per patch batch: at 4K the whole condition is
134 MB in float16 and its per-step rolled and patched copies as much again.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import torch

from controlmat.choices import PATCH_MODES  # noqa: F401 (re-exported)
from controlmat.diffusion.decode import border_band
from controlmat.models.presets import DOWNSAMPLE


@dataclass
class Condition:
    """What the denoiser is conditioned on, batched like the latent.

    ``tokens`` (B, K, D) global condition; ``null_tokens`` (B, K, D) the empty condition
    (for guidance); ``spatial`` (B, 4, 8h, 8w) photo RGB in [-1, 1] times (1 - mask) and
    the mask, or None (unconditional / globally conditioned generation)."""

    tokens: torch.Tensor
    null_tokens: torch.Tensor | None = None
    spatial: torch.Tensor | None = None

    def repeat_tokens(self, n: int, spatial: torch.Tensor | None) -> Condition:
        """The tokens of each batch item repeated n times (batch-major), for n patches per
        item, with ``spatial`` (already cut into patches) as the spatial condition. (The
        spatial condition is never repeated whole: at 2K that alone took 4 GB.)"""
        def rep(t):
            return None if t is None else t.repeat_interleave(n, dim=0)
        return Condition(rep(self.tokens), rep(self.null_tokens), spatial)

    def with_spatial(self, spatial: torch.Tensor | None) -> Condition:
        return replace(self, spatial=spatial)


ModelFn = Callable[[torch.Tensor, int, Condition], torch.Tensor]


class PhotoCondition:
    """The spatial condition (1, 4, H, W) of a photo, made on demand: photo RGB in [-1, 1]
    times (1 - mask), and the mask: 1 on a border band of ``border`` of each side when
    ``tileable`` (Sec. 5.2), and 1 where ``region`` (an optional (H, W) bool tensor, the
    user's inpainting mask) is set. ``shift`` is a circular roll (dy, dx) applied lazily.

    ``crop`` gives exactly the values of the materialised tensor (same operations, same
    order), in ``dtype``.
    """

    def __init__(self, photo: torch.Tensor, tileable: bool, border: float, *, dtype=torch.float16,
                 shift: tuple[int, int] = (0, 0), region: torch.Tensor | None = None):
        self.photo, self.tileable, self.border, self.dtype, self.shift = photo, tileable, border, dtype, shift
        H, W = photo.shape[-2:]
        if region is not None and tuple(region.shape) != (H, W):
            raise ValueError(f"the region mask is {tuple(region.shape)}, the photo {H}x{W}")
        self.region = region
        self.band = border_band(H, W, border) if tileable else (0, 0)

    @property
    def shape(self) -> tuple[int, int, int, int]:
        return (1, 4, *self.photo.shape[-2:])

    def rolled(self, dy: int, dx: int) -> PhotoCondition:
        sy, sx = self.shift
        return PhotoCondition(self.photo, self.tileable, self.border, dtype=self.dtype, shift=(sy + dy, sx + dx),
                              region=self.region)

    def crop(self, top: int, left: int, h: int, w: int) -> torch.Tensor:
        """(1, 4, h, w) of the (rolled) condition from (top, left), wrapping around."""
        H, W = self.photo.shape[-2:]
        dev = self.photo.device
        rows = (torch.arange(top, top + h, device=dev) - self.shift[0]) % H
        cols = (torch.arange(left, left + w, device=dev) - self.shift[1]) % W
        rgb = self.photo.index_select(-2, rows).index_select(-1, cols).float() * 2 - 1
        by, bx = self.band
        if self.tileable:
            inside_r = (rows >= by) & (rows < H - by)
            inside_c = (cols >= bx) & (cols < W - bx)
            masked = ~(inside_r[:, None] & inside_c[None, :])
        else:
            masked = torch.zeros(h, w, dtype=torch.bool, device=dev)
        if self.region is not None:
            masked = masked | self.region.to(dev).index_select(0, rows).index_select(1, cols)
        mask = masked.to(rgb.dtype)[None]
        return torch.cat([rgb * (1 - mask), mask])[None].to(self.dtype)

    def materialize(self) -> torch.Tensor:
        return self.crop(0, 0, *self.photo.shape[-2:])


def materialize(spatial) -> torch.Tensor | None:
    """The spatial condition as a tensor (a no-op for tensors and None)."""
    return spatial.materialize() if isinstance(spatial, PhotoCondition) else spatial


def cut(spatial, item: int, top: int, left: int, size: int) -> torch.Tensor:
    """(1, 4, size, size): a pixel window of batch item ``item`` of a spatial condition,
    wrapping around."""
    if isinstance(spatial, PhotoCondition):
        return spatial.crop(top, left, size, size)
    return _crop_wrap(spatial[item : item + 1], top, left, size)


@dataclass
class PatchStats:
    """Counts of what the patched wrapper did (for tests and benchmarks)."""

    calls: int = 0  # model calls (patch batches)
    patches: int = 0  # patches denoised
    max_batch_seen: int = 0


def guided(fn: ModelFn, scale: float) -> ModelFn:
    """Classifier-free guidance: eps_u + scale (eps_c - eps_u), one batch of 2B."""
    if scale == 1.0:
        return fn

    def wrapped(x: torch.Tensor, t: int, cond: Condition) -> torch.Tensor:
        if cond.null_tokens is None:
            raise ValueError("guidance needs the empty condition's tokens (null_tokens)")
        spatial = materialize(cond.spatial)
        spatial = None if spatial is None else torch.cat([spatial, spatial])
        both = Condition(torch.cat([cond.tokens, cond.null_tokens]), None, spatial)
        eps_c, eps_u = fn(torch.cat([x, x]), t, both).chunk(2)
        return eps_u + scale * (eps_c - eps_u)

    return wrapped


# --------------------------------------------------------------------------- patches
def grid_patches(x: torch.Tensor, p: int) -> torch.Tensor:
    """(B, C, n_y p, n_x p) -> (B n_y n_x, C, p, p), row-major patches per batch item."""
    b, c, h, w = x.shape
    ny, nx = h // p, w // p
    return x.reshape(b, c, ny, p, nx, p).permute(0, 2, 4, 1, 3, 5).reshape(b * ny * nx, c, p, p)


def grid_unpatches(patches: torch.Tensor, b: int, h: int, w: int) -> torch.Tensor:
    """Inverse of :func:`grid_patches`."""
    p = patches.shape[-1]
    c = patches.shape[1]
    ny, nx = h // p, w // p
    return patches.reshape(b, ny, nx, c, p, p).permute(0, 3, 1, 4, 2, 5).reshape(b, c, h, w)


def pad_wrap(x: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """Circularly extend (..., H, W) to (..., h, w) with h >= H, w >= W (tileable)."""
    H, W = x.shape[-2:]
    if (h, w) == (H, W):
        return x
    rows = torch.arange(h, device=x.device) % H
    cols = torch.arange(w, device=x.device) % W
    return x.index_select(-2, rows).index_select(-1, cols)


def _windows(size: int, p: int, stride: int) -> list[int]:
    """Window starts on a circle of ``size`` at ``stride`` (windows may wrap)."""
    n = max(1, -(-size // stride))
    return [i * stride for i in range(n)]


def _crop_wrap(x: torch.Tensor, top: int, left: int, p: int) -> torch.Tensor:
    h, w = x.shape[-2:]
    rows = torch.arange(top, top + p, device=x.device) % h
    cols = torch.arange(left, left + p, device=x.device) % w
    return x.index_select(-2, rows).index_select(-1, cols)


def patched(fn: ModelFn, p: int, *, mode: str = "grid", max_batch: int = 8,
            stats: PatchStats | None = None, on_batch: Callable[[], None] | None = None) -> ModelFn:
    """Denoise by p x p latent patches, at most ``max_batch`` patches per model call.

    ``grid``: non-overlapping patches; a size that is not a multiple of p is first extended
    with wrap-around (the copies are cropped away afterwards). ``overlap``: windows at
    stride p / 2 around the torus, their predictions averaged (MultiDiffusion). ``full``:
    the whole latent at once. The spatial condition is cut at the same places, x 8.
    """
    if mode not in PATCH_MODES:
        raise ValueError(f"patch mode must be one of {PATCH_MODES}, got {mode!r}")
    if max_batch < 1:
        raise ValueError("max_batch must be >= 1")

    def run(patches: torch.Tensor, t: int, cond: Condition, windows: list[tuple[int, int]] | None = None,
            size: int = 0) -> torch.Tensor:
        """Denoise ``patches`` in batches; the spatial condition is either already cut
        (a tensor batched like ``patches``), or cut here per batch at the pixel
        ``windows`` of each batch item (batch-major), so that only one batch of it exists."""
        outs = []
        for i in range(0, patches.shape[0], max_batch):
            sl = slice(i, i + max_batch)
            if cond.spatial is None:
                spatial = None
            elif windows is None:
                spatial = cond.spatial[sl]
            else:
                n = len(windows)
                spatial = torch.cat([cut(cond.spatial, k // n, *windows[k % n], size)
                                     for k in range(i, min(i + max_batch, patches.shape[0]))])
            c = Condition(cond.tokens[sl], None if cond.null_tokens is None else cond.null_tokens[sl], spatial)
            outs.append(fn(patches[sl], t, c))
            if stats is not None:
                stats.calls += 1
                stats.patches += patches[sl].shape[0]
                stats.max_batch_seen = max(stats.max_batch_seen, patches[sl].shape[0])
            if on_batch is not None:
                on_batch()
        return torch.cat(outs)

    def wrapped(x: torch.Tensor, t: int, cond: Condition) -> torch.Tensor:
        b, _, h, w = x.shape
        if mode == "full":
            return run(x, t, cond.with_spatial(materialize(cond.spatial)))
        if mode == "grid":
            hp, wp = -(-h // p) * p, -(-w // p) * p
            xe = pad_wrap(x, hp, wp)
            n = (hp // p) * (wp // p)
            s8 = p * DOWNSAMPLE
            windows = [(ty * s8, tx * s8) for ty in range(hp // p) for tx in range(wp // p)]  # row-major
            eps = grid_unpatches(run(grid_patches(xe, p), t, cond.repeat_tokens(n, cond.spatial), windows, s8),
                                 b, hp, wp)
            return eps[..., :h, :w]
        # overlap: MultiDiffusion averaging of windows at stride p/2 on the torus
        stride = max(1, p // 2)
        tops, lefts = _windows(h, p, stride), _windows(w, p, stride)
        starts = [(tp, lf) for tp in tops for lf in lefts]
        crops = torch.stack([_crop_wrap(x, tp, lf, p) for tp, lf in starts], dim=1)  # (B, N, C, p, p)
        crops = crops.reshape(b * len(starts), *crops.shape[2:])
        s8 = p * DOWNSAMPLE
        windows = [(tp * DOWNSAMPLE, lf * DOWNSAMPLE) for tp, lf in starts]
        eps_p = run(crops, t, cond.repeat_tokens(len(starts), cond.spatial), windows, s8)
        eps_p = eps_p.reshape(b, len(starts), *eps_p.shape[1:])
        acc = torch.zeros_like(x)
        count = torch.zeros(h, w, dtype=x.dtype, device=x.device)
        for k, (tp, lf) in enumerate(starts):
            rows = torch.arange(tp, tp + p, device=x.device) % h
            cols = torch.arange(lf, lf + p, device=x.device) % w
            idx = (rows[:, None] * w + cols[None, :]).reshape(-1)
            acc.view(b, -1, h * w).index_add_(2, idx, eps_p[:, k].reshape(b, -1, p * p))
            count.view(-1).index_add_(0, idx, torch.ones(p * p, dtype=x.dtype, device=x.device))
        return acc / count

    return wrapped


def rolled(fn: ModelFn, generator: torch.Generator, max_roll: int,
           shifts: list[tuple[int, int]] | None = None) -> ModelFn:
    """Noise rolling (Alg. 1): before each call, draw (ry, rx) uniformly in [0, max_roll)
    from ``generator``, roll the latent by them and the spatial condition by 8 times them
    (so each patch sees its own part of the photo), and roll the prediction back.
    ``shifts``, if given, records the draws."""

    def wrapped(x: torch.Tensor, t: int, cond: Condition) -> torch.Tensor:
        if max_roll <= 0:
            return fn(x, t, cond)
        ry, rx = (int(v) for v in torch.randint(0, max_roll, (2,), generator=generator))
        if shifts is not None:
            shifts.append((ry, rx))
        xr = torch.roll(x, shifts=(ry, rx), dims=(-2, -1))
        spatial = cond.spatial
        if isinstance(spatial, PhotoCondition):
            spatial = spatial.rolled(ry * DOWNSAMPLE, rx * DOWNSAMPLE)
        elif spatial is not None:
            spatial = torch.roll(spatial, shifts=(ry * DOWNSAMPLE, rx * DOWNSAMPLE), dims=(-2, -1))
        eps = fn(xr, t, cond.with_spatial(spatial))
        return torch.roll(eps, shifts=(-ry, -rx), dims=(-2, -1))

    return wrapped


def bind(fn: ModelFn, cond: Condition) -> Callable[[torch.Tensor, int], torch.Tensor]:
    """The sampler's ``denoise(x, t)`` for a fixed condition."""
    return lambda x, t: fn(x, t, cond)


def count_batches(h: int, w: int, p: int, mode: str, max_batch: int, batch: int = 1) -> int:
    """Model calls per denoising step of :func:`patched` (for progress bars)."""
    if mode == "full":
        return 1
    if mode == "grid":
        n = (-(-h // p)) * (-(-w // p))
    else:
        stride = max(1, p // 2)
        n = len(_windows(h, p, stride)) * len(_windows(w, p, stride))
    return -(-(n * batch) // max_batch)
