"""Reading and writing single image files: 8/16-bit PNG, JPEG, TIFF, 32-bit float EXR.

Arrays are float32 (H, W, C) in [0, 1] (EXR: any float), C in {1, 3, 4}. Pillow opens
every file first, which checks that it is an image and how large it is before anything is
decoded (decompression bombs); 16-bit colour PNG and TIFF are decoded with OpenCV because
Pillow reduces them to 8 bits.
"""

from __future__ import annotations

import contextlib
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image, ImageCms, ImageOps, UnidentifiedImageError

from controlmat.errors import InputError

#: Largest image accepted, in pixels (about 11000 x 11000). Pillow's own limit is lifted
#: so that this one, with its clearer message, is the one that applies.
DEFAULT_MAX_PIXELS = 120_000_000
Image.MAX_IMAGE_PIXELS = None

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".exr", ".bmp", ".webp", ".tga")


@dataclass
class ImageData:
    """Pixels of one file and how they were stored."""

    pixels: np.ndarray  # float32 (H, W, C)
    bits: int  # 8, 16 or 32 (float)
    mode: str  # the file's colour mode as Pillow names it ("RGB", "L", "I;16", ...)

    @property
    def size(self) -> tuple[int, int]:
        """(width, height)."""
        return self.pixels.shape[1], self.pixels.shape[0]


def _png_bit_depth(path: Path) -> int | None:
    with open(path, "rb") as f:
        head = f.read(26)
    if len(head) == 26 and head[:8] == b"\x89PNG\r\n\x1a\n":
        return head[24]
    return None


def _stored_bits(path: Path, im: Image.Image) -> int | None:
    """Bits per sample as stored (Pillow's mode hides 16-bit colour)."""
    if im.format == "PNG":
        return _png_bit_depth(path)
    if im.format == "TIFF":
        per_sample = im.tag_v2.get(258, (8,))
        per_sample = per_sample if isinstance(per_sample, tuple) else (per_sample,)
        return max(per_sample)
    return None


def check_file(path: Path) -> None:
    """Raise InputError unless ``path`` is a non-empty readable file."""
    if not path.exists():
        raise InputError(f"{path}: no such file")
    if not path.is_file():
        raise InputError(f"{path}: not a file")
    if path.stat().st_size == 0:
        raise InputError(f"{path}: the file is empty (0 bytes)")
    if not os.access(path, os.R_OK):
        raise InputError(f"{path}: not readable (check its permissions)")


def image_size(path: str | os.PathLike) -> tuple[int, int, str]:
    """(width, height, mode) of an image file without decoding its pixels."""
    path = Path(path)
    check_file(path)
    if path.suffix.lower() == ".exr":
        pixels = _read_exr(path)
        return pixels.shape[1], pixels.shape[0], "F"
    try:
        with Image.open(path) as im:
            return im.size[0], im.size[1], im.mode
    except UnidentifiedImageError:
        raise InputError(f"{path}: not an image file Pillow can read") from None
    except OSError as e:
        raise InputError(f"{path}: cannot read the image ({e})") from None


#: EXIF orientations that turn an image by 90 degrees (width and height swap).
_TRANSPOSING = (5, 6, 7, 8)


def oriented_size(path: str | os.PathLike) -> tuple[int, int]:
    """(width, height) of an image as a photo is read (its EXIF orientation applied), from
    the header alone; InputError naming the file when it is missing or not an image."""
    w, h, _ = image_size(path)
    if Path(path).suffix.lower() != ".exr":
        with contextlib.suppress(OSError, SyntaxError, ValueError), Image.open(path) as im:
            if im.getexif().get(0x0112, 1) in _TRANSPOSING:
                w, h = h, w
    if w == 0 or h == 0:
        raise InputError(f"{path}: the image has no pixels ({w}x{h})")
    return w, h


