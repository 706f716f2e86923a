"""A user's footage as frames: one image file, a folder of images, or a video file.

The one reader behind ``infer``, ``poses`` and ``fit``: names and order of the inputs (a folder's
images in natural name order, ``sfmdepth.data.image_io.image_files``; a video's frames as
``frame_000000`` …), the size cap of ``config.check_image_size`` before anything is decoded, and
the camera's intrinsics from an intrinsics JSON or a KITTI calibration.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path
from typing import Callable, Iterator

import numpy as np
from PIL import Image

from ..config import check_image_size
from .errors import DataError
from .image_io import IMAGE_SUFFIXES, image_files, read_rgb_uint8, scale_intrinsics
from .intrinsics import read_intrinsics_json
from .kitti import intrinsics_from_calib

#: Video files ``infer``, ``poses`` and ``fit`` accept (decoded with imageio-ffmpeg).
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".gif")


def image_inputs(source: Path, every: int = 1, max_frames: int | None = None) -> list[tuple[str, Path]] | None:
    """``(name, file)`` of the kept images of an image file or folder (natural name order,
    ``every`` / ``max_frames`` applied); None for a video. Nothing is decoded.

    Raises:
        FileNotFoundError: no such input.
        ValueError: a folder without images, or an input that is no image, video or folder.
    """

    if source.is_dir():
        files = image_files(source, "sfmdepth")
        if not files:
            raise ValueError(f"folder {source} contains no images ({', '.join(IMAGE_SUFFIXES)})")
        kept = files[::every][:max_frames]
        return [(p.stem, p) for p in kept]
    if source.suffix.lower() in VIDEO_SUFFIXES and source.is_file():
        return None
    if source.suffix.lower() in IMAGE_SUFFIXES and source.is_file():
        return [(source.stem, source)]
    if not source.exists():
        raise FileNotFoundError(f"input {source} not found")
    raise ValueError(
        f"input {source}: not an image ({', '.join(IMAGE_SUFFIXES)}), a video ({', '.join(VIDEO_SUFFIXES)}) or a folder"
    )


def iter_inputs(source: Path, every: int = 1, max_frames: int | None = None) -> Iterator[tuple[str, np.ndarray]]:
    """(name, uint8 (3, H, W)) for an image file, a folder of images or a video file, in order.

    ``every`` keeps every N-th image or frame (the first, the N+1-th, …); ``max_frames`` stops
    after that many kept ones. Images and frames beyond the size cap (``config.MAX_IMAGE_PIXELS``)
    are refused before they are decoded.
    """

    images = image_inputs(source, every, max_frames)
    if images is not None:
        for name, p in images:  # only the kept files are decoded
            yield name, read_rgb_uint8(p)[0]
        return
    import imageio.v3 as iio  # here: only video input needs imageio and its plugins

    n = kept = 0
    try:
        # imopen as a context manager: the reader (and ffmpeg's pipes) is closed even when a
        # frame fails to decode or the caller stops early.
        with iio.imopen(source, "r") as reader:
            for n, frame in enumerate(reader.iter()):
                if max_frames is not None and kept >= max_frames:
                    return
                if n % every:
                    continue
                kept += 1
                frame = np.asarray(frame)
                check_image_size(frame.shape[1], frame.shape[0], f"video {source} (frame {n})")
                if frame.ndim == 2:
                    frame = np.repeat(frame[..., None], 3, axis=2)
                yield f"frame_{n:06d}", np.ascontiguousarray(frame[..., :3].transpose(2, 0, 1).astype(np.uint8))
    except (OSError, RuntimeError) as exc:
        raise ValueError(f"cannot read video {source} (frame {n}): {exc}") from exc
    except ValueError as exc:
        if "size cap" in str(exc):
            raise
        raise ValueError(f"cannot read video {source} (frame {n}): {exc}") from exc


def read_intrinsics(path: Path, camera: int) -> Callable[[tuple[int, int]], np.ndarray]:
    """The pixel K of each frame size from an intrinsics JSON (the typed reader of ``--dataset
    video``) or a KITTI ``calib_cam_to_cam.txt``; the file is read and checked here, once."""

    if not path.is_file():
        raise FileNotFoundError(f"--intrinsics: {path} not found")
    if path.suffix.lower() == ".txt":
        K, calib_size = intrinsics_from_calib(path, cam=camera)
        return lambda size_wh: scale_intrinsics(K, calib_size, size_wh)
    return read_intrinsics_json(path).K_for


def intrinsics_for(path: Path, size_wh: tuple[int, int], camera: int) -> np.ndarray:
    """Pixel K at ``size_wh`` from an intrinsics JSON or a KITTI ``calib_cam_to_cam.txt``."""
    return read_intrinsics(Path(path), camera)(size_wh)


def image_size(path: Path) -> tuple[int, int]:
    """``(W, H)`` from an image file's header (nothing is decoded), within the size cap."""

    try:
        with Image.open(path) as pil:
            size = (int(pil.size[0]), int(pil.size[1]))
    except Image.DecompressionBombError as exc:
        raise DataError(f"image {path} is beyond sfmdepth's size cap: {exc}") from None
    except (OSError, SyntaxError, ValueError) as exc:
        raise DataError(f"cannot decode image {path}: {exc}") from None
    check_image_size(*size, f"image {path}")
    return size


def video_size(path) -> tuple[int, int]:
    """``(W, H)`` of a video file's frames, from ffmpeg's description of its video stream (nothing
    is decoded), within the size cap.

    Raises:
        DataError: no video stream (ffmpeg's last line is quoted), or frames beyond the cap.
    """
    # The ffmpeg binary of imageio-ffmpeg, driven here: imageio's readers leak their pipes
    # (ResourceWarning) on exit or on a bad file.
    import imageio_ffmpeg

    exe = imageio_ffmpeg.get_ffmpeg_exe()
    probe = subprocess.run([exe, "-hide_banner", "-i", str(path)], capture_output=True, text=True)
    match = re.search(r"Stream #\S+.*Video: .*?(\d{2,5})x(\d{2,5})", probe.stderr)
    if match is None:
        tail = probe.stderr.strip().splitlines()[-1:] or ["no video stream"]
        raise DataError(f"cannot decode video {path}: {tail[0]}")
    w0, h0 = int(match[1]), int(match[2])
    check_image_size(w0, h0, f"video {path}")
    return w0, h0
