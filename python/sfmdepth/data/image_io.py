"""Image decoding, resizing and atomic file writing for `sfmdepth.data`.

Resizing uses Pillow's bilinear filter, which widens its support when shrinking (it is
antialiased: 1242×375 → 416×128 averages about 3×3 source pixels per output pixel instead of
sampling 2×2 and aliasing). The resized image stays uint8 (Pillow resizes 8-bit images in
8 bits), so a cached frame (`sfmdepth prepare`) is bit-identical to a freshly decoded one.
"""

from __future__ import annotations

import os
import sys
import warnings
from pathlib import Path
from typing import List, Optional, Sequence, Tuple, Union

import numpy as np
from PIL import Image

from ..config import check_image_size
from ..files import natural_key, write_atomic
from .errors import DataError

__all__ = [
    "IMAGE_SUFFIXES",
    "image_files",
    "check_shape",
    "load_rgb",
    "read_rgb_uint8",
    "resize_rgb_uint8",
    "write_atomic",
    "save_npy_atomic",
    "save_png_atomic",
    "save_png16_atomic",
    "scale_intrinsics",
]

PathLike = Union[str, "os.PathLike[str]"]

#: The image files a folder reader takes (``infer``, ``poses``, ``--dataset video``).
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".ppm", ".tif", ".tiff", ".webp")


def image_files(folder: PathLike, what: str = "sfmdepth") -> List[Path]:
    """The image files of ``folder`` in natural name order (``sfmdepth.files.natural_key``): the one
    listing of every folder reader. Hidden names (``.x.png``, the ``._0001.png`` resource forks
    macOS writes beside each file on a foreign disk) are not frames and are left out. An entry with
    an image suffix that is not a regular file (a sub-folder named ``x.png``) is skipped with a
    note on stderr.
    """
    folder = Path(folder)
    files, skipped = [], []
    for p in folder.iterdir():
        if p.name.startswith("."):
            continue
        if p.suffix.lower() in IMAGE_SUFFIXES:
            (files if p.is_file() else skipped).append(p)
    if skipped:
        names = ", ".join(p.name for p in sorted(skipped, key=natural_key)[:3])
        print(f"{what}: skipped {len(skipped)} entries of {folder} that are not files ({names})", file=sys.stderr)
    return sorted(files, key=natural_key)


def check_shape(x: np.ndarray, shape: Sequence[Optional[int]], name: str) -> None:
    """The one shape check of this package.

    Args:
        x: array to check.
        shape: expected shape; ``None`` entries match any size.
        name: name of the array in the error message.

    Raises:
        ValueError: when the number of dimensions or a fixed size differs.
    """
    if x.ndim != len(shape) or any(s is not None and s != g for s, g in zip(shape, x.shape)):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name} must have shape {want}, got {tuple(x.shape)}")


def _check_size(height: Optional[int], width: Optional[int]) -> None:
    if (height is None) != (width is None):
        raise ValueError(f"give both height and width or neither, got height={height}, width={width}")
    if height is not None and (int(height) < 1 or int(width) < 1):
        raise ValueError(f"height and width must be positive, got {height}×{width}")


def resize_rgb_uint8(img: np.ndarray, height: int, width: int) -> np.ndarray:
    """Resize a uint8 image with Pillow's (antialiased) bilinear filter.

    Args:
        img: uint8 ``(3, H0, W0)``.
        height: output height H.
        width: output width W.

    Returns:
        uint8 ``(3, H, W)``.
    """
    check_shape(img, (3, None, None), "img")
    if img.shape[1:] == (height, width):
        return img.copy()
    pil = Image.fromarray(np.ascontiguousarray(img.transpose(1, 2, 0)))
    out = np.asarray(pil.resize((width, height), Image.Resampling.BILINEAR))
    return np.ascontiguousarray(out.transpose(2, 0, 1))


#: Pillow modes of high-bit-depth grey images, with the largest value of their range.
_HIGH_BIT_MODES = {"I;16": 65535, "I;16L": 65535, "I;16B": 65535, "I;16N": 65535}


def _to_rgb8(pil: "Image.Image", path: Path) -> "Image.Image":
    """8-bit RGB of any image Pillow decodes, high bit depths scaled (not clipped) to 0..255.

    16-bit grey PNGs (Pillow mode ``I;16*``, or ``I`` when its values fit 16 bits) are scaled by
    255/65535; 32-bit integer or float images have no agreed range and are refused by name.
    """
    mode = pil.mode
    if mode in _HIGH_BIT_MODES or mode == "I":
        values = np.asarray(pil, dtype=np.float64)
        top = _HIGH_BIT_MODES.get(mode, 65535)
        if mode == "I" and (values.min() < 0 or values.max() > 65535):
            raise DataError(
                f"image {path}: 32-bit integer pixels (range {values.min():.0f}..{values.max():.0f}) "
                f"have no agreed 8-bit range; convert it to 8 or 16 bits per channel"
            )
        grey = np.clip(np.round(values * (255.0 / top)), 0, 255).astype(np.uint8)
        return Image.fromarray(grey, mode="L").convert("RGB")
    if mode == "F":
        raise DataError(
            f"image {path}: floating-point pixels (Pillow mode F) have no agreed 8-bit range; "
            f"convert it to 8 or 16 bits per channel"
        )
    return pil.convert("RGB")


