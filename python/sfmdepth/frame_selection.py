"""Which frames of a clip can teach depth: ``sfmdepth fit``'s frame selection.

Depth from video comes from parallax, and a camera that stands still has none: every depth
explains a pair of identical frames equally well, so the photometric loss of such a triplet is
noise for the depth net and pulls the pose net towards zero translation. A car waiting at a light
or in a queue gives exactly such frames, often for most of a clip (SfMLearner drops them from its
training set for the same reason).

The measure is cheap and needs no network: the **median absolute grey-level difference** between
two frames at the training size (grey = mean of R, G, B, 0–255). The median ignores what moves
across less than half the image (a car pulling away in front of a waiting camera), and at the
training size the sensor's noise is averaged away. Measured (64×224): a driving camera changes
4.7–11.7 grey levels from one frame to the next on the two real KITTI clips (drive 0013, 72
frames; kitti_clips' residential street, 31 frames), the synthetic world 15–21; a standing camera
0.7–1.3 (the synthetic stop-and-go world: only the traffic ahead moves).

The selection is greedy, as keyframes are chosen in visual odometry: frame 0 is used; each later
frame is used when its difference to the **last used** frame reaches the clip's threshold: half
the clip's typical change between neighbouring frames (:data:`RELATIVE_MOTION`, the median over
the frames that move) and at least :data:`MIN_MOTION_GREY`. A camera that moves at a steady pace
uses every frame (the training set is then exactly the one of the plain clip); one that slows
down is used at a longer stride (the baseline of half its cruising motion); a standing one not at
all until it moves again. Training triplets are consecutive used frames; depth is still written
for every frame, from the fitted net.

Limits: a pure rotation (panning on the spot) changes the image without parallax and counts as
motion; a scene whose lower half is textureless changes little even when the camera moves (it is
then used at a longer stride, not dropped, unless the whole clip is like that).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Sequence

import numpy as np

#: The difference (grey levels, median over pixels, at the training size) from the last used frame
#: that makes a frame usable, at the least. Between a standing camera (≤ 1.3 measured) and the
#: slowest driving frame of the real clips (4.7), at 2.3× the first and 0.64× the second.
MIN_MOTION_GREY = 3.0
#: And at least this share of the clip's typical motion (the median difference between
#: neighbouring frames, over the frames that move at all): a camera that slows down is used at
#: the baseline of half its cruising motion, not at every frame. The real clips' slowest frames
#: are at 0.62× (kitti_clips) and 0.77× (drive 0013) of their clip's median, so both keep every
#: frame; the synthetic stop-and-go world's braking frames are used at a longer stride
#: (docs/studies.md "Fitting a clip": slow frames with their short baselines were what made
#: its depth worse than a constant).
RELATIVE_MOTION = 0.5
#: Fewer usable frames than this is a refusal: a triplet needs 3, and 5 give 3 targets.
MIN_USABLE_FRAMES = 5


def grey_levels(frame_uint8: np.ndarray) -> np.ndarray:
    """``(H, W)`` float32 grey (the mean of the channels) of a ``(3, H, W)`` uint8 frame."""
    if frame_uint8.ndim != 3 or frame_uint8.shape[0] != 3:
        raise ValueError(f"a frame must be (3, H, W), got shape {frame_uint8.shape}")
    return frame_uint8.astype(np.float32).mean(axis=0)


def frame_motion(grey_a: np.ndarray, grey_b: np.ndarray) -> float:
    """The median over pixels of ``|a − b|`` in grey levels (module docstring)."""
    if grey_a.shape != grey_b.shape:
        raise ValueError(f"frames of two sizes: {grey_a.shape} and {grey_b.shape}")
    return float(np.median(np.abs(grey_a - grey_b)))


@dataclasses.dataclass
class FrameSelection:
    """The outcome of :func:`select_frames`.

    Attributes:
        motion_prev: per frame, the difference to the frame before (None for frame 0).
        motion_used: per frame, the difference to the last used frame before it (None for frame 0).
        used: per frame, whether it is a training frame (a target or a source).
        threshold: the threshold it was made with (grey levels).
    """

    motion_prev: list[float | None]
    motion_used: list[float | None]
    used: list[bool]
    threshold: float

    @property
    def used_frames(self) -> list[int]:
        return [i for i, u in enumerate(self.used) if u]

    def unused_ranges(self) -> list[tuple[int, int]]:
        """Inclusive ``(first, last)`` runs of frames that are not used."""
        runs: list[tuple[int, int]] = []
        for i, u in enumerate(self.used):
            if u:
                continue
            if runs and runs[-1][1] == i - 1:
                runs[-1] = (runs[-1][0], i)
            else:
                runs.append((i, i))
        return runs

    def record(self) -> dict[str, Any]:
        """For ``fit.json``: the method, the threshold and, per frame, the measures and the flag."""
        return {
            "method": "median |grey difference| to the last used frame at the training size (grey levels); used "
            "when it reaches the threshold",
            "threshold_grey": self.threshold,
            "frames_used": len(self.used_frames),
            "frames": len(self.used),
            "unused_ranges": [list(r) for r in self.unused_ranges()],
            "per_frame": [
                {
                    "frame": i,
                    "motion_prev": None if p is None else round(p, 3),
                    "motion_used": None if m is None else round(m, 3),
                    "used": u,
                }
                for i, (p, m, u) in enumerate(zip(self.motion_prev, self.motion_used, self.used))
            ],
        }

    @classmethod
    def from_record(cls, doc: dict[str, Any]) -> "FrameSelection":
        """The inverse of :meth:`record` (a resumed fit trains on the frames it chose)."""
        rows = doc["per_frame"]
        return cls(
            motion_prev=[r["motion_prev"] for r in rows],
            motion_used=[r["motion_used"] for r in rows],
            used=[bool(r["used"]) for r in rows],
            threshold=float(doc["threshold_grey"]),
        )


def clip_threshold(motion_prev: Sequence[float | None]) -> float:
    """The default threshold of a clip: ``max(MIN_MOTION_GREY, RELATIVE_MOTION × median)`` of the
    differences between neighbouring frames that reach :data:`MIN_MOTION_GREY` (the moving part)."""
    moving = [m for m in motion_prev if m is not None and m >= MIN_MOTION_GREY]
    return max(MIN_MOTION_GREY, RELATIVE_MOTION * float(np.median(moving))) if moving else MIN_MOTION_GREY


def select_frames(frames_uint8: Sequence[np.ndarray], threshold: float | None = None) -> FrameSelection:
    """The greedy selection of the module docstring over ``(3, H, W)`` uint8 frames (in order).

    ``threshold`` None: the clip's own (:func:`clip_threshold`); a number fixes it (0 uses every
    frame; the measures are still recorded).
    """
    if threshold is not None and not threshold >= 0:
        raise ValueError(f"the motion threshold must be >= 0 grey levels, got {threshold}")
    if len(frames_uint8) == 0:
        raise ValueError("no frames to select from")
    grey = [grey_levels(f) for f in frames_uint8]
    motion_prev: list[float | None] = [None] + [frame_motion(grey[j - 1], grey[j]) for j in range(1, len(grey))]
    if threshold is None:
        threshold = clip_threshold(motion_prev)
    motion_used: list[float | None] = [None]
    used = [True]
    last = 0
    for j in range(1, len(grey)):
        m = motion_prev[j] if last == j - 1 else frame_motion(grey[last], grey[j])
        motion_used.append(m)
        take = m >= threshold
        used.append(take)
        if take:
            last = j
    return FrameSelection(motion_prev, motion_used, used, float(threshold))


def describe_unused(selection: FrameSelection, names: Sequence[str] | None = None) -> list[str]:
    """One line per run of unused frames, for the command's output."""
    lines = []
    for a, b in selection.unused_ranges():
        what = f"frame {a}" if a == b else f"frames {a}–{b}"
        if names is not None:
            what += f" ({names[a]}" + (f" … {names[b]})" if b > a else ")")
        lines.append(
            f"{what}: the camera barely moves (< {selection.threshold:g} grey levels from the last used frame); "
            "not trained on, their depth comes from the net fitted to the other frames"
        )
    return lines
