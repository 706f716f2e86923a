"""A confidence for every frame of a fit that needs no ground truth (``sfmdepth fit``).

After fitting, each frame is checked against its neighbours with the fitted nets: the target is
rebuilt from the nearest used frame before and after it (``sfmdepth.frame_selection``) by the
rigid warp with its fitted depth and the pose net's camera motion, and compared with the
neighbours as they are (no motion). The warp is rigid also for a fit with the translation field:
the objective applies the field only where its gate is on (``--tau-gate``), which needs the
training's residuals, and the check is of the depth and the camera motion; a mover that only the
field explains is what the contact bound looks for. Per pixel (at the training size):

* ``e_warp`` = min over the two neighbours of the photometric error of the warped neighbour
  (the objective's SSIM + L1 error, ``losses.photometric_error``; infinite where the warp leaves
  the image), ``e_still`` = the same for the unwarped neighbours;
* the pixel is **explained** when ``e_warp < e_still``: the fitted geometry accounts for it
  better than "nothing moved" (monodepth2's auto-mask test, here used as a check);
* its confidence is ``clamp((e_still − e_warp) / (e_still + 0.001), 0, 1)``: 0 where the
  geometry does no better than no motion (a camera that stands still, a car that moves with the
  camera, the sky), towards 1 where it explains much more.

Per frame, ``confidence`` is the share of explained pixels and ``photometric_error`` the mean
``e_warp`` over the pixels that stay in view. The pixels that the warp rebuilds clearly worse
than no motion, ``e_warp > e_still + contact.UNEXPLAINED_MARGIN``, are the frame's *unexplained*
mask, which the contact bound uses (``geometry.contact``).

The first and last used frames have one used neighbour. They get no confidence (``None``: a
minimum over one neighbour is not the same statistic), but they get an unexplained mask from that
one neighbour (:func:`edge_triplets_of`): the pose net is asked in the triplet it was trained on,
centred on the neighbour, and its motion to the edge frame is inverted. Only pixels whose SSIM
window stays in view are tested (:func:`in_full_view`). How well the confidence follows the true error on real and
synthetic clips is measured in docs/studies.md ("Fitting a clip").
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
import torch.nn.functional as F

from .checkpoint import config_of, load_checkpoint_file, load_weights
from .geometry import contact, inverse_warp, mean_normalize, pose_vec_to_mat
from .losses.photometric import photometric_error
from .models import depth_net_for, pose_net_for

#: Added to ``e_still`` in the confidence ratio: a photometric error of 0.001 is invisible (the
#: images are in [0, 1]), so pixels that match in both ways get a confidence near 0, not 0/0.
EPS_ERROR = 1e-3
BATCH = 8


def neighbours_of(used: Sequence[bool]) -> list[tuple[int, int] | None]:
    """Per frame, the nearest used frame before and after it, or None where one side has none."""
    n = len(used)
    before: list[int | None] = [None] * n
    after: list[int | None] = [None] * n
    last = None
    for i in range(n):
        before[i] = last
        if used[i]:
            last = i
    last = None
    for i in range(n - 1, -1, -1):
        after[i] = last
        if used[i]:
            last = i
    return [(b, a) if b is not None and a is not None else None for b, a in zip(before, after)]


def edge_triplets_of(used: Sequence[bool]) -> dict[int, tuple[int, int, int, int]]:
    """The first and last used frames' checks against their one used neighbour.

    Per such frame ``i``: ``(neighbour, before, after, side)``, the pose net's triplet centred on
    the neighbour (``before``, ``after`` the used frames around it, one of them ``i``) and the
    index ``side`` (0 or 1) of ``i`` among its sources: ``poses[:, side]`` is ``T_i_neighbour``,
    whose inverse warps the neighbour onto ``i``. Absent where fewer than three frames are used.
    """
    idx = [i for i, u in enumerate(used) if u]
    if len(idx) < 3:
        return {}
    return {idx[0]: (idx[1], idx[0], idx[2], 0), idx[-1]: (idx[-2], idx[-3], idx[-1], 1)}


def in_full_view(valid: torch.Tensor) -> torch.Tensor:
    """``(B, 1, H, W)`` ``valid`` less the pixels whose 3×3 SSIM window reaches a pixel out of view:
    there the warped image is 0 (``inverse_warp``) and the error is the border's, not the geometry's.
    With two neighbours the other one's warp covers such a row; with one it would be a line of
    unexplained pixels along the view's edge."""
    return -F.max_pool2d(-valid.float(), 3, stride=1, padding=1) > 0.5