def read_image(
    path: str | os.PathLike,
    *,
    max_pixels: int = DEFAULT_MAX_PIXELS,
    exif_transpose: bool = False,
    to_srgb: bool = False,
    reduce_to: int | None = None,
) -> ImageData:
    """Decode an image file to float32 (H, W, C) in [0, 1].

    Grayscale stays 1 channel, gray + alpha becomes 2 -> (L, L, L, A) as 4 channels, palette
    images are expanded, CMYK is converted to RGB. ``exif_transpose`` applies the EXIF
    orientation (photos); ``to_srgb`` converts an embedded ICC profile to sRGB (photos).
    ``reduce_to`` (8-bit images) decodes a large image at a reduced size whose shorter side
    is still at least that many pixels: a JPEG through its DCT scaling (Pillow's draft mode),
    others by an integer box reduction after decoding; so that the memory a capture needs is
    bounded by its output size, not by the photo's (a 100 MP JPEG at 512 px decodes at 1/8).
    Raises InputError naming the file for anything that is not a readable image.
    """
    path = Path(path)
    check_file(path)
    if path.suffix.lower() == ".exr":
        pixels = _read_exr(path)
        _check_pixels(path, pixels.shape[1], pixels.shape[0], max_pixels)
        return ImageData(pixels, 32, "F")
    try:
        with Image.open(path) as im:
            _check_pixels(path, im.size[0], im.size[1], max_pixels)
            bits = _stored_bits(path, im)
            if bits == 16 and im.mode not in ("I;16", "I;16B", "I;16L", "I"):
                pixels = _read_cv2(path)
                if exif_transpose:
                    pixels = _exif_transpose_array(im, pixels)
                return ImageData(pixels, 16, im.mode)
            if reduce_to and im.format == "JPEG" and min(im.size) > 2 * reduce_to:
                im.draft(im.mode, (reduce_to, reduce_to))  # a 1/2, 1/4 or 1/8 decode, both sides >= reduce_to
            if exif_transpose:
                im = ImageOps.exif_transpose(im)
            im.load()
            if reduce_to and min(im.size) >= 2 * reduce_to:
                im = im.reduce(min(im.size) // reduce_to)
            if to_srgb:
                im = _icc_to_srgb(im)
            return _from_pillow(im, bits)
    except InputError:
        raise
    except UnidentifiedImageError:
        raise InputError(
            f"{path}: not an image file (supported: PNG, JPEG, TIFF, EXR, BMP, WebP)"
        ) from None
    except (OSError, SyntaxError, ValueError) as e:
        raise InputError(f"{path}: the image is corrupt or truncated ({e})") from None


def _check_pixels(path: Path, width: int, height: int, max_pixels: int) -> None:
    if width * height > max_pixels:
        raise InputError(
            f"{path}: {width}x{height} is {width * height / 1e6:.0f} megapixels, over the limit "
            f"of {max_pixels / 1e6:.0f} (a protection against decompression bombs); "
            "downscale the image first"
        )
    if width == 0 or height == 0:
        raise InputError(f"{path}: the image has no pixels ({width}x{height})")


def _from_pillow(im: Image.Image, bits: int | None) -> ImageData:
    mode = im.mode
    if mode == "P":
        im = im.convert("RGBA" if "transparency" in im.info else "RGB")
    elif mode == "CMYK":
        im = im.convert("RGB")
    elif mode == "1":
        im = im.convert("L")
    elif mode == "PA":
        im = im.convert("RGBA")
    if im.mode in ("I;16", "I;16B", "I;16L"):
        arr = np.asarray(im, dtype=np.uint16).astype(np.float32) / 65535.0
        return ImageData(arr[..., None], 16, mode)
    if im.mode == "I":
        arr = np.asarray(im, dtype=np.int64).astype(np.float32)
        scale = 65535.0 if arr.max(initial=0) <= 65535 else float(2**31 - 1)
        return ImageData(np.clip(arr / scale, 0, 1)[..., None], 16, mode)
    if im.mode == "F":
        return ImageData(np.asarray(im, dtype=np.float32)[..., None], 32, mode)
    if im.mode == "LA":
        arr = np.asarray(im, dtype=np.uint8).astype(np.float32) / 255.0
        arr = np.concatenate([arr[..., :1]] * 3 + [arr[..., 1:2]], axis=-1)
        return ImageData(arr, 8, mode)
    if im.mode not in ("L", "RGB", "RGBA"):
        im = im.convert("RGB")
    arr = np.asarray(im, dtype=np.uint8).astype(np.float32) / 255.0
    if arr.ndim == 2:
        arr = arr[..., None]
    return ImageData(arr, bits or 8, mode)


def _read_cv2(path: Path) -> np.ndarray:
    import cv2

    data = np.fromfile(path, dtype=np.uint8)
    arr = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    if arr is None:
        raise InputError(f"{path}: the image is corrupt or truncated (OpenCV could not decode it)")
    scale = {np.dtype(np.uint16): 65535.0, np.dtype(np.uint8): 255.0}.get(arr.dtype, 1.0)
    arr = arr.astype(np.float32) / scale
    if arr.ndim == 2:
        return arr[..., None]
    if arr.shape[2] == 3:
        return arr[..., ::-1].copy()
    if arr.shape[2] == 4:
        return arr[..., [2, 1, 0, 3]].copy()
    return arr


def _exif_transpose_array(im: Image.Image, arr: np.ndarray) -> np.ndarray:
    orientation = im.getexif().get(0x0112, 1)
    ops = {
        2: lambda a: a[:, ::-1],
        3: lambda a: a[::-1, ::-1],
        4: lambda a: a[::-1],
        5: lambda a: a.transpose(1, 0, 2),
        6: lambda a: np.rot90(a, -1),
        7: lambda a: np.rot90(a, 1)[::-1],  # transverse
        8: lambda a: np.rot90(a, 1),
    }
    return np.ascontiguousarray(ops[orientation](arr)) if orientation in ops else arr


def _icc_to_srgb(im: Image.Image) -> Image.Image:
    icc = im.info.get("icc_profile")
    if not icc or im.mode not in ("RGB", "RGBA", "L", "CMYK"):
        return im
    try:
        import io

        src = ImageCms.ImageCmsProfile(io.BytesIO(icc))
        dst = ImageCms.createProfile("sRGB")
        out_mode = "RGBA" if im.mode == "RGBA" else "RGB"
        return ImageCms.profileToProfile(im, src, dst, outputMode=out_mode)
    except (ImageCms.PyCMSError, OSError, ValueError) as e:
        warnings.warn(f"ignoring an ICC profile that cannot be applied ({e})", stacklevel=3)
        return im


def _read_exr(path: Path) -> np.ndarray:
    import OpenEXR

    try:
        with OpenEXR.File(str(path)) as f:
            channels = {name: np.array(ch.pixels, dtype=np.float32) for name, ch in f.channels().items()}
    except Exception as e:  # OpenEXR raises plain RuntimeError/Exception for bad files
        raise InputError(f"{path}: not a readable EXR file ({e})") from None
    for names in (("RGBA",), ("RGB",), ("R", "G", "B"), ("Y",), ("R",), ("Z",)):
        if all(n in channels for n in names):
            arrays = [channels[n] for n in names]
            arr = arrays[0] if len(arrays) == 1 else np.stack(arrays, axis=-1)
            return arr[..., None] if arr.ndim == 2 else arr
    if len(channels) == 1:
        arr = next(iter(channels.values()))
        return arr[..., None] if arr.ndim == 2 else arr
    raise InputError(f"{path}: EXR channels {sorted(channels)} are not RGB, RGBA, Y or R")


def write_image(path: str | os.PathLike, pixels: np.ndarray, bits: int = 8) -> None:
    """Write float (H, W, C) pixels in [0, 1] (C in 1, 3, 4) as PNG (8 or 16 bit), JPEG
    (8 bit) or EXR (float32, bits ignored), chosen by the file extension."""
    path = Path(path)
    if pixels.ndim == 2:
        pixels = pixels[..., None]
    ext = path.suffix.lower()
    if ext == ".exr":
        import OpenEXR

        arr = np.ascontiguousarray(pixels.astype(np.float32))
        name = {1: "Y", 3: "RGB", 4: "RGBA"}[arr.shape[2]]
        header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
        data = arr[..., 0] if name == "Y" else arr
        OpenEXR.File(header, {name: np.ascontiguousarray(data)}).write(str(path))
        return
    if bits not in (8, 16):
        raise InputError(f"bit depth must be 8 or 16, got {bits}")
    if ext in (".jpg", ".jpeg") and bits != 8:
        raise InputError(f"{path.name}: JPEG holds 8 bits only; use PNG for 16-bit maps")
    if bits == 16 and ext != ".png":
        raise InputError(f"{path.name}: 16-bit maps are written as PNG only")
    clipped = np.clip(pixels, 0.0, 1.0)
    if bits == 8:
        arr = np.rint(clipped * 255.0).astype(np.uint8)
        im = Image.fromarray(arr[..., 0] if arr.shape[2] == 1 else arr)
        kwargs = {"quality": 95} if ext in (".jpg", ".jpeg") else {"compress_level": 6}
        im.save(path, **kwargs)
        return
    arr = np.rint(clipped * 65535.0).astype(np.uint16)
    if arr.shape[2] == 1:
        Image.fromarray(arr[..., 0]).save(path)
        return
    import cv2

    bgr = arr[..., ::-1] if arr.shape[2] == 3 else arr[..., [2, 1, 0, 3]]
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(bgr))
    if not ok:
        raise OSError(f"{path}: OpenCV could not encode a 16-bit PNG")
    buf.tofile(path)


