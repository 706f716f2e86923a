"""The camera trajectory's maths: the pose net's triplet outputs chained into camera-to-world poses,
how far its two estimates of each step agree, and the trajectory files (``sfmdepth poses``).

Which transform is which
------------------------
For a target frame ``t`` the pose net predicts ``T_src_tgt`` for the sources ``[t−1, t+1]``
(docs/design.md): the rigid motion mapping points of the *target* camera into the *source* camera,
``X_src = R X_tgt + t``. Write ``T_{a←b}`` for the motion mapping camera-``b`` points to camera
``a``; the triplet centred at ``k`` gives ``T_{k−1←k}`` (output 0) and ``T_{k+1←k}`` (output 1).

The trajectory is **camera-to-world**, ``C_k`` with ``X_world = C_k X_k``, the world being the
first camera: ``C_0 = I``. From ``C_k X_k = C_{k+1} X_{k+1}`` and ``X_{k+1} = T_{k+1←k} X_k``:

    C_{k+1} = C_k · T_{k+1←k}⁻¹

Each consecutive pair ``(k, k+1)`` has two estimates of ``T_{k+1←k}``: output 1 of the triplet
centred at ``k``, and the inverse of output 0 of the triplet centred at ``k+1``. **Both are
averaged** where both exist (translations averaged; rotation the nearest rotation to the mean of
the two matrices, which for two rotations is their geodesic midpoint): the net sees every pair
twice, in both directions, and the mean cancels part of its forward/backward disagreement.

Ends: frame 0 and frame ``N−1`` are the centre of no full triplet. The pair ``(0, 1)`` therefore
uses only the triplet centred at 1 (its inverted output 0), and the pair ``(N−2, N−1)`` only the
triplet centred at ``N−2`` (its output 1). No frame is padded or duplicated; ``N ≥ 3`` frames
are needed, and every frame gets a pose.

How far the two estimates agree (:func:`step_agreement`): for every pair that has both, the
length of the ``t+1`` estimate over the length of the inverted ``t−1`` estimate. A net consistent
with itself gives 1; the median is a self-check of the trajectory's length that needs no ground
truth. Measured on 300-step fits (docs/studies.md "The pose net's two estimates of a step"): the
``t+1`` estimate is 9–11 % shorter on every seed of drive 0013 and of the synthetic queue, and the
averaged trajectory in metres is 7–10 % too long on drive 0013 (against OXTS) and 10–19 % too
short on the queue (against the truth).
"""

from __future__ import annotations

import math
from typing import Optional, Sequence

import numpy as np

#: A trajectory needs at least one full triplet.
MIN_FRAMES = 3
#: Pairs whose estimates are both shorter than this share of the median length are standing
#: frames: their ratio is noise and is left out of :func:`step_agreement`.
AGREEMENT_MIN_MOTION_SHARE = 0.3
#: :func:`step_agreement` needs this many moving pairs with both estimates.
AGREEMENT_MIN_PAIRS = 3
#: A median length ratio further than this from 1 is warned about by ``poses`` in metres.
AGREEMENT_WARN = 0.05


