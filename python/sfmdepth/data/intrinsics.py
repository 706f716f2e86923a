"""The intrinsics JSON of your own camera (``--dataset video``, ``infer``, ``poses``, ``fit``).

One of::

    {"fx": 721.5, "fy": 721.5, "cx": 609.6, "cy": 172.9}            pixels of the frames
    {"fx": ..., "width": 1242, "height": 375}                        pixels of another size
    {"fx": 0.58, "fy": 1.92, "cx": 0.5, "cy": 0.5, "normalized": true}   fractions of W and H
    [[0.58, 0, 0.5], [0, 1.92, 0.5], [0, 0, 1]]                      a 3×3 matrix: normalised
                                                                     when cx, cy ≤ 1, else pixels

Normalised values are multiplied by the image size (``fx·W``, ``cx·W``, ``fy·H``, ``cy·H``, the
convention of monodepth2-style JSON files). The file is parsed once, with types
(:func:`read_intrinsics_json`): ``fx fy cx cy`` finite numbers > 0 (``true`` is not a number),
``normalized`` a JSON boolean, ``width``/``height`` positive integers given together, a matrix's
bottom row ``[0, 0, 1]``, and no other key; the pixel ``K`` must be finite at the frames' size.

Intrinsics meet the frames in one place, :func:`intrinsics_at` (a JSON's :meth:`Intrinsics.K_for`
and a KITTI calibration alike): intrinsics stated for another size are scaled to the frames only
when both have the same aspect ratio (within :data:`ASPECT_TOLERANCE`), since scaling a 640×480
calibration to 1242×375 frames would stretch it by 2.5 in silence; and the principal point must
lie inside the frame.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional, Tuple

import numpy as np

from .errors import DataError

__all__ = [
    "ASPECT_TOLERANCE",
    "INTRINSICS_KEYS",
    "Intrinsics",
    "intrinsics_at",
    "intrinsics_from_json",
    "read_intrinsics_json",
]


#: Largest relative difference of aspect ratio (W/H) between the size intrinsics are stated for and
#: the frames they are scaled to. 1 %: KITTI's raw frame sizes (1242×375, 1241×376, 1238×374,
#: 1226×370, 1224×370) differ from each other by up to 0.4 %, and a resize rounded to whole pixels
#: (1242×375 → 621×188: 0.3 %) or monodepth2's 640×192 (0.6 %) stays within it; another camera or
#: a crop does not (640×480 intrinsics for 1242×375 frames: a stretch by 2.5).
ASPECT_TOLERANCE = 0.01


def intrinsics_at(
    K: np.ndarray, ref_size: Optional[Tuple[int, int]], frame_size: Tuple[int, int], source: str
) -> np.ndarray:
    """The pixel ``K`` at ``frame_size`` of intrinsics stated at ``ref_size``: the one check of
    intrinsics against the frames they are used with (module docstring).

    Args:
        K: ``(3, 3)`` at ``ref_size`` (at ``frame_size`` when ``ref_size`` is None).
        ref_size: ``(W0, H0)`` the intrinsics refer to; None: the frames' own size.
        frame_size: ``(W, H)`` of the frames.
        source: the file, for messages (``"intrinsics file cam.json"``).

    Returns:
        ``(3, 3)`` float64, row 0 scaled by ``W/W0``, row 1 by ``H/H0`` (docs/design.md "Conventions").

    Raises:
        DataError: aspect ratios that differ by more than :data:`ASPECT_TOLERANCE` (both sizes
            named), a K that is not finite and positive at the frames' size, or a principal point
            outside the frame (its value named).
    """
    width, height = frame_size
    K = np.array(K, dtype=np.float64)
    if ref_size is not None:
        ref_w, ref_h = ref_size
        stretch = (width / height) / (ref_w / ref_h)
        if abs(stretch - 1.0) > ASPECT_TOLERANCE:
            raise DataError(
                f"{source}: the intrinsics are for {ref_w}x{ref_h} pixels (aspect {ref_w / ref_h:.3f}), the frames are "
                f"{width}x{height} (aspect {width / height:.3f}); scaling one to the other would stretch the camera "
                f"by {abs(stretch - 1.0):.1%}. Give the intrinsics of the camera that took these frames (at their size "
                "or normalised)"
            )
        with np.errstate(over="ignore"):
            K[0, :] *= width / ref_w
            K[1, :] *= height / ref_h
    if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise DataError(
            f"{source}: at {width}x{height} pixels K is {K[:2].tolist()}, not finite and positive (the values "
            "overflow once scaled to pixels)"
        )
    cx, cy = K[0, 2], K[1, 2]
    # Pixel centres are at integers: the frame spans [-0.5, W - 0.5] x [-0.5, H - 0.5].
    if not (-0.5 <= cx <= width - 0.5 and -0.5 <= cy <= height - 0.5):
        raise DataError(
            f"{source}: the principal point (cx, cy) = ({cx:.6g}, {cy:.6g}) px lies outside the {width}x{height} "
            f"frame (cx in [-0.5, {width - 0.5}], cy in [-0.5, {height - 0.5}]): these are not the intrinsics of "
            'these frames (another size, or normalised values without "normalized": true?)'
        )
    return K


#: Keys of an intrinsics JSON object; any other key is refused (a typo must not pass silently).
INTRINSICS_KEYS = ("fx", "fy", "cx", "cy", "normalized", "width", "height")


@dataclass(frozen=True)
class Intrinsics:
    """A camera's intrinsics as its JSON file states them, checked once by
    :func:`read_intrinsics_json` (module docstring); :meth:`K_for` gives the pixel ``K`` of a
    frame size.

    Attributes:
        path: the file, for messages.
        fx: focal length along x (pixels of ``size``, or a fraction of W when ``normalized``).
        fy: focal length along y (pixels, or a fraction of H).
        cx: principal point x (pixels, or a fraction of W).
        cy: principal point y (pixels, or a fraction of H).
        skew: ``K[0, 1]`` of a matrix (0 for the object form).
        normalized: values are fractions of the frame's width and height.
        size: ``(W, H)`` in pixels that the values refer to; None = the frames' own size.
    """

    path: Path
    fx: float
    fy: float
    cx: float
    cy: float
    skew: float = 0.0
    normalized: bool = False
    size: Optional[Tuple[int, int]] = None

    def K_for(self, image_size: Tuple[int, int]) -> np.ndarray:
        """Pixel K ``(3, 3)`` float64 for frames of ``image_size`` ``(W, H)``.

        Raises:
            DataError: a frame size that is not positive, values that overflow at that size
                (``fx = 1e308`` normalised times the width), a ``width``/``height`` of another
                aspect ratio than the frames', a principal point outside the frame
                (:func:`intrinsics_at`).
        """
        width, height = image_size
        if not (width >= 1 and height >= 1):
            raise DataError(f"intrinsics file {self.path}: frames of {width}x{height} pixels have no intrinsics")
        K = np.array([[self.fx, self.skew, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])
        if self.normalized:  # fractions of W and H: a "1x1 frame", scaled whatever the aspect
            with np.errstate(over="ignore"):
                K[0, :] *= float(width)
                K[1, :] *= float(height)
        K = intrinsics_at(K, self.size, (width, height), f"intrinsics file {self.path}")
        return K


def _number(path: Path, key: str, value: Any, positive: bool = True) -> float:
    # bool is an int in Python: {"fx": true} must not read as 1.0.
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise DataError(f"intrinsics file {path}: {key} must be a number, got {json.dumps(value)}")
    v = float(value)
    if not math.isfinite(v) or (positive and v <= 0):
        raise DataError(f"intrinsics file {path}: {key} must be a finite number{' > 0' if positive else ''}, got {v}")
    return v


def _side(path: Path, key: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise DataError(f"intrinsics file {path}: {key} must be a positive integer (pixels), got {json.dumps(value)}")
    return value


def read_intrinsics_json(path) -> Intrinsics:
    """Parse and check an intrinsics JSON (module docstring) once, with types.

    Booleans are JSON booleans, numbers finite and positive (a matrix's skew may be any finite
    number), ``width``/``height`` positive integers given together, a matrix 3×3 with the bottom
    row ``[0, 0, 1]`` and ``K[1, 0] = 0``; unknown keys are refused.

    Raises:
        DataError: unreadable, not JSON, or any value of the wrong type or range (the file and
            the key are named).
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise DataError(f"cannot read intrinsics file {path}: {exc}") from None
    except ValueError as exc:
        raise DataError(f"intrinsics file {path} is not valid JSON: {exc}") from None
    if isinstance(data, list):
        if len(data) != 3 or not all(isinstance(row, list) and len(row) == 3 for row in data):
            raise DataError(f"intrinsics file {path}: a matrix must be 3×3 numbers, got {json.dumps(data)[:80]}")
        M = [[_number(path, f"K[{r}][{c}]", data[r][c], positive=False) for c in range(3)] for r in range(3)]
        if M[2] != [0.0, 0.0, 1.0] or M[1][0] != 0.0:
            raise DataError(
                f"intrinsics file {path}: a camera matrix has the bottom row [0, 0, 1] and K[1][0] = 0, got "
                f"bottom row {M[2]} and K[1][0] = {M[1][0]}"
            )
        fx, fy, cx, cy = (
            _number(path, k, v) for k, v in (("fx", M[0][0]), ("fy", M[1][1]), ("cx", M[0][2]), ("cy", M[1][2]))
        )
        return Intrinsics(path, fx, fy, cx, cy, skew=M[0][1], normalized=cx <= 1.0 and cy <= 1.0)
    if not isinstance(data, dict):
        raise DataError(f"intrinsics file {path}: expected an object {{fx, fy, cx, cy}} or a 3×3 list")
    unknown = sorted(set(data) - set(INTRINSICS_KEYS))
    if unknown:
        raise DataError(f"intrinsics file {path}: unknown keys {unknown}; known: {list(INTRINSICS_KEYS)}")
    missing = [k for k in ("fx", "fy", "cx", "cy") if k not in data]
    if missing:
        raise DataError(f"intrinsics file {path} lacks {', '.join(missing)} (needs fx, fy, cx, cy)")
    fx, fy, cx, cy = (_number(path, k, data[k]) for k in ("fx", "fy", "cx", "cy"))
    normalized = data.get("normalized", False)
    if not isinstance(normalized, bool):
        raise DataError(f"intrinsics file {path}: normalized must be true or false, got {json.dumps(normalized)}")
    size = None
    if "width" in data or "height" in data:
        if normalized:
            raise DataError(f"intrinsics file {path}: width/height make no sense with normalized values")
        if "width" not in data or "height" not in data:
            raise DataError(f"intrinsics file {path}: give both width and height (pixels) or neither")
        size = (_side(path, "width", data["width"]), _side(path, "height", data["height"]))
    return Intrinsics(path, fx, fy, cx, cy, normalized=normalized, size=size)


def intrinsics_from_json(path, image_size: Tuple[int, int]) -> np.ndarray:
    """Pixel K ``(3, 3)`` float64 for frames of `image_size` ``(W, H)`` from an intrinsics JSON
    (:func:`read_intrinsics_json`, then :meth:`Intrinsics.K_for`).

    Raises:
        DataError: unreadable file, values of the wrong type or range (the file is named).
    """
    return read_intrinsics_json(path).K_for(image_size)