def _nets(checkpoint: Path, device: torch.device) -> tuple[torch.nn.Module, torch.nn.Module, Any]:
    ckpt = load_checkpoint_file(checkpoint, map_location="cpu")
    cfg = config_of(ckpt, checkpoint)
    depth_net, pose_net = depth_net_for(cfg), pose_net_for(cfg)
    load_weights(depth_net, ckpt, "ema_depth", checkpoint)
    load_weights(pose_net, ckpt, "ema_pose", checkpoint)
    return depth_net.to(device).eval(), pose_net.to(device).eval(), cfg


@torch.no_grad()
def frame_confidence(
    checkpoint: str | Path,
    frames_uint8: Sequence[np.ndarray],
    K: np.ndarray,
    used: Sequence[bool],
    device: str | torch.device = "cpu",
    bar: Any = None,
) -> tuple[list[dict[str, Any]], list[np.ndarray | None], list[np.ndarray | None]]:
    """The per-frame check of the module docstring.

    Args:
        checkpoint: The fit's checkpoint (its EMA depth and pose nets).
        frames_uint8: Every frame of the clip, ``(3, H, W)`` uint8 at the training size.
        K: ``(3, 3)`` intrinsics at the training size.
        used: Per frame, whether the fit trained on it (the neighbours are the nearest used frames).
        bar: A progress bar to advance by one per frame.

    Returns:
        ``(rows, maps, unexplained)``: per frame ``{"frame", "neighbours", "confidence",
        "photometric_error"}`` (None values for a frame without two neighbours), its ``(H, W)``
        float32 confidence map in [0, 1] and its ``(H, W)`` bool unexplained mask (both None for
        such a frame, except the mask of the first and last used frames: module docstring).
    """
    if len(frames_uint8) != len(used):
        raise ValueError(f"{len(frames_uint8)} frames but {len(used)} used flags")
    dev = torch.device(device)
    depth_net, pose_net, cfg = _nets(Path(checkpoint), dev)
    pairs = neighbours_of(used)
    rows: list[dict[str, Any]] = []
    maps: list[np.ndarray | None] = [None] * len(used)
    unexplained: list[np.ndarray | None] = [None] * len(used)
    todo = [i for i, p in enumerate(pairs) if p is not None]

    def img(i: int) -> torch.Tensor:
        return torch.from_numpy(np.asarray(frames_uint8[i], dtype=np.float32) / 255.0)

    results: dict[int, tuple[float, float]] = {}
    for start in range(0, len(todo), BATCH):
        chunk = todo[start : start + BATCH]
        tgt = torch.stack([img(i) for i in chunk]).to(dev)
        srcs = torch.stack([torch.stack([img(pairs[i][0]), img(pairs[i][1])]) for i in chunk]).to(dev)
        b, _, h, w = tgt.shape
        disps = depth_net(tgt)
        poses, _ = pose_net(tgt, srcs)  # the rigid motion only: module docstring
        depth = 1.0 / mean_normalize(disps[0].float())
        Kb = torch.from_numpy(np.asarray(K, np.float32))[None].expand(b, 3, 3).to(dev)
        e_warp, e_still = [], []
        for s in range(2):
            warped, valid = inverse_warp(
                srcs[:, s], depth, pose_vec_to_mat(poses[:, s].float()), Kb, None, cfg.tau_form
            )
            err = photometric_error(warped, tgt)
            e_warp.append(torch.where(valid, err, torch.full_like(err, math.inf)))
            e_still.append(photometric_error(srcs[:, s], tgt))
        best_warp = torch.minimum(e_warp[0], e_warp[1])
        best_still = torch.minimum(e_still[0], e_still[1])
        explained = best_warp < best_still
        worse = torch.isfinite(best_warp) & (best_warp > best_still + contact.UNEXPLAINED_MARGIN)
        conf = ((best_still - best_warp) / (best_still + EPS_ERROR)).clamp(0.0, 1.0)
        conf = torch.where(torch.isfinite(best_warp), conf, torch.zeros_like(conf))
        for k, i in enumerate(chunk):
            in_view = torch.isfinite(best_warp[k])
            err = float(best_warp[k][in_view].mean()) if bool(in_view.any()) else math.nan
            results[i] = (float(explained[k].float().mean()), err)
            maps[i] = conf[k, 0].cpu().numpy().astype(np.float32)
            unexplained[i] = worse[k, 0].cpu().numpy()
        if bar is not None:
            bar.update(len(chunk))
    Kb = torch.from_numpy(np.asarray(K, np.float32))[None].to(dev)
    for i, (n, before, after, side) in edge_triplets_of(used).items():  # no used frame beyond them: no pair
        neighbour, target = img(n)[None].to(dev), img(i)[None].to(dev)
        poses, _ = pose_net(neighbour, torch.stack([img(before), img(after)])[None].to(dev))
        T_n_i = torch.linalg.inv(pose_vec_to_mat(poses[:, side].float()))  # T_i_n inverted
        depth = 1.0 / mean_normalize(depth_net(target)[0].float())
        warped, valid = inverse_warp(neighbour, depth, T_n_i, Kb, None, cfg.tau_form)
        e_warp, e_still = photometric_error(warped, target), photometric_error(neighbour, target)
        worse = in_full_view(valid) & (e_warp > e_still + contact.UNEXPLAINED_MARGIN)
        unexplained[i] = worse[0, 0].cpu().numpy()
    for i, p in enumerate(pairs):
        share, err = results.get(i, (None, None))
        rows.append(
            {
                "frame": i,
                "neighbours": list(p) if p is not None else None,
                "confidence": None if share is None else round(share, 4),
                "photometric_error": None if err is None or not math.isfinite(err) else round(err, 5),
            }
        )
    if bar is not None:
        bar.update(len(used) - len(todo))
    return rows, maps, unexplained


