"""A user's footage as frames: one image file, a folder of images, or a video file.

The one reader behind ``infer``, ``poses`` and ``fit``: names and order of the inputs (a folder's
images in natural name order, ``sfmdepth.data.image_io.image_files``; a video's frames as
``frame_000000`` …), the size cap of ``config.check_image_size`` before anything is decoded, and
the camera's intrinsics from an intrinsics JSON or a KITTI calibration.

A video is decoded frame by frame as it is stored (:func:`video_frames`): never resampled to its
nominal frame rate, which would duplicate and drop frames of a variable-frame-rate video (a phone
recording, a GIF); ``frame_<n>`` is the n-th decoded frame.
"""

from __future__ import annotations

import re
import subprocess
import tempfile
from pathlib import Path
from typing import Callable, Iterator

import numpy as np
from PIL import Image

from ..config import check_image_size
from .errors import DataError
from .image_io import IMAGE_SUFFIXES, image_files, read_rgb_uint8
from .intrinsics import intrinsics_at, read_intrinsics_json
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
    kept = 0
    # A generator closed early (max_frames, the caller stopping) stops ffmpeg (video_frames' finally).
    for n, frame in enumerate(video_frames(source)):
        if max_frames is not None and kept >= max_frames:
            return
        if n % every:
            continue
        kept += 1
        yield f"frame_{n:06d}", np.ascontiguousarray(frame.transpose(2, 0, 1))


#: Why a file without a video stream has no frames, for the refusal.
NO_VIDEO_STREAM = "no frames to read (a header only, e.g. a recording stopped before its first frame, or sound only)"

#: ffmpeg's option that passes every decoded frame through with its own timestamp (ffmpeg ≥ 5.1;
#: ``-vsync``, its older name, is gone from ffmpeg 8): no frame duplicated to fill a gap of a
#: variable-frame-rate video, none dropped.
PASSTHROUGH = ("-fps_mode", "passthrough")
_OLD_PASSTHROUGH = ("-vsync", "passthrough")


def _read_exact(stream, n: int) -> bytes:
    chunks, got = [], 0
    while got < n:
        b = stream.read(n - got)
        if not b:
            break
        chunks.append(b)
        got += len(b)
    return b"".join(chunks)


def _ppm_header(stream) -> tuple[int, int] | None:
    """``(W, H)`` of the next PPM frame (``P6 <W> <H> 255`` and one whitespace byte), None at the end."""
    fields: list[bytes] = []
    token = b""
    while len(fields) < 4:
        c = stream.read(1)
        if not c:
            if fields or token:
                raise ValueError("truncated frame header")
            return None
        if c.isspace():
            if token:
                fields.append(token)
                token = b""
        else:
            token += c
    if fields[0] != b"P6" or fields[3] != b"255" or not (fields[1].isdigit() and fields[2].isdigit()):
        raise ValueError(f"unexpected frame header {b' '.join(fields)!r}")
    return int(fields[1]), int(fields[2])


