"""MaterialMaps: the one place that knows channel order, ranges and colour spaces.

Conventions (../DESIGN.md, "Conventions"):

- ``basecolor``: (..., 3, H, W), sRGB-encoded, [0, 1].
- ``normal``: (..., 3, H, W), tangent-space vectors in [-1, 1], OpenGL convention
  (+X right, +Y up, so the green channel points up; row 0 is the top of the image). Unit
  length up to the quantisation of the file they came from (files round-trip bit for bit);
  :meth:`MaterialMaps.unit_normal` gives exact unit vectors.
- ``height``: (..., 1, H, W), [0, 1]; the range it had before normalisation is kept in
  ``height_range`` (in the units of the source, e.g. metres or file values).
- ``roughness``: (..., 1, H, W), perceptual roughness in [0, 1]; GGX alpha = roughness².
- ``metallic``: (..., 1, H, W), [0, 1], linear.
- ``opacity``: (..., 1, H, W), [0, 1], linear; 1 is opaque.

Networks see the 9-channel packing of :meth:`MaterialMaps.to_tensor`: basecolor (3),
normal x and y (2), height, roughness, metallic, opacity, every channel scaled to [-1, 1].

Every tensor shares the same leading batch shape (empty for one material), device and
dtype. All spatial operations (derivatives, rolls, resizes) wrap around the edges because
materials are tileable.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F

from controlmat.errors import InputError
from controlmat.material.relief import (  # noqa: F401 (re-exported: maps is where conventions are looked up)
    DEFAULT_DEPTH,
    DEPTH_AGREEMENT,
    MAX_SLOPE,
    flip_green,
    height_from_normal,
    height_normal_agreement,
    measure_normal_convention,
    normal_from_height,
    normal_from_xy,
    normal_z,
    relief_depths,
    relief_from_normals,
    renormalize,
    unit_normal_from_xy,
)

#: Map names in the order of the 9-channel tensor, with their channel counts.
CHANNELS: dict[str, int] = {
    "basecolor": 3,
    "normal": 2,
    "height": 1,
    "roughness": 1,
    "metallic": 1,
    "opacity": 1,
}
#: Map names of a material, in file order; normal has 3 channels in a file.
MAP_NAMES: tuple[str, ...] = tuple(CHANNELS)
#: Colour space of each map as stored in files.
COLORSPACE: dict[str, str] = {
    "basecolor": "srgb",
    "normal": "linear",
    "height": "linear",
    "roughness": "linear",
    "metallic": "linear",
    "opacity": "linear",
}
#: Value of a map that a material does not have.
DEFAULTS: dict[str, float] = {"metallic": 0.0, "opacity": 1.0, "roughness": 0.5, "height": 0.5}
#: Decoded opacity within this of 1 (or 0) is made exactly 1 (or 0): eight 8-bit steps, below
#: what the VAE resolves, so that a material a network decodes as 0.97 opaque is opaque
#: (PNG alpha dropped, glTF alphaMode OPAQUE) rather than blended.
OPACITY_SNAP = 8 / 255
#: A pixel below this opacity is a cut-out; a map with cut-outs on fewer than CUTOUT_SHARE of
#: its pixels has none (noise, such as a decoded 0.957 on 1% of a wood carving) and is opaque.
CUTOUT = 0.5
CUTOUT_SHARE = 1e-3


def resize_image(img: torch.Tensor, w: int, h: int) -> torch.Tensor:
    """(C, H, W) -> (C, h, w), bilinear, antialiased when it shrinks (how photos are resampled
    for the condition and the colour anchoring); ``img`` itself when it is that size."""
    if img.shape[-2:] == (h, w):
        return img
    return F.interpolate(img[None], size=(h, w), mode="bilinear", align_corners=False, antialias=True)[0]


def has_cutouts(opacity: torch.Tensor) -> bool:
    """Whether an opacity map has real cut-outs: at least CUTOUT_SHARE of its pixels clearly
    transparent (below CUTOUT). The minimum would call a map with one noisy pixel transparent."""
    return float((opacity < CUTOUT).float().mean()) >= CUTOUT_SHARE


def snap_opacity(opacity: torch.Tensor, tol: float = OPACITY_SNAP) -> torch.Tensor:
    """Opacity with no real cut-outs (has_cutouts) made exactly 1 everywhere; otherwise the
    values within ``tol`` of 1 or of 0 set to exactly 1 or 0."""
    if not has_cutouts(opacity):
        return torch.ones_like(opacity)
    return torch.where(opacity >= 1 - tol, torch.ones_like(opacity),
                       torch.where(opacity <= tol, torch.zeros_like(opacity), opacity))
#: Number of channels of the network tensor.
NUM_CHANNELS = sum(CHANNELS.values())  # 9



def srgb_to_linear(x: torch.Tensor) -> torch.Tensor:
    """sRGB-encoded [0, 1] -> linear [0, 1] (IEC 61966-2-1), any shape."""
    x = x.clamp(0.0, 1.0)
    return torch.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(x: torch.Tensor) -> torch.Tensor:
    """Linear [0, 1] -> sRGB-encoded [0, 1] (IEC 61966-2-1), any shape; clamps first."""
    x = x.clamp(0.0, 1.0)
    return torch.where(x <= 0.0031308, x * 12.92, 1.055 * x.clamp_min(1e-12) ** (1 / 2.4) - 0.055)


def _check_map(name: str, value: torch.Tensor, channels: int) -> None:
    if not isinstance(value, torch.Tensor):
        raise TypeError(f"MaterialMaps.{name} must be a torch.Tensor, got {type(value).__name__}")
    if value.dim() < 3 or value.shape[-3] != channels:
        raise ValueError(
            f"MaterialMaps.{name} must have shape (..., {channels}, H, W), got {tuple(value.shape)}"
        )


@dataclass
class MaterialMaps:
    """A PBR material (or a batch of them) in controlmat's conventions (module docstring).

    Build one from loose maps with :meth:`from_maps`, which fills in what is missing; from
    a network tensor with :meth:`from_tensor`. Methods return new objects; maps are never
    changed in place.
    """

    basecolor: torch.Tensor
    normal: torch.Tensor
    height: torch.Tensor
    roughness: torch.Tensor
    metallic: torch.Tensor
    opacity: torch.Tensor
    #: The height range before normalisation to [0, 1], in source units: (low, high).
    height_range: tuple[float, float] = (0.0, 1.0)
    #: Free-form metadata that travels with the maps (seed, source, preset...).
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        shapes = {}
        for name in MAP_NAMES:
            value = getattr(self, name)
            _check_map(name, value, 3 if name == "normal" else CHANNELS[name])
            shapes[name] = (value.shape[:-3], value.shape[-2:])
        first = shapes["basecolor"]
        for name, shape in shapes.items():
            if shape != first:
                raise InputError(
                    f"maps of different sizes: basecolor is {_fmt(first)} but {name} is "
                    f"{_fmt(shape)}; resize them to the same size (e.g. `--resize`)"
                )

    # ----------------------------------------------------------------- construction
    @classmethod
    def from_maps(
        cls,
        basecolor: torch.Tensor,
        normal: torch.Tensor | None = None,
        height: torch.Tensor | None = None,
        roughness: torch.Tensor | None = None,
        metallic: torch.Tensor | None = None,
        opacity: torch.Tensor | None = None,
        *,
        height_range: tuple[float, float] | None = None,
        depth: float = DEFAULT_DEPTH,
        meta: dict | None = None,
    ) -> MaterialMaps:
        """Complete a material from the maps that exist.

        Missing opacity is 1, missing metallic 0, missing roughness 0.5. A missing height
        is integrated from the normals (periodic Frankot-Chellappa, :func:`height_from_normal`)
        and a missing normal is derived from the height (:func:`normal_from_height`); with
        neither, the material is flat (height 0.5, normal (0, 0, 1)). ``normal`` may have 2
        channels (x, y; z is reconstructed) or 3 (kept as given, so that file values
        round-trip; see :func:`renormalize`). A ``height`` outside [0, 1] is normalised to
        [0, 1] and its original range recorded, unless ``height_range`` is given.
        """
        meta = dict(meta or {})
        derived = []
        lead, size = basecolor.shape[:-3], basecolor.shape[-2:]
        like = basecolor

        def const(value: float) -> torch.Tensor:
            return torch.full((*lead, 1, *size), value, dtype=like.dtype, device=like.device)

        if normal is not None and normal.shape[-3] == 2:
            normal = torch.cat([normal, normal_z(normal)], dim=-3)
        if height is not None and height_range is None and (
            float(height.min()) < 0.0 or float(height.max()) > 1.0
        ):
            height, height_range = normalize_range(height)
        if height is None and normal is not None:
            # Range in relief units: 1 is ``depth`` times the width.
            height, height_range = normalize_range(height_from_normal(normal, depth))
            derived.append("height")
        if normal is None and height is not None:
            normal = normal_from_height(height, depth)
            derived.append("normal")
        if normal is None:
            flat = torch.zeros((*lead, 3, *size), dtype=like.dtype, device=like.device)
            flat[..., 2, :, :] = 1.0
            normal, height = flat, const(DEFAULTS["height"])
        if derived:
            meta["derived"] = derived
        return cls(
            basecolor=basecolor,
            normal=normal,
            height=height,
            roughness=roughness if roughness is not None else const(DEFAULTS["roughness"]),
            metallic=metallic if metallic is not None else const(DEFAULTS["metallic"]),
            opacity=opacity if opacity is not None else const(DEFAULTS["opacity"]),
            height_range=height_range or (0.0, 1.0),
            meta=meta,
        )

    @classmethod
    def from_tensor(cls, x: torch.Tensor, *, inplace: bool = False, **kwargs) -> MaterialMaps:
        """Unpack the (..., 9, H, W) network tensor in [-1, 1] (values outside are clamped).

        The normal's z is reconstructed and the vector renormalised. ``inplace`` clamps and
        rescales ``x`` itself (it is then consumed: a 4K material saves 1.2 GB of copies).
        """
        if x.dim() < 3 or x.shape[-3] != NUM_CHANNELS:
            raise ValueError(f"expected (..., {NUM_CHANNELS}, H, W), got {tuple(x.shape)}")
        if inplace:
            x.clamp_(-1.0, 1.0)
            parts = dict(zip(MAP_NAMES, torch.split(x, list(CHANNELS.values()), dim=-3), strict=True))
            normal = normal_from_xy(parts.pop("normal"))
            maps = {name: value.add_(1.0).mul_(0.5) for name, value in parts.items()}
            return cls(normal=normal, **maps, **kwargs)
        x = x.clamp(-1.0, 1.0)
        parts = dict(zip(MAP_NAMES, torch.split(x, list(CHANNELS.values()), dim=-3), strict=True))
        normal = normal_from_xy(parts.pop("normal"))
        maps = {name: (value + 1.0) * 0.5 for name, value in parts.items()}
        return cls(normal=normal, **maps, **kwargs)

    def to_tensor(self) -> torch.Tensor:
        """Pack into the (..., 9, H, W) network tensor, every channel in [-1, 1]."""
        parts = []
        for name in MAP_NAMES:
            value = getattr(self, name)
            if name == "normal":
                parts.append(renormalize(value)[..., :2, :, :])
            else:
                parts.append(value * 2.0 - 1.0)
        return torch.cat(parts, dim=-3)

    # ----------------------------------------------------------------- properties
    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) in pixels."""
        return tuple(self.basecolor.shape[-2:])

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return tuple(self.basecolor.shape[:-3])

    @property
    def device(self) -> torch.device:
        return self.basecolor.device

    @property
    def dtype(self) -> torch.dtype:
        return self.basecolor.dtype

    def maps(self) -> dict[str, torch.Tensor]:
        """The six maps by name, in file order."""
        return {name: getattr(self, name) for name in MAP_NAMES}

    def unit_normal(self) -> torch.Tensor:
        """The normals renormalised to unit length (z >= 0), for shading."""
        return renormalize(self.normal)

    def basecolor_linear(self) -> torch.Tensor:
        """Basecolor decoded from sRGB to linear RGB, for shading."""
        return srgb_to_linear(self.basecolor)

    # ----------------------------------------------------------------- transforms
    def apply(self, fn, *, normal_fn=None, renormalize_normal: bool = False) -> MaterialMaps:
        """A new material with ``fn`` applied to every map (``normal_fn``, if given, to the
        normal, which is renormalised afterwards if asked). Metadata is copied."""
        normal_fn = normal_fn or fn
        new = {name: fn(value) for name, value in self.maps().items() if name != "normal"}
        new["normal"] = normal_fn(self.normal)
        if renormalize_normal:
            new["normal"] = renormalize(new["normal"])
        return dataclasses.replace(self, **new, meta=dict(self.meta))

    def to(self, device=None, dtype=None) -> MaterialMaps:
        """Move every map to ``device`` and/or ``dtype``."""
        return self.apply(lambda t: t.to(device=device, dtype=dtype))

    def to_dx(self) -> torch.Tensor:
        """The normal in DirectX convention (green down), (..., 3, H, W)."""
        return flip_green(self.normal)

    @classmethod
    def normal_from_dx(cls, normal_dx: torch.Tensor) -> torch.Tensor:
        """DirectX normals -> OpenGL normals (the same flip; it is an involution)."""
        return flip_green(normal_dx)

    def roll(self, shift_y: int, shift_x: int) -> MaterialMaps:
        """Circular shift by (rows, columns): pixel (r, c) moves to (r + shift_y, c + shift_x)."""
        return self.apply(lambda t: torch.roll(t, shifts=(shift_y, shift_x), dims=(-2, -1)))

    def crop(self, top: int, left: int, height: int, width: int, *, wrap: bool = True) -> MaterialMaps:
        """Crop a window; with ``wrap`` it may run over the edges (tileable materials)."""
        h, w = self.shape
        if height <= 0 or width <= 0:
            raise ValueError(f"crop size must be positive, got {height}x{width}")
        if not wrap and (top < 0 or left < 0 or top + height > h or left + width > w):
            raise ValueError(f"crop {height}x{width} at ({top}, {left}) leaves the {h}x{w} maps")
        if 0 <= top and top + height <= h and 0 <= left and left + width <= w:
            return self.apply(lambda t: t[..., top : top + height, left : left + width])
        rows = torch.arange(top, top + height, device=self.device) % h
        cols = torch.arange(left, left + width, device=self.device) % w
        return self.apply(lambda t: t.index_select(-2, rows).index_select(-1, cols))

    def resize(self, height: int, width: int | None = None) -> MaterialMaps:
        """Resample to (height, width) with wrap-around borders (bilinear when enlarging,
        antialiased when shrinking); normals are renormalised afterwards."""
        width = width or height
        return self.apply(lambda t: resize_wrapped(t, height, width), renormalize_normal=True)

    def relief(self, max_size: int = 1024) -> float:
        """The displacement scale of this height map, fitted to its normals
        (:func:`relief_from_normals`, at most ``max_size`` pixels across), or DEFAULT_DEPTH
        when they say nothing (a flat height, or one at odds with the normals)."""
        m = self.at_most(max_size)
        depth = relief_from_normals(m.height, m.normal)
        return DEFAULT_DEPTH if depth is None else depth

    def at_most(self, max_size: int) -> MaterialMaps:
        """This material, or a copy resized (wrapping) to at most ``max_size`` pixels across."""
        h, w = self.shape
        s = max_size / max(h, w)
        return self.resize(max(1, round(h * s)), max(1, round(w * s))) if s < 1 else self

    def normalized_height(self) -> MaterialMaps:
        """Stretch the height to span [0, 1], recording the range it spanned before."""
        height, (lo, hi) = normalize_range(self.height)
        old_lo, old_hi = self.height_range
        span = old_hi - old_lo
        new_range = (old_lo + lo * span, old_lo + hi * span)
        return dataclasses.replace(self, height=height, height_range=new_range, meta=dict(self.meta))

    # ----------------------------------------------------------------- batching
    @classmethod
    def stack(cls, items: Sequence[MaterialMaps]) -> MaterialMaps:
        """Batch single materials (or batches, concatenated along the first axis)."""
        if not items:
            raise ValueError("stack() needs at least one material")
        op = torch.stack if not items[0].batch_shape else torch.cat
        maps = {name: op([getattr(m, name) for m in items]) for name in MAP_NAMES}
        return cls(**maps, height_range=items[0].height_range, meta=dict(items[0].meta))

    def unbind(self) -> list[MaterialMaps]:
        """Split a batch along its first axis."""
        if not self.batch_shape:
            return [self]
        per_map = {name: getattr(self, name).unbind(0) for name in MAP_NAMES}
        return [
            MaterialMaps(**{n: per_map[n][i] for n in MAP_NAMES}, height_range=self.height_range,
                         meta=dict(self.meta))
            for i in range(self.batch_shape[0])
        ]

    def __len__(self) -> int:
        return self.batch_shape[0] if self.batch_shape else 1

    def check_finite(self, what: str = "material") -> MaterialMaps:
        """Raise InputError if any map holds NaN or infinity."""
        for name, value in self.maps().items():
            # A sum is finite iff every value is (maps are bounded, so it cannot overflow);
            # it reads the data once, where isfinite() costs three passes.
            if not torch.isfinite(value.sum(dtype=torch.float64)):
                bad = int((~torch.isfinite(value)).sum())
                raise InputError(f"{what}: the {name} map holds {bad} NaN or infinite values")
        return self