def read_mask(path: str | os.PathLike, reduce_to: int | None = None) -> np.ndarray:
    """An inpainting mask image as (H, W) float32 in [0, 1] (white = regenerate: the mean
    of its colour channels; EXIF orientation applied), decoded at a reduced size when
    ``reduce_to`` is given."""
    px = read_image(path, exif_transpose=True, reduce_to=reduce_to).pixels
    return px[..., : min(3, px.shape[-1])].mean(-1)


def check_mask(path: str | os.PathLike, photo_wh: tuple[int, int], name: str | None = None) -> None:
    """Refuse a mask that is missing, not an image, of another aspect ratio than the photo
    (``photo_wh``), empty or white everywhere, from its header and a small decode; the
    messages name ``name`` (default: the path)."""
    name = name or str(path)
    w, h = oriented_size(path)
    pw, ph = photo_wh
    if abs(w / h - pw / ph) > 0.01 * pw / ph:
        raise InputError(f"{name}: the mask is {w}x{h} and the photo {pw}x{ph}, another aspect ratio; draw the "
                         "mask over the photo itself (any size of the same shape is resized)")
    marked = read_mask(path, reduce_to=256) > 0.5
    if not marked.any():
        raise InputError(f"{name}: the mask is empty (no white pixel); white marks the region to regenerate")
    if marked.all():
        raise InputError(f"{name}: the mask is white everywhere, so nothing of the photo would be kept; mark only "
                         "the region to regenerate")