def video_frames(path: Path, passthrough: tuple[str, str] = PASSTHROUGH) -> Iterator[np.ndarray]:
    """Every frame of the first video stream of ``path``, in order, as stored: ``(H, W, 3)`` uint8.

    ffmpeg decodes with :data:`PASSTHROUGH` (no resampling to the nominal rate) into PPM frames,
    each with its own size header: the size is that of the frames ffmpeg hands over (after a
    rotation it applies), checked against the size cap before the pixels are read.

    Raises:
        ValueError: ffmpeg fails (its last message quoted, with the frame reached), a frame is
            truncated or beyond the size cap, or the video has no frames.
        DataError: the file has no video stream (a header only, sound only).
    """
    import imageio_ffmpeg  # only video input needs it

    cmd = [imageio_ffmpeg.get_ffmpeg_exe(), "-nostdin", "-v", "error", "-i", str(path), "-map", "0:v:0"]
    cmd += [*passthrough, "-f", "image2pipe", "-c:v", "ppm", "-pix_fmt", "rgb24", "-"]
    n = 0
    # ffmpeg's messages go to a file, not a pipe: a full stderr pipe would block it mid-stream.
    with tempfile.TemporaryFile() as err_file:
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=err_file)
        try:
            with proc.stdout:
                while True:
                    try:
                        size = _ppm_header(proc.stdout)
                    except ValueError as exc:
                        raise ValueError(f"cannot read video {path} (frame {n}): {exc}") from None
                    if size is None:
                        break
                    w, h = size
                    check_image_size(w, h, f"video {path} (frame {n})")
                    raw = _read_exact(proc.stdout, w * h * 3)
                    if len(raw) < w * h * 3:
                        raise ValueError(f"cannot read video {path} (frame {n}): truncated frame")
                    yield np.frombuffer(raw, np.uint8).reshape(h, w, 3)
                    n += 1
            proc.wait()
        finally:
            if proc.poll() is None:  # the caller stopped early, or an error above
                proc.kill()
                proc.wait()
        if proc.returncode != 0:
            err_file.seek(0)
            lines = err_file.read().decode(errors="replace").strip().splitlines()
            if n == 0 and passthrough == PASSTHROUGH and any("fps_mode" in line for line in lines):
                yield from video_frames(path, _OLD_PASSTHROUGH)  # an ffmpeg older than 5.1
                return
            if n == 0 and any("matches no streams" in line for line in lines):  # "-map 0:v:0" found none
                raise DataError(f"video {path} has no video stream: {NO_VIDEO_STREAM}")
            raise ValueError(f"cannot read video {path} (frame {n}): {lines[-1] if lines else 'ffmpeg failed'}")
    if n == 0:
        raise ValueError(f"video {path} has no frames")


def read_intrinsics(path: Path, camera: int) -> Callable[[tuple[int, int]], np.ndarray]:
    """The pixel K of each frame size from an intrinsics JSON (the typed reader of ``--dataset
    video``) or a KITTI ``calib_cam_to_cam.txt``; the file is read and checked here, once."""

    if not path.is_file():
        raise FileNotFoundError(f"--intrinsics: {path} not found")
    if path.suffix.lower() == ".txt":
        K, calib_size = intrinsics_from_calib(path, cam=camera)
        return lambda size_wh: intrinsics_at(K, calib_size, size_wh, f"calibration file {path}")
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
    """``(W, H)`` of a video file's frames as ffmpeg decodes them (a display rotation of a quarter
    turn swaps the sides), from ffmpeg's description of its video stream (nothing is decoded),
    within the size cap.

    Raises:
        DataError: no video stream (a header only: named as such; a file ffmpeg cannot read: its
            message is quoted), or frames beyond the cap.
    """
    # The ffmpeg binary of imageio-ffmpeg, driven here: imageio's readers leak their pipes
    # (ResourceWarning) on exit or on a bad file.
    import imageio_ffmpeg

    exe = imageio_ffmpeg.get_ffmpeg_exe()
    probe = subprocess.run([exe, "-hide_banner", "-i", str(path)], capture_output=True, text=True)
    match = re.search(r"Stream #\S+.*Video: .*?(\d{2,5})x(\d{2,5})", probe.stderr)
    if match is None:
        # ffmpeg run without an output always ends with "At least one output file must be
        # specified": that line says nothing about the file.
        lines = [line for line in probe.stderr.strip().splitlines() if "output file must be specified" not in line]
        if any(line.startswith("Input #") for line in lines):
            raise DataError(f"video {path} has no video stream: {NO_VIDEO_STREAM}")
        raise DataError(f"cannot decode video {path}: {lines[-1] if lines else 'no video stream'}")
    w0, h0 = int(match[1]), int(match[2])
    # ffmpeg turns the frames of a stream with a display rotation (a phone held upright) when it
    # decodes them: a quarter turn swaps the sides of what the decoders receive.
    stream = probe.stderr[match.end() :].split("Stream #", 1)[0]
    turn = re.search(r"rotation of (-?[\d.]+) degrees", stream)
    if turn is not None and round(float(turn[1])) % 180 == 90:
        w0, h0 = h0, w0
    check_image_size(w0, h0, f"video {path}")
    return w0, h0
