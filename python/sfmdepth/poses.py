"""Camera trajectory of a video with the pose net: ``sfmdepth poses``.

The maths of the chain (which transform is which, how the two estimates of each pair are averaged,
and how far they agree) is in :mod:`sfmdepth.trajectory`.

Scale: the net is trained with mean-normalised depth, so translations are **up to an unknown
scale** (constant over a video only as far as the net is consistent). The files say so: a ``#``
header in TUM files, and a sidecar ``<out>.json`` for the KITTI format, which has no comments.

With ``--camera-height H`` the translations are in metres: the input is read a second time, the
checkpoint's depth net runs on the same frames at the same size, its road plane gives each frame's
camera height in the net's units (``sfmdepth.geometry.ground``), and the translations are
multiplied by the clip's scale, the median over the frames of ``H / h_f``
(``metric_scale.metric_scale_doc``). As in ``fit``, the planes' normals are held perpendicular to
the trajectory's own direction of travel (``ground.travel_direction``; a car drives on its road),
and each frame keeps its own normal where that direction is not used (a standing or turning
camera, named in the record's ``travel``). ``infer --camera-height`` has no trajectory and keeps
each frame's normal, so its scale of the same clip can differ by the planes' pitch. The pose net
and the depth net are trained together on one scale (the depth warps the frames with the poses),
so one factor serves both; the trajectory's length is then as good as the net's two estimates of
each step agree, which the sidecar records (``step_agreement``) and ``--camera-height`` warns about.

With ``--speed-from PATH`` (a KITTI OXTS folder or a ``time_s,speed_mps`` CSV) or ``--speed V``
the scale is the median over the moving pairs of the distance the speed covers between two frames
over the net's translation between them (``sfmdepth.speed_scale``).
"""

from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path
from typing import Callable, Iterable, Iterator, Sequence

import numpy as np
import torch

from .checkpoint import config_of, load_checkpoint_file, load_weights
from .config import TrainConfig
from .data.footage import iter_inputs, read_intrinsics
from .data.image_io import read_rgb_uint8, resize_rgb_uint8, scale_intrinsics
from .data.kitti import read_split
from .distributed import resolve_device
from .files import write_text_atomic
from .geometry import ground, pose_vec_to_mat
from .metric_scale import check_camera_height, metric_scale_doc
from .models import pose_net_for
from .predict import depth_from_images, load_depth_model
from .speed_scale import TIMESTAMPS, frame_times, read_speed, speed_note, speed_scale_doc, translation_norms
from .trajectory import (  # noqa: F401 (the chain's maths and formats, re-exported: sfmdepth.poses.*)
    MIN_FRAMES,
    _rigid_inverse,
    agreement_warning,
    format_kitti,
    format_tum,
    motions_from_triplets,
    quaternion_from_rotation,
    step_agreement,
    trajectory_from_motions,
)

#: ``sfmdepth poses --format``.
POSE_FORMATS = ("kitti", "tum")
#: Frame rate of KITTI raw (and the default of ``--fps``), frames per second.
DEFAULT_FPS = 10.0
SCALE_NOTE = (
    "translations are up to an unknown scale: the pose net is trained with mean-normalised depth "
    "(align scale before comparing with metric ground truth, e.g. kitti-eval pose)"
)
CONVENTION_NOTE = "camera-to-world poses C_k (X_world = C_k X_cam), world = first camera; x right, y down, z forward"
PAIR_NOTE = (
    "T_{k+1<-k} = mean of the t+1 output of the triplet centred at k and the inverted t-1 output of the "
    "triplet centred at k+1 (one of them for the first and last pair)"
)


def load_pose_model(
    checkpoint: str | os.PathLike, device: torch.device | str = "cpu", use_ema: bool = True
) -> tuple[torch.nn.Module, TrainConfig]:
    """The pose net of a checkpoint, in eval mode (the twin of ``predict.load_depth_model``).

    Args:
        checkpoint: A file written by ``sfmdepth train``.
        device: Where to put the net.
        use_ema: Load the EMA weights (default) instead of the raw ones.

    Returns:
        ``(pose_net, config)``.
    """

    ckpt = load_checkpoint_file(checkpoint, map_location="cpu")
    cfg = config_of(ckpt, checkpoint)
    net = pose_net_for(cfg)
    load_weights(net, ckpt, "ema_pose" if use_ema else "pose_net", checkpoint)
    return net.to(device).eval(), cfg


