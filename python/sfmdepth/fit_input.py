"""The input of ``sfmdepth fit``: the frames and intrinsics of a video, a frame folder or a KITTI
drive folder, checked, and the training size that keeps the frames' aspect ratio."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Optional

from .config import SIZE_MULTIPLE
from .data.footage import image_size, video_size
from .data.image_io import image_files
from .data.intrinsics import read_intrinsics_json
from .data.kitti import intrinsics_from_calib


def resolve_input(source: Path, intrinsics: Optional[Path], camera: int) -> tuple[Path, Path]:
    """``(frames, intrinsics file)`` of a fit input: a video file or a frame folder with
    ``--intrinsics``, or a KITTI drive folder (its ``image_0<camera>/data`` and, without
    ``--intrinsics``, the date folder's ``calib_cam_to_cam.txt``).

    Raises:
        FileNotFoundError: the input or the intrinsics do not exist.
        ValueError: no intrinsics for a plain folder or video (named).
    """
    if not source.exists():
        raise FileNotFoundError(f"input {source} not found")
    kitti_frames = source / f"image_{camera:02d}" / "data"
    cameras = [c for c in range(4) if (source / f"image_{c:02d}" / "data").is_dir()] if source.is_dir() else []
    if cameras and camera not in cameras:
        raise FileNotFoundError(
            f"input {source} is a KITTI drive folder without {kitti_frames.relative_to(source)} (camera {camera}); "
            f"it has camera {', '.join(map(str, cameras))}: choose --camera {cameras[0]}"
        )
    if source.is_dir() and kitti_frames.is_dir():
        frames = kitti_frames
        if intrinsics is None:
            intrinsics = source.parent / "calib_cam_to_cam.txt"
            if not intrinsics.is_file():
                raise FileNotFoundError(
                    f"input {source} is a KITTI drive folder, but {intrinsics} (its calibration) is missing; "
                    "give --intrinsics"
                )
    else:
        frames = source
        if intrinsics is None:
            raise ValueError(
                f"input {source}: fitting needs the camera's intrinsics: --intrinsics FILE (a JSON with fx, fy, cx, "
                "cy, or a KITTI calib_cam_to_cam.txt); a made-up focal length would make the geometry wrong"
            )
    if not intrinsics.is_file():
        raise FileNotFoundError(f"--intrinsics: {intrinsics} not found")
    return frames, intrinsics


def intrinsics_json(path: Path, camera: int) -> dict[str, Any]:
    """The intrinsics of ``path`` (JSON or KITTI calibration) as the JSON object that
    ``--dataset video`` reads, checked: a JSON is kept as it is, a calibration becomes
    ``fx fy cx cy`` in pixels of its ``S_rect`` size."""

    if path.suffix.lower() == ".txt":
        K, (width, height) = intrinsics_from_calib(path, cam=camera)
        if K[0, 1] != 0.0:
            raise ValueError(f"--intrinsics {path}: camera {camera} has a skew of {K[0, 1]}, which fit does not model")
        return {"fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2]),
                "width": int(width), "height": int(height)}  # fmt: skip
    read_intrinsics_json(path)  # every check of --dataset video, before anything is written
    return json.loads(path.read_text())


def frame_size(frames: Path) -> tuple[int, int]:
    """``(W, H)`` of the clip's frames: the first image of a folder, or a video's stream."""

    if frames.is_dir():
        files = image_files(frames, "sfmdepth fit")
        if len(files) < 3:
            raise ValueError(f"frame folder {frames} has {len(files)} images; fitting needs at least 3 (one triplet)")
        return image_size(files[0])
    return video_size(frames)


def training_size(frame_wh: tuple[int, int], preset_hw: tuple[int, int]) -> tuple[int, int]:
    """The training ``(H, W)`` for frames of ``frame_wh``: multiples of 32 with about the preset's
    pixel count (at most 10 % more) and the frames' aspect ratio — the score is the aspect error
    plus half the pixel-count change, both as |log| ratios. KITTI's 1242x375 keeps the presets'
    64x224; 16:9 footage trains at 96x160, 4:3 at 96x128 (instead of being squeezed to 3.5:1)."""

    aspect = frame_wh[0] / frame_wh[1]
    pixels = preset_hw[0] * preset_hw[1]
    best: tuple[float, int, int] | None = None
    for h in range(SIZE_MULTIPLE, 8 * SIZE_MULTIPLE + 1, SIZE_MULTIPLE):
        for w in range(SIZE_MULTIPLE, 32 * SIZE_MULTIPLE + 1, SIZE_MULTIPLE):
            if h * w > 1.1 * pixels:
                continue
            score = abs(math.log((w / h) / aspect)) + 0.5 * abs(math.log(h * w / pixels))
            if best is None or score < best[0]:
                best = (score, h, w)
    assert best is not None  # 32x32 always qualifies
    return best[1], best[2]