def read_rgb_uint8(
    path: PathLike, height: Optional[int] = None, width: Optional[int] = None
) -> Tuple[np.ndarray, Tuple[int, int]]:
    """Decode an image file to uint8 RGB, optionally resized.

    Args:
        path: PNG/JPEG/... file.
        height: output height, or None to keep the file's size (then width must be None too).
        width: output width.

    Returns:
        ``(img, (width0, height0))``: img uint8 ``(3, H, W)`` and the file's own size.

    Raises:
        DataError: the file is missing or cannot be decoded (message names the file).
    """
    _check_size(height, width)
    path = Path(path)
    try:
        with warnings.catch_warnings():
            # Pillow's own bomb guard warns (or raises) at other sizes; the cap below is the one rule.
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(path) as pil:
                check_image_size(pil.size[0], pil.size[1], f"image {path}")  # from the header, before decoding
                pil.load()  # decode now: a truncated file fails here, not later
                size0 = pil.size
                rgb = _to_rgb8(pil, path)
    except FileNotFoundError:
        raise DataError(f"image file not found: {path}") from None
    except Image.DecompressionBombError as exc:
        raise DataError(f"image {path} is beyond sfmdepth's size cap: {exc}") from None
    except (OSError, SyntaxError, ValueError) as exc:
        if isinstance(exc, ValueError) and "size cap" in str(exc):
            raise DataError(str(exc)) from None
        raise DataError(f"cannot decode image {path}: {exc}") from None
    if height is not None and rgb.size != (width, height):
        rgb = rgb.resize((int(width), int(height)), Image.Resampling.BILINEAR)
    img = np.ascontiguousarray(np.asarray(rgb).transpose(2, 0, 1))
    return img, (int(size0[0]), int(size0[1]))


def load_rgb(path: PathLike, height: Optional[int] = None, width: Optional[int] = None) -> np.ndarray:
    """Decode an image to float32 RGB in [0, 1], optionally resized (see module docstring).

    Args:
        path: image file.
        height: output height H (None: the file's size).
        width: output width W.

    Returns:
        float32 ``(3, H, W)`` in [0, 1].

    Raises:
        DataError: missing or undecodable file.
    """
    img, _ = read_rgb_uint8(path, height, width)
    return img.astype(np.float32) / np.float32(255.0)


def save_npy_atomic(path: PathLike, array: np.ndarray) -> Path:
    """`np.save` to exactly `path` (no suffix added), atomically."""
    return write_atomic(path, lambda f: np.save(f, array, allow_pickle=False))


def save_png_atomic(path: PathLike, img: np.ndarray) -> Path:
    """Write a planar uint8 RGB image ``(3, H, W)`` as PNG, atomically."""
    check_shape(img, (3, None, None), "img")
    if img.dtype != np.uint8:
        raise TypeError(f"img must be uint8, got {img.dtype}")
    pil = Image.fromarray(np.ascontiguousarray(img.transpose(1, 2, 0)))
    return write_atomic(path, lambda f: pil.save(f, format="PNG", compress_level=1))


def save_png16_atomic(path: PathLike, values: np.ndarray) -> Path:
    """Write a uint16 map ``(H, W)`` as a 16-bit greyscale PNG (lossless), atomically."""
    check_shape(values, (None, None), "values")
    if values.dtype != np.uint16:
        raise TypeError(f"values must be uint16, got {values.dtype}")
    # Pillow writes a 2-D uint16 array as a 16-bit greyscale PNG ("I;16").
    pil = Image.fromarray(np.ascontiguousarray(values))
    return write_atomic(path, lambda f: pil.save(f, format="PNG"))


def scale_intrinsics(K: np.ndarray, size_from: Tuple[int, int], size_to: Tuple[int, int]) -> np.ndarray:
    """K for a resized image: ``fx, cx (and skew) × W/W0``, ``fy, cy × H/H0`` (docs/design.md conventions).

    Args:
        K: ``(3, 3)`` for images of size `size_from`.
        size_from: ``(W0, H0)``.
        size_to: ``(W, H)``.

    Returns:
        New ``(3, 3)`` matrix (same dtype as K for float input, else float64).
    """
    K = np.array(K, dtype=np.result_type(np.asarray(K).dtype, np.float32), copy=True)
    check_shape(K, (3, 3), "K")
    sx = size_to[0] / size_from[0]
    sy = size_to[1] / size_from[1]
    K[0, :] *= sx
    K[1, :] *= sy
    return K
