"""Camera height above the road from a depth map, and the metric scale it gives (docs/design.md
"Depth in metres").

Self-supervised depth is up to scale. A camera mounted at a known height ``H`` (KITTI's colour
cameras: 1.65 m) that sees the road fixes it: the road is a plane in the depth's own point cloud,
its distance from the camera centre is the camera height in the depth's units, ``h``, and the
frame's scale is ``s = H / h`` (metres per depth unit).

The ground finder (:func:`camera_height`), in the camera frame (x right, y down, z forward, so
"up" is ``−y``):

1. subsample the depth to at most :data:`WORK_ROWS_PX` rows (every k-th pixel, K scaled to match:
   no interpolation mixes depths across edges) and back-project it, ``X = d · K⁻¹ (u, v, 1)ᵀ``
   (warpcore's ``points_from_depth``);
2. a normal per pixel from the central differences at :data:`NORMAL_STRIDE_PX` working pixels,
   ``n = (X[v+s, u] − X[v−s, u]) × (X[v, u+s] − X[v, u−s])``, normalised (it points towards the
   camera for every visible surface: up for the road);
3. ground candidates: the pixels of the lower :data:`GROUND_ROWS_SHARE` of the image whose normal
   is within :data:`MAX_NORMAL_TILT_DEG` of up;
4. the plane: a first normal ``n_0`` = the component-wise median of the candidates' normals,
   normalised, and ``h_0 = median(−n_0 · X)``; then the plane refitted to the candidates' points
   by iteratively reweighted least squares (:data:`REFIT_ITERATIONS`, Cauchy weights) on
   ``p · X = −1`` with ``p = n / h``, whose residual ``p · X + 1`` is the relative depth error of
   a road point, so near and far points count alike; ``n_g = p / |p|`` and, as a median again,
   ``h = median(−n_g · X)`` over the candidates.

   The refit takes the normal from the road's whole extent (5–40 m) instead of from local
   differences a few pixels long: with 5 % independent pixel noise on the synthetic road's depth
   (9 frames at 64×208) the median plane was 8 cm low on average (11 cm at worst), the refitted
   one within 1 cm; on KITTI's LiDAR depth (drive 0013, 9 frames, holes filled with the nearest
   scan point, whose flat bands tilt the local normals) the median plane gave 1.31–1.43 m for the
   1.65 m camera, the refitted one 1.57–1.71 m.

5. with the clip's **direction of travel** ``t`` (:func:`travel_direction`, from the pose net's
   trajectory; ``fit`` gives it), the normal is then made perpendicular to it,
   ``n ← (n − (n·t) t) / |…|``, before the height's median: a car drives on its road, so the
   direction it moves in lies in the road plane. The pitch of a plane fitted to a net's depth is
   what its height is most sensitive to (0.3° moves it by 4.5 % at 15 m), and a net's road is
   not flat: on the synthetic stop-and-go world the fitted normals pitch 4.6° from the travel's
   perpendicular, and the clip scale is 57 % off without the constraint, 4 % with it
   (docs/studies.md "The road plane holds the direction of travel").

The fit is "found" only with enough ground (:data:`MIN_GROUND_SHARE` of the lower image's valid
pixels and :data:`MIN_GROUND_PIXELS`), a plane below the camera (``h > 0``) and a normal within
:data:`MAX_PLANE_TILT_DEG` of up; otherwise :class:`GroundFit` says why.

Everything scales with the depth: depth × c gives ``h`` × c and the same normal and pixels (the
thresholds are angles and shares, never lengths), so the finder works on depth up to scale.

:func:`clip_scale` turns the heights of a clip's frames into one scale, the median of the frames'
``H / h`` over the frames where the ground was found, with its spread.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping, Optional

import numpy as np
import warpcore

from ..data.image_io import check_shape

#: Ground candidates come from the lower share of the image rows. The horizon of a level road
#: camera is near the image centre (KITTI: row 173 of 375; the synthetic rig the same); 45 % keeps
#: the rows well below it, where the road fills most of the width, and leaves out the facades and
#: the car bonnets' tops near the horizon.
GROUND_ROWS_SHARE = 0.45
#: Largest angle (degrees) between a pixel's normal and the camera's up axis for a ground candidate.
#: A road camera's pitch and roll are a few degrees at most (KITTI's rectified cameras: < 1°), and
#: the road's own camber and grade a few more; 11° (cos = 0.98) takes them and refuses walls
#: (90°), kerbs and car bodies, whose normals are far from vertical.
MAX_NORMAL_TILT_DEG = 11.0
#: The depth is subsampled by an integer step to at most this many rows before the normals are
#: taken (a net's depth at its training size, 64–192 rows, is used as it is). Finer rows add
#: nothing to a median over thousands of pixels and cost time on full-size frames.
WORK_ROWS_PX = 128
#: Half-baseline of the normals' central differences, in working pixels. One pixel makes the
#: normals of a predicted (noisy, bilinearly upsampled) depth ragged; a few pixels average the
#: noise while staying on one surface for all but the edges. 2 px at 64–128 rows is 1.5–3 % of
#: the image height.
NORMAL_STRIDE_PX = 2
#: Found only if at least this share of the lower image's valid pixels is ground: a frame whose
#: road is hidden (a wall, a truck right ahead) has a few stray near-horizontal pixels (car roofs,
#: steps), whose median would be some other plane. On road frames the share is 30–70 %.
MIN_GROUND_SHARE = 0.05
#: And at least this many ground pixels, so the medians are over enough points on tiny maps.
MIN_GROUND_PIXELS = 50
#: Found only if the fitted plane's normal is within this angle (degrees) of up. The median of
#: normals inside the 11° cone is inside it too on a plane; the check refuses the medians of
#: mixed candidates (two slopes, a ramp and a kerb) that land at the cone's edge.
MAX_PLANE_TILT_DEG = 10.0
#: Reweighting rounds of the plane refit; the weights settle in 3–4 on road frames.
REFIT_ITERATIONS = 5
#: Scale of the Cauchy weight ``1 / (1 + (r / (c · σ))²)``, σ = 1.4826 · MAD of the residuals: the
#: usual 95 %-efficiency constant (2.385) for Gaussian residuals.
CAUCHY_C = 2.385

#: :func:`travel_direction` leaves out frames that move less than this share of the clip's median
#: displacement (a standing camera's direction is noise) ...
TRAVEL_MIN_MOTION_SHARE = 0.3
#: ... and needs at least this many frames that move.
TRAVEL_MIN_FRAMES = 3
#: The frames' directions must agree: the median angle between a frame's direction and the clip's
#: at most this (degrees). A camera on a car sees it move along the car's heading, through curves
#: too (the pose net's directions of 300-step fits spread by 0.2-0.4° on drive 0013, kitti_clips and
#: the synthetic stop-and-go world); a camera carried around, or a 3-step net's, spreads by more.
TRAVEL_MAX_SPREAD_DEG = 10.0

#: :func:`bound_by_ground` reports the share of pixels more than this factor beyond the road plane:
#: a net's road pixels scatter a few per cent around the plane fitted to them (half of them beyond
#: it), a car or hedge put far is beyond it by tens of per cent or more.
FAR_BEYOND_PLANE = 1.1

_UP_CAM = np.array([0.0, -1.0, 0.0])  # the camera's up axis in its own frame (y points down)


class GroundNotFoundError(ValueError):
    """No frame (or not the frame asked for) shows enough ground to fix the scale; the message
    names the frames and why."""


@dataclass(frozen=True)
class GroundFit:
    """The road plane of one depth map (:func:`camera_height`).

    Attributes:
        found: whether the ground was found (the checks of the module docs).
        reason: why not, ``""`` when found.
        height: camera height above the plane, in the depth's units (metres if the depth is);
            NaN when no candidate was found.
        normal_cam: ``(3,)`` unit normal of the plane in the camera frame, pointing up (towards
            the camera); NaN when no candidate was found.
        tilt_deg: angle between ``normal_cam`` and the camera's up axis ``−y``, degrees.
        ground_pixels: ground candidates, in working pixels.
        lower_pixels: working pixels of the lower image with a normal (valid depth around them).
        ground_share: ``ground_pixels / lower_pixels`` (0 when there are none).
        step_px: the subsampling step from the input to the working resolution.
        travel_in_plane: whether the normal was made perpendicular to a direction of travel
            (module docs, step 5).
    """

    found: bool
    reason: str
    height: float
    normal_cam: np.ndarray = field(repr=False)
    tilt_deg: float
    ground_pixels: int
    lower_pixels: int
    ground_share: float
    step_px: int
    travel_in_plane: bool = False

    def to_dict(self) -> dict:
        """JSON-ready fields (``height`` etc. None where NaN)."""

        def num(x: float) -> Optional[float]:
            return None if not math.isfinite(x) else float(x)

        return {
            "found": self.found,
            "reason": self.reason,
            "height": num(self.height),
            "normal_cam": [num(v) for v in self.normal_cam],
            "tilt_deg": num(self.tilt_deg),
            "ground_pixels": self.ground_pixels,
            "lower_pixels": self.lower_pixels,
            "ground_share": self.ground_share,
            "travel_in_plane": self.travel_in_plane,
        }


def _check_depth_and_K(depth: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    depth = np.asarray(depth)
    check_shape(depth, (None, None), "depth")
    if not np.issubdtype(depth.dtype, np.floating):
        raise ValueError(f"depth must be a floating-point map, got dtype {depth.dtype}")
    if min(depth.shape) < 2 * NORMAL_STRIDE_PX + 1:
        raise ValueError(f"depth is {depth.shape[1]}x{depth.shape[0]}: too small for normals (at least 5x5)")
    bad = ~np.isfinite(depth)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise ValueError(f"depth has {int(bad.sum())} non-finite values (first at row {r}, column {c}: {depth[r, c]})")
    if (depth < 0).any():
        r, c = np.argwhere(depth < 0)[0]
        raise ValueError(f"depth has negative values (first at row {r}, column {c}: {depth[r, c]}); 0 = no depth")
    return depth, _check_K(K)


def _check_K(K: np.ndarray) -> np.ndarray:
    K = np.asarray(K)
    check_shape(K, (3, 3), "K")
    if not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0 or tuple(K[2]) != (0.0, 0.0, 1.0):
        raise ValueError(f"K must be a pixel intrinsic matrix (fx, fy > 0, last row 0 0 1), got {K.tolist()}")
    return K


def camera_height(
    depth: np.ndarray,
    K: np.ndarray,
    *,
    rows_share: float = GROUND_ROWS_SHARE,
    max_normal_tilt_deg: float = MAX_NORMAL_TILT_DEG,
    stride_px: int = NORMAL_STRIDE_PX,
    travel_cam: Optional[np.ndarray] = None,
) -> GroundFit:
    """The camera's height above the road plane seen in ``depth`` (module docs), in its units.

    Args:
        depth: ``(H, W)`` float camera depth ``z`` (any positive unit; 0 = no depth, e.g. sky).
        K: ``(3, 3)`` pixel intrinsics at the depth map's resolution.
        rows_share: share of the image rows, from the bottom, that may hold ground.
        max_normal_tilt_deg: largest angle of a ground pixel's normal from up.
        stride_px: half-baseline of the normals' differences, working pixels.
        travel_cam: ``(3,)`` unit direction of travel in the camera frame (:func:`travel_direction`),
            or None: the plane's normal is made perpendicular to it (module docs, step 5).

    Returns:
        The fit; ``found`` False (with ``reason``) when the frame shows too little ground.

    Raises:
        ValueError: wrong shapes, a non-finite or negative depth, a K that is no intrinsic
            matrix, or options out of range (each named).
    """
    depth, K = _check_depth_and_K(depth, K)
    if not 0 < rows_share <= 1:
        raise ValueError(f"rows_share must be in (0, 1], got {rows_share}")
    if not 0 < max_normal_tilt_deg < 90:
        raise ValueError(f"max_normal_tilt_deg must be in (0, 90), got {max_normal_tilt_deg}")
    if int(stride_px) != stride_px or stride_px < 1:
        raise ValueError(f"stride_px must be an integer >= 1, got {stride_px}")
    if travel_cam is not None:
        travel_cam = np.asarray(travel_cam, dtype=np.float64)
        if travel_cam.shape != (3,) or not np.isfinite(travel_cam).all() or abs(np.linalg.norm(travel_cam) - 1) > 1e-6:
            raise ValueError(f"travel_cam must be a unit 3-vector, got {travel_cam.tolist()}")
    s = int(stride_px)
    # Every step-th pixel: pixel (i, j) of the working map is pixel (step·i, step·j) of the input,
    # so u = step·u' and K' = diag(1/step, 1/step, 1) · K exactly.
    step = max(1, math.ceil(depth.shape[0] / WORK_ROWS_PX))
    d = np.ascontiguousarray(depth[::step, ::step], dtype=np.float32)
    K_work = np.array(K, dtype=np.float64)
    K_work[:2] /= step
    h, w = d.shape
    if min(h, w) < 2 * s + 1:
        raise ValueError(f"depth is {depth.shape[1]}x{depth.shape[0]}: too small for normals at stride {s}")
    X = warpcore.points_from_depth(d, K_work.astype(np.float32)).astype(np.float64)  # (3, h, w)
    valid = d > 0
    # Central differences on the interior [s, h−s) × [s, w−s); a normal needs all four neighbours.
    dv = X[:, 2 * s :, s:-s] - X[:, : -2 * s, s:-s]
    du = X[:, s:-s, 2 * s :] - X[:, s:-s, : -2 * s]
    n = np.cross(dv, du, axis=0)  # (3, h−2s, w−2s): towards the camera for a visible surface
    norm = np.linalg.norm(n, axis=0)
    ok = (
        valid[s:-s, s:-s]
        & valid[2 * s :, s:-s]
        & valid[: -2 * s, s:-s]
        & valid[s:-s, 2 * s :]
        & valid[s:-s, : -2 * s]
        & (norm > 0)
    )
    n = n / np.where(norm > 0, norm, 1.0)
    rows = np.arange(s, h - s)[:, None]
    lower = ok & (rows >= (1.0 - rows_share) * h)
    up = -n[1]  # cos of the angle to up (−y)
    ground = lower & (up >= math.cos(math.radians(max_normal_tilt_deg)))
    n_lower, n_ground = int(lower.sum()), int(ground.sum())
    share = n_ground / n_lower if n_lower else 0.0
    nan3 = np.full(3, np.nan)
    if n_ground == 0:
        reason = "no ground pixels" if n_lower else "no valid depth in the lower image"
        return GroundFit(False, reason, math.nan, nan3, math.nan, 0, n_lower, 0.0, step)
    pts = X[:, s:-s, s:-s][:, ground]  # (3, N)
    normal = np.median(n[:, ground], axis=1)
    normal /= np.linalg.norm(normal)
    normal = _refit_normal(pts, normal, float(np.median(-(normal @ pts))))
    in_plane = travel_cam is not None
    if in_plane:
        normal = perpendicular_to(normal, travel_cam)  # type: ignore[arg-type]
    height = float(np.median(-(normal @ pts)))
    tilt = _angle_deg(normal, _UP_CAM)
    reason = ""
    if n_ground < MIN_GROUND_PIXELS or share < MIN_GROUND_SHARE:
        reason = (
            f"too little ground: {n_ground} of {n_lower} pixels of the lower image ({100 * share:.1f} %; "
            f"at least {100 * MIN_GROUND_SHARE:g} % and {MIN_GROUND_PIXELS} needed)"
        )
    elif tilt > MAX_PLANE_TILT_DEG:
        reason = f"the plane's normal is {tilt:.1f}° from vertical (at most {MAX_PLANE_TILT_DEG:g}°)"
    elif not height > 0:
        reason = f"the plane is not below the camera (height {height:.3g})"
    return GroundFit(not reason, reason, height, normal, tilt, n_ground, n_lower, share, step, in_plane)


def perpendicular_to(normal: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """The unit vector nearest to ``normal`` that is perpendicular to the unit ``direction``:
    ``(n − (n·t) t) / |n − (n·t) t|`` (``normal`` itself if it is parallel to ``direction``)."""
    m = normal - float(normal @ direction) * direction
    norm = float(np.linalg.norm(m))
    return m / norm if norm > 1e-9 else normal


@dataclass(frozen=True)
class Travel:
    """A clip's direction of travel in the camera frame (:func:`travel_direction`).

    Attributes:
        direction_cam: ``(3,)`` unit vector, or None when it is not used (``reason``).
        reason: why not, ``""`` when used.
        frames_moving: frames whose displacement counted.
        spread_deg: the median angle between those frames' directions and ``direction_cam``.
        from_horizontal_deg: the angle between ``direction_cam`` and the camera's horizontal
            plane (``x``–``z``).
    """

    direction_cam: Optional[np.ndarray]
    reason: str
    frames_moving: int
    spread_deg: float
    from_horizontal_deg: float

    def to_dict(self) -> dict:
        return {
            "direction_cam": None if self.direction_cam is None else [float(v) for v in self.direction_cam],
            "used": self.direction_cam is not None,
            "reason": self.reason,
            "frames_moving": self.frames_moving,
            "spread_deg": None if not math.isfinite(self.spread_deg) else self.spread_deg,
            "from_horizontal_deg": None if not math.isfinite(self.from_horizontal_deg) else self.from_horizontal_deg,
        }


def travel_direction(traj_cam_to_world: np.ndarray) -> Travel:
    """The direction a camera travels in, in its own frame, over a clip's trajectory.

    Per inner frame ``k``, ``d_k = R_kᵀ (p_{k+1} − p_{k−1})`` (the displacement across it, in
    camera ``k``'s axes; ``R_k``, ``p_k`` the camera-to-world rotation and centre); frames whose
    ``|d_k|`` is under :data:`TRAVEL_MIN_MOTION_SHARE` of the median are left out, and the clip's
    direction is the component-wise median of the others' unit vectors, normalised. Scale-free
    (a trajectory up to scale gives the same direction).

    It is not used (``direction_cam`` None, ``reason`` says why) with fewer than
    :data:`TRAVEL_MIN_FRAMES` moving frames, when their directions spread by more than
    :data:`TRAVEL_MAX_SPREAD_DEG` (median angle), or when it is more than
    :data:`MAX_PLANE_TILT_DEG` from the camera's horizontal plane (it could not lie in a road
    plane that the finder accepts).

    Raises:
        ValueError: a trajectory that is not ``(N, 4, 4)`` finite, N >= 3.
    """
    traj = np.asarray(traj_cam_to_world, dtype=np.float64)
    if traj.ndim != 3 or traj.shape[1:] != (4, 4) or traj.shape[0] < 3 or not np.isfinite(traj).all():
        raise ValueError(f"travel_direction: a trajectory must be (N >= 3, 4, 4) and finite, got {traj.shape}")
    d = np.einsum("kji,kj->ki", traj[1:-1, :3, :3], traj[2:, :3, 3] - traj[:-2, :3, 3])
    length = np.linalg.norm(d, axis=1)
    median_length = float(np.median(length))
    moving = length > TRAVEL_MIN_MOTION_SHARE * median_length if median_length > 0 else np.zeros(len(d), bool)
    n_moving = int(moving.sum())
    if n_moving < TRAVEL_MIN_FRAMES:
        why = f"{n_moving} frame(s) move (at least {TRAVEL_MIN_FRAMES} needed)"
        return Travel(None, why, n_moving, math.nan, math.nan)
    units = d[moving] / length[moving, None]
    t = np.median(units, axis=0)
    if not np.linalg.norm(t) > 0:
        return Travel(None, "the frames' directions cancel out", n_moving, math.nan, math.nan)
    t /= np.linalg.norm(t)
    spread = float(np.median([_angle_deg(u, t) for u in units]))
    from_horizontal = math.degrees(math.asin(min(1.0, abs(float(t[1])))))
    reason = ""
    if spread > TRAVEL_MAX_SPREAD_DEG:
        reason = f"the frames' directions of travel spread by {spread:.1f} deg (at most {TRAVEL_MAX_SPREAD_DEG:g})"
    elif from_horizontal > MAX_PLANE_TILT_DEG:
        reason = (
            f"the direction of travel is {from_horizontal:.1f} deg from the camera's horizontal plane (at most "
            f"{MAX_PLANE_TILT_DEG:g}: it could not lie in a road plane)"
        )
    return Travel(None if reason else t, reason, n_moving, spread, from_horizontal)


def ground_depth(fit: GroundFit, K: np.ndarray, shape_hw: tuple[int, int]) -> np.ndarray:
    """Per pixel, the depth ``z`` at which its ray meets the road plane of ``fit``; ``+inf`` where
    the ray does not go down to it (at and above the plane's horizon).

    A pixel's ray is ``X = z · r`` with ``r = K⁻¹ (u, v, 1)ᵀ`` (``r_z = 1``, so the ray's
    parameter is the depth). The plane is ``−n · X = h`` (``n`` the unit normal pointing up,
    towards the camera, ``h`` the camera's height above it), so the ray meets it at
    ``z_g = h / (−n · r)`` where ``−n · r > 0``.

    Args:
        fit: a found :class:`GroundFit` of a depth map at the resolution of ``K``.
        K: ``(3, 3)`` pixel intrinsics of that resolution.
        shape_hw: ``(H, W)`` of the map.

    Raises:
        ValueError: ``fit`` not found (its reason named), or a ``K`` that is no intrinsic matrix.
    """
    if not fit.found:
        raise ValueError(f"ground_depth: the ground was not found ({fit.reason})")
    K = _check_K(K)
    h, w = shape_hw
    fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    rx = (np.arange(w, dtype=np.float64) - cx) / fx
    ry = (np.arange(h, dtype=np.float64) - cy) / fy
    down = -(fit.normal_cam[0] * rx[None, :] + fit.normal_cam[1] * ry[:, None] + fit.normal_cam[2])
    with np.errstate(divide="ignore"):
        return np.where(down > 0, fit.height / np.where(down > 0, down, 1.0), np.inf)


def bound_by_ground(
    depth: np.ndarray, K: np.ndarray, fit: Optional[GroundFit] = None
) -> tuple[np.ndarray, GroundFit, float]:
    """``depth`` with every pixel no farther than the road plane along its ray: ``min(z, z_g)``
    (:func:`ground_depth`), the plane found in ``depth`` itself (:func:`camera_height`) unless
    ``fit`` is given.

    Why it holds: the camera looks down at the road from above; a ray below the horizon reaches
    the road at ``z_g``, so whatever the pixel shows (the road, or a car, a truck, a hedge standing
    on it) is at most that far. A self-supervised net breaks it where the photometric loss cannot
    see depth: a car moving with the camera has no parallax and is pushed towards infinity, and so
    is a near object at the image edge (docs/studies.md "The ground bound"). It does not hold for
    a road that falls away beyond a crest (the bound brings that nearer), and it is not applied
    where the ground is not found. Scale-free: the plane is in the depth's own units.

    Returns:
        ``(bounded depth (float32), the fit, share of the valid pixels that were more than
        :data:`FAR_BEYOND_PLANE` beyond the plane)``: the road's own pixels straddle the fitted
        plane and are lowered by little, so the share counts what the bound corrected. The depth
        is returned unchanged (share 0) when the ground was not found (``fit.reason`` says why).
    """
    depth, K = _check_depth_and_K(depth, K)
    fit = camera_height(depth, K) if fit is None else fit
    if not fit.found:
        return depth.astype(np.float32, copy=True), fit, 0.0
    z_g = ground_depth(fit, K, depth.shape)
    valid = depth > 0
    bounded = np.where(valid & (depth > z_g), z_g, depth).astype(np.float32)
    far_beyond = valid & (depth > FAR_BEYOND_PLANE * z_g)
    return bounded, fit, float(far_beyond.sum() / max(int(valid.sum()), 1))


def nearest_found(fits: Mapping[str, GroundFit]) -> dict[str, Optional[str]]:
    """For the frames of a clip, in order: the frame whose road plane bounds each one, itself
    where its ground was found, else the nearest frame (in order; the earlier of two) where it
    was; None for all when it was found in none."""
    names = list(fits)
    found = [i for i, n in enumerate(names) if fits[n].found]
    if not found:
        return {n: None for n in names}
    return {n: names[min(found, key=lambda j: (abs(j - i), j))] for i, n in enumerate(names)}


def own_planes(fits: Mapping[str, GroundFit]) -> dict[str, Optional[str]]:
    """Unrelated images: each bounded by its own plane only (None where it was not found)."""
    return {n: (n if f.found else None) for n, f in fits.items()}


def bound_record(
    fits: Mapping[str, GroundFit], plane_of: Mapping[str, Optional[str]], beyond: Mapping[str, float]
) -> dict:
    """``depth_scale.json``'s ``ground_bound``: per frame the share of pixels far beyond the
    plane, the frames without ground of their own, the plane each of them took, and those left
    unbounded."""
    return {
        "method": "no depth beyond the road plane along the pixel's ray (the frame's own plane, or the nearest "
        "frame's where its ground is hidden)",
        "beyond_share": {n: round(v, 4) for n, v in beyond.items()},
        "frames_without_ground": {n: f.reason for n, f in fits.items() if not f.found},
        "plane_from": {n: src for n, src in plane_of.items() if src is not None and src != n},
        "frames_not_bounded": [n for n, src in plane_of.items() if src is None],
    }


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between unit vectors, degrees (atan2 of sine and cosine: exact near 0°, where acos is not)."""
    return math.degrees(math.atan2(float(np.linalg.norm(np.cross(a, b))), float(a @ b)))


def _refit_normal(pts: np.ndarray, normal: np.ndarray, height: float) -> np.ndarray:
    """The IRLS plane refit of the module docs: the unit normal of ``p · X = −1`` fitted to
    ``pts (3, N)``, starting from the plane ``(normal, height)``; the start where it degenerates."""
    if not height > 0 or pts.shape[1] < 3:
        return normal
    p = normal / height
    for _ in range(REFIT_ITERATIONS):
        r = pts.T @ p + 1.0
        sigma = 1.4826 * float(np.median(np.abs(r)))
        if sigma == 0:  # every point on the plane already (exact depth)
            break
        sw = np.sqrt(1.0 / (1.0 + (r / (CAUCHY_C * sigma)) ** 2))
        p_new, *_ = np.linalg.lstsq(pts.T * sw[:, None], -sw, rcond=None)
        if not np.isfinite(p_new).all() or not np.linalg.norm(p_new) > 0:
            break
        p = p_new
    refit = p / np.linalg.norm(p)
    return refit if refit @ normal > 0 else normal


@dataclass(frozen=True)
class ClipScale:
    """One metric scale for a clip from its frames' camera heights (:func:`clip_scale`).

    Attributes:
        scale: metres per depth unit, the median of ``scales`` over the frames used.
        camera_height_m: the camera's height above the road, metres.
        scales: per frame used, ``camera_height_m / height`` (metres per depth unit).
        spread: half the interquartile range of ``scales`` over ``scale`` (0.02 = ± 2 %); 0 for
            one frame.
        scale_min: the smallest of ``scales``.
        scale_max: the largest.
        frames_used: the frames where the ground was found, in the order given.
        frames_not_found: the others, in the order given.
    """

    scale: float
    camera_height_m: float
    scales: dict[str, float]
    spread: float
    scale_min: float
    scale_max: float
    frames_used: list[str]
    frames_not_found: list[str]


def median_and_spread(values: np.ndarray) -> tuple[float, float]:
    """A clip scale from per-frame (or per-pair) scales: their median and its spread, half the
    interquartile range over the median (0.02 = +/- 2 %). The one definition for the camera
    height's scale and the speed's (``sfmdepth.speed_scale``)."""
    median = float(np.median(values))
    q25, q75 = np.percentile(values, [25, 75])
    return median, float((q75 - q25) / 2 / median)


def clip_scale(heights: Mapping[str, Optional[float]], camera_height_m: float) -> ClipScale:
    """The clip's scale: the median over its frames of ``camera_height_m / h_f``.

    Args:
        heights: per frame name, the camera height in the depth's units (``GroundFit.height``),
            or None where the ground was not found.
        camera_height_m: the camera's height above the road, metres (> 0).

    Returns:
        The scale, its spread and the frames used and not.

    Raises:
        ValueError: ``camera_height_m`` not a finite number > 0, no frames, or a height that is
            not None and not a finite number > 0 (each named).
        GroundNotFoundError: no frame has a height.
    """
    if not (isinstance(camera_height_m, (int, float)) and math.isfinite(camera_height_m) and camera_height_m > 0):
        raise ValueError(f"camera height must be a finite number of metres > 0, got {camera_height_m!r}")
    if not heights:
        raise ValueError("clip_scale: no frames")
    used, missing = [], []
    for name, h in heights.items():
        if h is None:
            missing.append(name)
        elif not (math.isfinite(h) and h > 0):
            raise ValueError(f"clip_scale: frame {name!r} has height {h!r}; give a finite height > 0 or None")
        else:
            used.append(name)
    if not used:
        shown = ", ".join(missing[:5]) + (" …" if len(missing) > 5 else "")
        raise GroundNotFoundError(f"the ground was found in none of the {len(missing)} frames ({shown})")
    scales = {name: float(camera_height_m) / float(heights[name]) for name in used}  # type: ignore[arg-type]
    values = np.array(list(scales.values()))
    median, spread = median_and_spread(values)
    return ClipScale(
        scale=median,
        camera_height_m=float(camera_height_m),
        scales=scales,
        spread=spread,
        scale_min=float(values.min()),
        scale_max=float(values.max()),
        frames_used=used,
        frames_not_found=missing,
    )