def contact_masks_of(
    names: Sequence[str], unexplained: Sequence[np.ndarray | None], used: Sequence[bool]
) -> dict[str, np.ndarray]:
    """The unexplained mask the contact bound gives each frame (docs/design.md "The contact bound").

    A frame trained on has its own. A frame left out (the camera barely moved) has the mask of the
    last used frame before it: the frame selection leaves a frame out only when it differs from
    that frame by less than the threshold (``frame_selection.select_frames``: half the clip's
    typical motion), so it shows the same view, and its own check would warp the nearest used
    frames, up to dozens of frames away, where the warp fails for more than what moves. A used
    frame without a mask (an end of a clip with fewer than three used frames) passes none on, and
    the frames without one are absent.
    """
    if not len(names) == len(unexplained) == len(used):
        raise ValueError(f"{len(names)} names, {len(unexplained)} masks and {len(used)} used flags")
    out: dict[str, np.ndarray] = {}
    last: np.ndarray | None = None
    for name, mask, u in zip(names, unexplained, used):
        if u:
            last = mask
        if last is not None:
            out[name] = last
    return out


def summary(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Median, min and the frame of the min of the per-frame confidence (for fit.json and the output)."""
    vals = [(r["confidence"], r["frame"]) for r in rows if r["confidence"] is not None]
    if not vals:
        return {"median": None, "min": None, "frame_of_min": None}
    c = np.array([v for v, _ in vals])
    worst = min(vals)
    return {"median": round(float(np.median(c)), 4), "min": worst[0], "frame_of_min": worst[1]}