def frames_from_split(data_root: str | os.PathLike, split_file: str | os.PathLike) -> list[tuple[str, Path]]:
    """``(name, image path)`` of a split that lists consecutive frames of one drive and camera.

    Raises:
        ValueError: the split mixes drives or cameras, or its frames are not consecutive in
            split order (the pose net and the chaining assume neighbouring frames).
        FileNotFoundError: an image is missing.
    """

    entries = read_split(split_file)
    first = entries[0]
    for prev, e in zip(entries, entries[1:]):
        if (e.drive, e.side) != (first.drive, first.side):
            raise ValueError(
                f"{e.where()}: {e.drive} {e.side} differs from line {first.line_no} ({first.drive} {first.side}); "
                "a trajectory is one drive seen by one camera"
            )
        if e.frame != prev.frame + 1:
            raise ValueError(
                f"{e.where()}: frame {e.frame} does not follow frame {prev.frame}; list consecutive frames "
                "of the drive in order"
            )
    out = []
    for e in entries:
        path = e.image_path(data_root)
        if not path.is_file():
            raise FileNotFoundError(f"{e.where()}: image {path} not found")
        out.append((f"{e.frame:010d}", path))
    return out


def _iter_frames(
    source: str | os.PathLike | None,
    split_frames: list[tuple[str, Path]] | None,
    every: int,
    max_frames: int | None,
) -> Iterator[tuple[str, np.ndarray]]:
    if split_frames is not None:
        for name, path in split_frames:
            yield name, read_rgb_uint8(path)[0]
    else:
        yield from iter_inputs(Path(source), every, max_frames)  # type: ignore[arg-type]


def _frames_at_net_size(
    source: str | os.PathLike | None,
    split_frames: list[tuple[str, Path]] | None,
    every: int,
    max_frames: int | None,
    net_hw: tuple[int, int],
) -> Iterator[tuple[str, np.ndarray, tuple[int, int]]]:
    """``(name, frame, size_wh)`` of every input frame: uint8 ``(3, H, W)`` resized to the nets'
    ``net_hw``, and its size ``(W, H)`` before the resize. One camera, one size: a frame of another
    size is another camera (or a thumbnail), and resizing it to the training size would silently
    bend the trajectory (and the road's height), so it is an error."""
    first: tuple[str, tuple[int, int]] | None = None
    for name, img in _iter_frames(source, split_frames, every, max_frames):
        size = (img.shape[2], img.shape[1])
        if first is None:
            first = (name, size)
        elif size != first[1]:
            (w, h), first_name = first[1], first[0]
            raise ValueError(
                f"frame {name} is {size[0]}x{size[1]}, the first frame {first_name} is {w}x{h}; "
                "a trajectory is one camera's frames, of one size"
            )
        yield name, resize_rgb_uint8(img, *net_hw), size


