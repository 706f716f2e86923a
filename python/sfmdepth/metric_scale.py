"""``--camera-height`` for ``infer`` and ``poses``: the option's check and the metric scales of a
clip (or of each image) from the ground fits of its frames (``geometry.ground``;
docs/design.md "Depth in metres")."""

from __future__ import annotations

import math
import sys
from typing import Any

from .geometry import ground
from .geometry.ground import GroundFit, GroundNotFoundError, clip_scale

#: One clip scale whose frames disagree by more than this (half the interquartile range of the
#: per-frame scales over their median) is named as uncertain (``per="clip"``; a scale per frame is
#: not warned about, each frame carrying its own). Measured on 300-step fits, 3 seeds each
#: (docs/studies.md "Fitting a clip"): drive 0013 3.8-4.9 %, kitti_clips 1.4-2.9 % (the clip
#: scale 6-8 % from the LiDAR's), the stop-and-go world 61-91 % before its planes held the
#: direction of travel (the clip scale 31-54 % off), +/- 31 % since (seed 0; one scale 1.25-1.31x the
#: median-scaled AbsRel, a scale per frame 1.02-1.04x; docs/studies.md "A scale per frame").
UNCERTAIN_SPREAD = 0.10


def metric_scale_doc(
    fits: dict[str, GroundFit], camera_height_m: float, per: str, net_size_hw: tuple[int, int]
) -> tuple[dict[str, float], dict[str, Any], str]:
    """The metric scales of ``--camera-height`` from the frames' ground fits (``infer``, ``poses``).

    Args:
        fits: per frame, in order, the ground fit of the net's depth at its training size.
        camera_height_m: the camera's height above the road, metres.
        per: ``"frame"`` (a clip's frames in order, each its own scale, a frame without ground
            the nearest found frame's), ``"clip"`` (one scale: the median over the frames where
            the ground was found) or ``"image"`` (each image its own; every image must show the
            ground).
        net_size_hw: the size the heights were measured at, for the record.

    Returns:
        ``(factor per frame, the depth_scale.json fields, a one-line note)``.

    Raises:
        GroundNotFoundError: no frame shows the ground (``clip``), or an image does not
            (``image``); the frames and the reasons are named.
    """
    missing = {name: fit.reason for name, fit in fits.items() if not fit.found}

    def named(items: dict[str, str]) -> str:
        shown = "; ".join(f"{name}: {why}" for name, why in list(items.items())[:5])
        return shown + (f"; … ({len(items)} in all)" if len(items) > 5 else "")

    fix = "leave out --camera-height for a result up to scale (or give a known factor: infer --depth-scale)"
    if per == "image" and missing:
        raise GroundNotFoundError(
            f"--camera-height: the ground was not found in {len(missing)} of {len(fits)} images, whose depth "
            f"cannot be put in metres ({named(missing)}); leave those images out, or {fix}"
        )
    heights = {name: (fit.height if fit.found else None) for name, fit in fits.items()}
    try:
        clip = clip_scale(heights, camera_height_m)
    except GroundNotFoundError:
        raise GroundNotFoundError(
            f"--camera-height: the ground was found in none of the {len(fits)} frames ({named(missing)}); the "
            f"depth cannot be put in metres from the camera's height; {fix}"
        ) from None
    doc: dict[str, Any] = {
        "scale": "camera-height",
        "method": (
            "per frame, the road plane of the net's depth (normals within "
            f"{ground.MAX_NORMAL_TILT_DEG:g} deg of up in the lower {100 * ground.GROUND_ROWS_SHARE:g} % of the "
            "image, median plane refitted by IRLS"
            + (
                "; its normal perpendicular to the clip's direction of travel"
                if any(f.travel_in_plane for f in fits.values())
                else ""
            )
            + ") gives the camera height h_f in the net's units and the scale "
            "s_f = camera_height_m / h_f; "
            + {
                "image": "one scale per image",
                "clip": "one scale per clip: the median of s_f",
                "frame": "each frame its own s_f (the net's depth is normalised per frame), a frame without ground "
                "the nearest found frame's",
            }[per]
            + " (docs/design.md 'Depth in metres')"
        ),
        "camera_height_m": camera_height_m,
        "per": per,
        "measured_at": list(net_size_hw),
        "heights": heights,
        "scales": clip.scales,
        "frames_used": clip.frames_used,
        "ground_not_found": missing,
        "ground": {name: fit.to_dict() for name, fit in fits.items()},
        "units": {"heights": "the net's depth units", "scales": "metres per depth unit of the net"},
    }
    if per == "image":
        factors = dict(clip.scales)
        note = f"metres, from the camera's height {camera_height_m:g} m above the road, a scale per image"
    else:
        doc.update(clip_scale=clip.scale, spread=clip.spread, scale_min=clip.scale_min, scale_max=clip.scale_max)
        over = f"+/- {100 * clip.spread:.1f} % over {len(clip.frames_used)} of {len(fits)} frames"
        if per == "frame":
            nearest = ground.nearest_found(fits)
            factors = {name: clip.scales[nearest[name]] for name in fits}  # type: ignore[index]
            doc["scale_from"] = {name: src for name, src in nearest.items() if src != name}
            note = (
                f"metres, from the camera's height {camera_height_m:g} m above the road: a scale per frame, median "
                f"{clip.scale:.6g} ({over})"
            )
        else:
            factors = {name: clip.scale for name in fits}
            note = f"metres, from the camera's height {camera_height_m:g} m above the road: clip scale {clip.scale:.6g} ({over})"
        # One scale for frames that disagree is wrong in some of them. Per frame, each takes its own:
        # the disagreement is mostly the net's per-frame normalisation, which that removes (the
        # synthetic queue: +/- 31 % between frames, metres 2 % off per frame against 7 % and 1.31x
        # the median-scaled AbsRel with one scale; docs/studies.md "A scale per frame").
        if per == "clip" and clip.spread > UNCERTAIN_SPREAD:
            doc["warning"] = (
                f"the frames' road planes disagree by +/- {100 * clip.spread:.0f} % (over {100 * UNCERTAIN_SPREAD:g} "
                "%): the road is hidden or not flat in part of the clip, so these metres may be far off (on a "
                "synthetic queue behind a truck, 30-55 %); check a known distance, or scale from a known speed "
                "(--speed-from)"
            )
            note += f"; uncertain: the frames disagree by +/- {100 * clip.spread:.0f} %"
            print(f"sfmdepth: warning: --camera-height: {doc['warning']}", file=sys.stderr)
    return factors, doc, note


def check_camera_height(camera_height: float, intrinsics: object) -> None:
    """``--camera-height``: a finite number of metres > 0, with the camera's intrinsics (the
    height in the depth's units depends on the focal length)."""
    if isinstance(camera_height, bool) or not (
        isinstance(camera_height, (int, float)) and math.isfinite(camera_height) and camera_height > 0
    ):
        raise ValueError(f"--camera-height must be a finite number of metres > 0, got {camera_height!r}")
    if intrinsics is None:
        raise ValueError(
            "--camera-height needs the camera's intrinsics (--intrinsics: a JSON with fx, fy, cx, cy, or a KITTI "
            "calib_cam_to_cam.txt): the road plane, and so the height, is measured in the back-projected depth"
        )