def _fmt(shape) -> str:
    lead, (h, w) = shape
    return f"{w}x{h}" + (f" (batch {tuple(lead)})" if len(lead) else "")


def normalize_range(x: torch.Tensor) -> tuple[torch.Tensor, tuple[float, float]]:
    """Stretch to [0, 1] over the whole tensor; returns the (low, high) it spanned.

    A constant map becomes 0.5 (no relief), keeping its value as both ends of the range.
    """
    lo, hi = float(x.min()), float(x.max())
    if hi - lo < 1e-12:
        return torch.full_like(x, 0.5), (lo, hi)
    return (x - lo) / (hi - lo), (lo, hi)


def resize_wrapped(t: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Resize (..., C, H, W) with periodic boundaries (a tiling stays a tiling): pad by
    wrap, resample, crop."""
    h, w = t.shape[-2:]
    if (h, w) == (height, width):
        return t.clone()
    lead = t.shape[:-3]
    x = t.reshape(-1, *t.shape[-3:])
    dtype = x.dtype
    if not dtype.is_floating_point:
        x = x.float()
    # Pad with wrapped source pixels, enough for the filter's support, and a whole number
    # of output pixels so that the padded resize samples exactly where the plain one would.
    pad_y = _exact_pad(h, height, max(2, math.ceil(2 * h / height) + 1))
    pad_x = _exact_pad(w, width, max(2, math.ceil(2 * w / width) + 1))
    x = torch.cat([x[..., h - pad_y :, :], x, x[..., :pad_y, :]], dim=-2)
    x = torch.cat([x[..., :, w - pad_x :], x, x[..., :, :pad_x]], dim=-1)
    top, left = pad_y * height // h, pad_x * width // w
    antialias = height < h or width < w
    y = F.interpolate(x, size=(height + 2 * top, width + 2 * left), mode="bilinear",
                      align_corners=False, antialias=antialias)
    y = y[..., top : top + height, left : left + width]
    return y.to(dtype).reshape(*lead, *y.shape[-3:])


def _exact_pad(size: int, new_size: int, at_least: int) -> int:
    """The smallest padding >= ``at_least`` (at most ``size``) that maps to a whole number
    of pixels at the new size."""
    unit = size // math.gcd(size, new_size)
    return min(size, unit * math.ceil(at_least / unit))


class MaterialMean:
    """The running per-pixel mean of materials of one size and height range (added one at a
    time, so that n 4K draws need not be held at once): every map averaged, the normals by
    their mean direction (the mean of the unit vectors, renormalised); and the spread, per
    map the mean over pixels of the materials' standard deviation (normal: of the unit
    vectors' components)."""

    def __init__(self) -> None:
        self.count = 0
        self._sum: dict[str, torch.Tensor] = {}
        self._sq: dict[str, torch.Tensor] = {}
        self._like: tuple | None = None  # (shape, height_range) of the first material
        self._meta: dict = {}

    def add(self, m: MaterialMaps) -> None:
        like = (m.shape, m.height_range)
        if self._like is not None and like != self._like:
            raise ValueError("MaterialMean: materials of different sizes or height ranges")
        for name in MAP_NAMES:
            v = (m.unit_normal() if name == "normal" else getattr(m, name)).float()
            if self._like is None:
                self._sum[name], self._sq[name] = v.clone(), v * v
            else:
                self._sum[name] += v
                self._sq[name] += v * v
        if self._like is None:
            self._like, self._meta = like, dict(m.meta)
        self.count += 1

    def result(self) -> MaterialMaps:
        if self._like is None:
            raise ValueError("MaterialMean: no material added")
        n = self.count
        maps = {name: self._sum[name] / n for name in MAP_NAMES}
        maps["normal"] = renormalize(maps["normal"])
        return MaterialMaps(**maps, height_range=self._like[1], meta=dict(self._meta))

    def spread(self) -> dict[str, float]:
        n = self.count
        if n < 2:
            return dict.fromkeys(MAP_NAMES, 0.0)
        out = {}
        for name in MAP_NAMES:
            mean = self._sum[name].double() / n
            var = (self._sq[name].double() / n - mean * mean).clamp_min(0) * (n / (n - 1))
            out[name] = float(var.sqrt().mean())
        return out