def _triplet_motions(
    net: torch.nn.Module, frames: Iterable[np.ndarray], dev: torch.device, batch_size: int
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The pose net's ``(T_{k−1←k}, T_{k+1←k})`` of every triplet of consecutive frames (uint8
    ``(3, H, W)`` at the net's size, streamed: ``batch_size`` triplets are held at a time)."""
    window: list[np.ndarray] = []
    pending: list[np.ndarray] = []  # (3, 3, H, W) uint8 triplets [t−1, t, t+1]
    prev_mats: list[np.ndarray] = []
    next_mats: list[np.ndarray] = []

    def flush() -> None:
        x = torch.from_numpy(np.stack(pending).astype(np.float32) / 255.0).to(dev)
        vec, _ = net(x[:, 1], x[:, [0, 2]])
        mats = pose_vec_to_mat(vec.reshape(-1, 6).double()).reshape(-1, 2, 4, 4).cpu().numpy()
        prev_mats.extend(mats[:, 0])
        next_mats.extend(mats[:, 1])
        pending.clear()

    for frame in frames:
        window = [*window[-2:], frame]
        if len(window) == 3:
            pending.append(np.stack(window))
            if len(pending) == batch_size:
                flush()
    if pending:
        flush()
    return prev_mats, next_mats


@torch.no_grad()
def trajectory_from_frames(
    net: torch.nn.Module, frames: Sequence[np.ndarray], dev: torch.device | str = "cpu", batch_size: int = 8
) -> np.ndarray:
    """The camera-to-world trajectory ``(N, 4, 4)`` of frames already at the net's size (uint8
    ``(3, H, W)``, in order; ``fit --speed-from`` on its used frames), as :func:`predict_trajectory`."""
    if len(frames) < MIN_FRAMES:
        raise ValueError(f"{len(frames)} frame(s); a trajectory needs at least {MIN_FRAMES} (one triplet)")
    prev_mats, next_mats = _triplet_motions(net, frames, torch.device(dev), batch_size)
    return trajectory_from_motions(motions_from_triplets(np.stack(prev_mats), np.stack(next_mats)))


@torch.no_grad()
def predict_trajectory(
    checkpoint: str | os.PathLike,
    source: str | os.PathLike | None = None,
    data_root: str | os.PathLike | None = None,
    split_file: str | os.PathLike | None = None,
    device: str = "auto",
    batch_size: int = 8,
    use_ema: bool = True,
    every: int = 1,
    max_frames: int | None = None,
) -> tuple[list[str], np.ndarray]:
    """Camera-to-world trajectory of a video, an image folder or a KITTI split (module docs).

    Give either ``source`` (video file or folder of images, in name order) or ``data_root`` and
    ``split_file`` (consecutive frames of one drive). Frames are resized to the training size and
    streamed: only ``batch_size`` triplets are held at a time.

    Returns:
        ``(names, traj)``: a name per frame and ``(N, 4, 4)`` float64 poses, ``traj[0] = I``.
    """
    names, prev_mats, next_mats = predict_triplet_motions(
        checkpoint, source, data_root, split_file, device, batch_size, use_ema, every, max_frames
    )
    return names, trajectory_from_motions(motions_from_triplets(prev_mats, next_mats))


@torch.no_grad()
def predict_triplet_motions(
    checkpoint: str | os.PathLike,
    source: str | os.PathLike | None = None,
    data_root: str | os.PathLike | None = None,
    split_file: str | os.PathLike | None = None,
    device: str = "auto",
    batch_size: int = 8,
    use_ema: bool = True,
    every: int = 1,
    max_frames: int | None = None,
) -> tuple[list[str], np.ndarray, np.ndarray]:
    """The pose net's outputs of every triplet of the input (:func:`predict_trajectory`'s arguments):
    ``(names, T_prev_tgt, T_next_tgt)``, the stacks :func:`~sfmdepth.trajectory.motions_from_triplets`
    and :func:`~sfmdepth.trajectory.step_agreement` take."""

    if (source is None) == (split_file is None) or (split_file is None) != (data_root is None):
        raise ValueError("give an input (video or image folder), or --data and --split; not both")
    if batch_size < 1:
        raise ValueError(f"--batch-size must be >= 1, got {batch_size}")
    if every < 1:
        raise ValueError(f"--every must be >= 1, got {every}")
    if split_file is not None and (every != 1 or max_frames is not None):
        raise ValueError("--every and --max-frames are for a video or folder; a split lists its frames itself")
    if max_frames is not None and max_frames < MIN_FRAMES:
        raise ValueError(f"--max-frames must be >= {MIN_FRAMES} (one triplet), got {max_frames}")
    # Inputs are checked before the checkpoint is read: a bad split fails before any work.
    split_frames = frames_from_split(data_root, split_file) if split_file is not None else None  # type: ignore[arg-type]
    if source is not None and not Path(source).exists():
        raise FileNotFoundError(f"input {source} not found")
    dev = resolve_device(device)
    net, cfg = load_pose_model(checkpoint, dev, use_ema)

    names: list[str] = []

    def resized() -> Iterator[np.ndarray]:
        for name, frame, _ in _frames_at_net_size(source, split_frames, every, max_frames, (cfg.height, cfg.width)):
            names.append(name)
            yield frame

    prev_mats, next_mats = _triplet_motions(net, resized(), dev, batch_size)
    if len(names) < MIN_FRAMES:
        what = source if source is not None else split_file
        raise ValueError(f"{what} gave {len(names)} frame(s); a trajectory needs at least {MIN_FRAMES} (one triplet)")
    return names, np.stack(prev_mats), np.stack(next_mats)


@torch.no_grad()
def road_fits(
    checkpoint: str | os.PathLike,
    source: str | os.PathLike | None,
    split_frames: list[tuple[str, Path]] | None,
    every: int,
    max_frames: int | None,
    K_for: Callable[[tuple[int, int]], np.ndarray],
    travel: ground.Travel,
    device: str = "auto",
    batch_size: int = 8,
    use_ema: bool = True,
) -> tuple[dict[str, ground.GroundFit], tuple[int, int]]:
    """``poses --camera-height``'s second reading of the input: per frame, in order, the road plane
    of the checkpoint's depth at the nets' size (``ground.camera_height``), its normal held
    perpendicular to ``travel`` where that is used (``travel.direction_cam``; else each frame's own
    normal). ``K_for(size_wh)`` gives a frame's intrinsics at its size. Streamed: ``batch_size``
    frames at a time.

    Returns:
        ``(fits, net_hw)``: the fit per frame name and the size they were measured at.
    """
    dev = resolve_device(device)
    net, cfg = load_depth_model(checkpoint, dev, use_ema)
    net_hw = (cfg.height, cfg.width)
    travel_cam = travel.direction_cam
    fits: dict[str, ground.GroundFit] = {}
    pending: list[tuple[str, np.ndarray, np.ndarray]] = []

    def flush() -> None:
        imgs = torch.from_numpy(np.stack([p[1] for p in pending]).astype(np.float32) / 255.0).to(dev)
        for (name, _, K_net), d in zip(pending, depth_from_images(net, imgs).cpu().numpy()):
            fits[name] = ground.camera_height(d[0], K_net, travel_cam=travel_cam)
        pending.clear()

    for name, frame, size_wh in _frames_at_net_size(source, split_frames, every, max_frames, net_hw):
        if name in fits or any(p[0] == name for p in pending):
            raise ValueError(f"two frames of the input are named {name!r}; rename one")
        pending.append((name, frame, scale_intrinsics(K_for(size_wh), size_wh, (net_hw[1], net_hw[0]))))
        if len(pending) == batch_size:
            flush()
    if pending:
        flush()
    return fits, net_hw


def write_trajectory(
    out: str | os.PathLike,
    traj: np.ndarray,
    names: Sequence[str],
    fmt: str = "kitti",
    fps: float = DEFAULT_FPS,
    meta: dict | None = None,
    scale_note: str = SCALE_NOTE,
) -> list[Path]:
    """Write a trajectory atomically as KITTI (plus the sidecar ``<out>.json``) or TUM.

    ``scale_note`` says what the translations' unit is (default: up to scale).

    Returns:
        The files written (the trajectory first).
    """

    if fmt not in POSE_FORMATS:
        raise ValueError(f"--format must be one of {', '.join(POSE_FORMATS)}, got {fmt!r}")
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"--fps must be a finite number > 0, got {fps}")
    if len(names) != len(traj):
        raise ValueError(f"{len(names)} frame names for {len(traj)} poses")
    out = Path(out)
    if out.is_dir():
        raise IsADirectoryError(f"--out {out} is a folder; give a file name such as traj.txt")
    out.parent.mkdir(parents=True, exist_ok=True)
    doc = {
        "format": fmt,
        "convention": CONVENTION_NOTE,
        "scale": scale_note,
        "pairs": PAIR_NOTE,
        "fps": fps,
        "frames": list(names),
        **(meta or {}),
    }
    if fmt == "tum":
        comments = [
            f"sfmdepth poses: {CONVENTION_NOTE}",
            f"scale: {scale_note}",
            f"pairs: {PAIR_NOTE}",
            f"timestamp = frame index / fps, fps = {fps:g}; {len(names)} frames, first {names[0]}, last {names[-1]}",
            *(f"{k}: {v}" for k, v in (meta or {}).items()),
            "timestamp tx ty tz qx qy qz qw",
        ]
        return [write_text_atomic(out, format_tum(traj, fps, comments))]
    sidecar = out.with_name(out.name + ".json")
    return [
        write_text_atomic(out, format_kitti(traj)),
        write_text_atomic(sidecar, json.dumps(doc, indent=1) + "\n"),
    ]