def _rigid_inverse(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid ``(..., 4, 4)`` transforms: ``[Rᵀ | −Rᵀ t]``."""
    inv = np.zeros_like(T)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    inv[..., :3, :3] = Rt
    inv[..., :3, 3] = -(Rt @ T[..., :3, 3:4])[..., 0]
    inv[..., 3, 3] = 1.0
    return inv


def _nearest_rotation(M: np.ndarray) -> np.ndarray:
    """The rotation closest to ``M`` (3×3) in the Frobenius norm (SVD, determinant kept at +1)."""
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def _estimates(T_prev_tgt: np.ndarray, T_next_tgt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The triplet outputs as estimates of ``T_{k+1←k}``, float64: ``fwd[j]`` of the pair
    ``(j+1, j+2)`` (output 1 of the triplet at ``j+1``) and ``bwd[j]`` of the pair ``(j, j+1)``
    (output 0 of the triplet at ``j+1``, inverted). Pair ``(k, k+1)`` has ``fwd[k−1]`` and ``bwd[k]``."""
    if T_prev_tgt.shape != T_next_tgt.shape or T_prev_tgt.ndim != 3 or T_prev_tgt.shape[1:] != (4, 4):
        raise ValueError(f"expected two (N-2, 4, 4) stacks, got {T_prev_tgt.shape} and {T_next_tgt.shape}")
    return np.asarray(T_next_tgt, dtype=np.float64), _rigid_inverse(np.asarray(T_prev_tgt, dtype=np.float64))


def motions_from_triplets(T_prev_tgt: np.ndarray, T_next_tgt: np.ndarray) -> np.ndarray:
    """``T_{k+1←k}`` for every consecutive pair from the triplet outputs (see the module docs).

    Args:
        T_prev_tgt: ``(N−2, 4, 4)``; row ``j`` is ``T_{k−1←k}`` of the triplet centred at ``k = j+1``.
        T_next_tgt: ``(N−2, 4, 4)``; row ``j`` is ``T_{k+1←k}`` of the same triplet.

    Returns:
        ``(N−1, 4, 4)`` float64; row ``k`` maps camera-``k`` points to camera ``k+1``.
    """
    fwd, bwd = _estimates(T_prev_tgt, T_next_tgt)
    m = len(fwd)
    if m < 1:
        raise ValueError(f"a trajectory needs at least {MIN_FRAMES} frames (one triplet)")
    out = np.zeros((m + 1, 4, 4))
    out[0] = bwd[0]  # pair (0, 1): no triplet is centred at 0
    out[m] = fwd[m - 1]  # pair (N−2, N−1): none is centred at N−1
    for k in range(1, m):  # pair (k, k+1): triplets centred at k (fwd[k−1]) and k+1 (bwd[k])
        a, b = fwd[k - 1], bwd[k]
        out[k] = np.eye(4)
        out[k, :3, :3] = _nearest_rotation(0.5 * (a[:3, :3] + b[:3, :3]))
        out[k, :3, 3] = 0.5 * (a[:3, 3] + b[:3, 3])
    return out


def trajectory_from_motions(T_next_prev: np.ndarray) -> np.ndarray:
    """Chain ``T_{k+1←k}`` into camera-to-world poses: ``C_0 = I``, ``C_{k+1} = C_k · T_{k+1←k}⁻¹``.

    Args:
        T_next_prev: ``(N−1, 4, 4)`` rigid motions.

    Returns:
        ``(N, 4, 4)`` float64.
    """
    traj = np.zeros((len(T_next_prev) + 1, 4, 4))
    traj[0] = np.eye(4)
    for k, T in enumerate(_rigid_inverse(np.asarray(T_next_prev, dtype=np.float64))):
        traj[k + 1] = traj[k] @ T
    return traj


def quaternion_from_rotation(R: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(qx, qy, qz, qw)`` of a rotation matrix, ``qw ≥ 0`` (Shepperd's method)."""
    tr = np.trace(R)
    diag = np.diag(R)
    # Branch on the largest of (qw, qx, qy, qz)² · 4 to keep the square root away from 0.
    i = int(np.argmax([tr, *diag]))
    if i == 0:
        w = math.sqrt(max(1.0 + tr, 0.0)) / 2
        q = np.array([(R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w), w])
    else:
        a = i - 1
        b, c = (a + 1) % 3, (a + 2) % 3
        s = math.sqrt(max(1.0 + R[a, a] - R[b, b] - R[c, c], 0.0)) * 2  # s = 4 |q_a|
        q = np.zeros(4)
        q[a] = s / 4
        q[b] = (R[b, a] + R[a, b]) / s
        q[c] = (R[c, a] + R[a, c]) / s
        q[3] = (R[c, b] - R[b, c]) / s
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def format_kitti(traj: np.ndarray) -> str:
    """KITTI odometry lines: the first 3 rows of each 4×4 pose, row-major, 12 numbers a line."""
    return "".join(" ".join(f"{v:.9e}" for v in T[:3].reshape(-1)) + "\n" for T in traj)


def format_tum(traj: np.ndarray, fps: float, comments: Sequence[str]) -> str:
    """TUM lines ``timestamp tx ty tz qx qy qz qw`` (timestamp = frame index / fps) after ``#`` comments."""
    lines = [f"# {c}\n" for c in comments]
    for k, T in enumerate(traj):
        q = quaternion_from_rotation(T[:3, :3])
        lines.append(" ".join(f"{v:.9f}" for v in (k / fps, *T[:3, 3], *q)) + "\n")
    return "".join(lines)


def step_agreement(T_prev_tgt: np.ndarray, T_next_tgt: np.ndarray) -> Optional[dict]:
    """How far the pose net's two estimates of each step agree (module docs).

    Args:
        T_prev_tgt, T_next_tgt: the triplet outputs, as :func:`motions_from_triplets` takes them.

    Returns:
        ``{"pairs", "length_ratio", "length_ratio_spread", "angle_deg"}``: the number of moving pairs
        with both estimates, the median of ``|t_fwd| / |t_bwd|`` over them, half its interquartile
        range, and the median angle between the two directions of travel in degrees; ``None`` with
        fewer than :data:`AGREEMENT_MIN_PAIRS` such pairs (a clip of 3 frames, a standing camera).
    """
    fwd_all, bwd_all = _estimates(T_prev_tgt, T_next_tgt)
    # The pairs (k, k+1) with both, k = 1 … N−3: fwd[k−1] and bwd[k].
    fwd, bwd = fwd_all[:-1, :3, 3], bwd_all[1:, :3, 3]
    len_f, len_b = np.linalg.norm(fwd, axis=1), np.linalg.norm(bwd, axis=1)
    if len(len_f) == 0:
        return None
    typical = float(np.median(np.concatenate([len_f, len_b])))
    moving = (len_f > AGREEMENT_MIN_MOTION_SHARE * typical) & (len_b > AGREEMENT_MIN_MOTION_SHARE * typical)
    if typical <= 0 or int(moving.sum()) < AGREEMENT_MIN_PAIRS:
        return None
    ratio = len_f[moving] / len_b[moving]
    q1, med, q3 = np.percentile(ratio, [25, 50, 75])
    cos = np.sum(fwd[moving] * bwd[moving], axis=1) / (len_f[moving] * len_b[moving])
    angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return {
        "pairs": int(moving.sum()),
        "length_ratio": float(med),
        "length_ratio_spread": float(0.5 * (q3 - q1)),
        "angle_deg": float(np.median(angle)),
    }


def agreement_warning(doc: Optional[dict]) -> Optional[str]:
    """The warning of ``poses`` in metres when the two estimates' lengths differ by more than
    :data:`AGREEMENT_WARN` (None when they agree or were not measured)."""
    if doc is None or abs(doc["length_ratio"] - 1.0) <= AGREEMENT_WARN:
        return None
    r = doc["length_ratio"]
    which = "shorter" if r < 1 else "longer"
    return (
        f"the pose net's two estimates of each step differ in length: the t+1 output is a median "
        f"{abs(1 - r):.0%} {which} than the inverted t-1 output of the next triplet ({doc['pairs']} pairs), "
        f"so the trajectory's length in metres is uncertain by about {abs(1 - r) / 2:.0%} or more (on drive "
        "0013 it came out 7-10 % too long against OXTS, on a synthetic queue 10-19 % too short); "
        "the depth's metres do not depend on it"
    )