def poses(
    checkpoint: str | os.PathLike,
    out: str | os.PathLike,
    source: str | os.PathLike | None = None,
    data_root: str | os.PathLike | None = None,
    split_file: str | os.PathLike | None = None,
    fmt: str = "kitti",
    fps: float | None = None,
    device: str = "auto",
    batch_size: int = 8,
    use_ema: bool = True,
    every: int = 1,
    max_frames: int | None = None,
    camera_height: float | None = None,
    intrinsics: str | os.PathLike | None = None,
    camera: int = 2,
    speed_from: str | os.PathLike | None = None,
    speed: float | None = None,
) -> list[Path]:
    """``sfmdepth poses``: predict a trajectory and write it (see :func:`predict_trajectory`).

    With ``camera_height`` (metres above the road) the translations are in metres (module docs);
    ``intrinsics`` (a JSON or a KITTI calibration, ``camera`` its camera) is then needed, except
    with ``data_root`` and ``split_file``, whose drive's ``calib_cam_to_cam.txt`` is the default.
    With ``speed_from`` (a KITTI OXTS folder or a ``time_s,speed_mps`` CSV) or ``speed`` (m/s)
    they are in metres from the distance driven (:mod:`sfmdepth.speed_scale`; the frame times
    from the OXTS records, a KITTI ``timestamps.txt`` beside the frames, or ``fps``). The sidecar
    (KITTI format) gets ``metric_scale``: the fields of ``depth_scale.json``. ``fps`` (None:
    :data:`DEFAULT_FPS`) also gives the TUM timestamps.

    Raises:
        GroundNotFoundError: ``camera_height`` and no frame shows the ground (nothing is written).
        TooFewMovingPairsError: a speed, and the camera moves in too few pairs of frames.
    """
    # Format, fps and the speed are checked before the net runs.
    if fmt not in POSE_FORMATS:
        raise ValueError(f"--format must be one of {', '.join(POSE_FORMATS)}, got {fmt!r}")
    if fps is not None and not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"--fps must be a finite number > 0, got {fps}")
    scales = [f for f, v in (("--camera-height", camera_height), ("--speed-from", speed_from), ("--speed", speed))
              if v is not None]  # fmt: skip
    if len(scales) > 1:
        raise ValueError(f"{' and '.join(scales)} are {len(scales)} scales; give one")
    known_speed = read_speed(speed_from, speed) if scales and scales[0] != "--camera-height" else None
    K_for: Callable[[tuple[int, int]], np.ndarray] | None = None
    if camera_height is not None:
        if intrinsics is None and split_file is not None and data_root is not None:
            first = read_split(split_file)[0]
            intrinsics, camera = first.calib_path(data_root), first.camera
        check_camera_height(camera_height, intrinsics)
        K_for = read_intrinsics(Path(intrinsics), camera)  # type: ignore[arg-type]

    names, prev_mats, next_mats = predict_triplet_motions(
        checkpoint, source, data_root, split_file, device, batch_size, use_ema, every, max_frames
    )
    traj = trajectory_from_motions(motions_from_triplets(prev_mats, next_mats))
    agreement = step_agreement(prev_mats, next_mats)
    meta = {
        "checkpoint": str(Path(checkpoint).resolve()),
        "weights": "ema" if use_ema else "raw",
        "step_agreement": agreement,
    }
    scale_note = SCALE_NOTE
    if camera_height is not None:
        # The road planes hold the trajectory's direction of travel, as fit's (module docs).
        travel = ground.travel_direction(traj)
        split_frames = frames_from_split(data_root, split_file) if split_file is not None else None  # type: ignore[arg-type]
        fits, net_hw = road_fits(
            checkpoint,
            source,
            split_frames,
            every,
            max_frames,
            K_for,
            travel,
            device,
            batch_size,
            use_ema,  # type: ignore[arg-type]
        )
        if list(fits) != names:
            raise ValueError(f"the input {source} gave other frames on its second reading; it changed while being read")
        factors, doc, depth_note = metric_scale_doc(fits, float(camera_height), "clip", net_hw)
        doc["travel"] = travel.to_dict()
        traj = traj.copy()
        traj[:, :3, 3] *= factors[names[0]]  # one clip scale: every frame's factor is the same
        scale_note = f"translations in {depth_note} (the depth net's clip scale, as infer --camera-height)"
        if fmt == "kitti":  # the sidecar; a TUM file's header has the scale note
            meta["metric_scale"] = doc
    if known_speed is not None:
        if split_file is not None:  # a split's frames are named by frame number: their place in the drive
            indices = [int(n) for n in names]
            stamps = read_split(split_file)[0].image_path(data_root).parent.parent / TIMESTAMPS  # type: ignore[arg-type]
        else:
            indices = [k * every for k in range(len(names))]
            stamps = Path(source).parent / TIMESTAMPS if Path(source).is_dir() else None  # type: ignore[arg-type]
        known_speed, times, how = frame_times(known_speed, names, indices, fps, stamps)
        doc = speed_scale_doc(known_speed, names, times, translation_norms(traj), how)
        traj = traj.copy()
        traj[:, :3, 3] *= doc["clip_scale"]
        scale_note = f"translations in {speed_note(doc)}"
        if fmt == "kitti":
            meta["metric_scale"] = doc
    # Metres from the road are the depth's: the steps' disagreement is in the length. A speed's scale
    # is fitted to the averaged steps themselves, so it is not.
    warning = agreement_warning(agreement) if camera_height is not None else None
    if warning is not None:
        meta["step_agreement"] = {**agreement, "warning": warning}  # type: ignore[dict-item]
        print(f"sfmdepth: warning: poses --camera-height: {warning}", file=sys.stderr)
    return write_trajectory(out, traj, names, fmt, DEFAULT_FPS if fps is None else fps, meta, scale_note)
