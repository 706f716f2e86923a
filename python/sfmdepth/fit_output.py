"""What ``sfmdepth fit`` writes and says after training, besides ``infer``'s depth files: the
frames' names, the per-pixel confidence maps (``--format conf``), the confidence report, and the
clip scale of ``--speed-from`` / ``--speed`` (docs/design.md "Fitting a clip", "Depth in metres")."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any, Optional

import numpy as np
import torch
from PIL import Image

from .data.folder import VideoFolderDataset
from .distributed import resolve_device
from .files import write_atomic, write_text_atomic
from .fit_folder import CONF_SUFFIX
from .geometry import resize_bilinear
from .poses import load_pose_model, trajectory_from_frames
from .predict import SCALE_FILE
from .speed_scale import TIMESTAMPS, frame_times, read_speed, speed_note, speed_scale_doc, translation_norms

#: A frame below this confidence is named in the output: on the real clips the confidence of
#: well-fitted frames is (docs/studies.md "Fitting a clip") well above it.
LOW_CONFIDENCE = 0.3


def frame_names(dataset: VideoFolderDataset) -> list[str]:
    """The names ``infer`` gives the frames (a folder's file stems, a video's ``frame_NNNNNN``)."""
    files = dataset.files
    return [p.stem for p in files] if files else [f"frame_{i:06d}" for i in range(dataset.num_frames)]


def ground_bound_record(depth_dir: Path) -> dict[str, Any]:
    """``fit.json``'s ``ground_bound_result``: the median and largest share per frame of pixels
    that were far beyond the road plane (``ground.FAR_BEYOND_PLANE``) before the bound, the frames
    whose ground was hidden (bounded by a neighbour's plane) and those left unbounded
    (``infer --ground-bound``'s record in ``depth_scale.json``)."""
    doc = json.loads((depth_dir / SCALE_FILE).read_text())["ground_bound"]
    shares = list(doc["beyond_share"].values())
    return {
        "frames_bounded": len(shares),
        "beyond_share_median": float(np.median(shares)) if shares else None,
        "beyond_share_max": max(shares) if shares else None,
        "frames_without_ground": sorted(doc["frames_without_ground"]),
        "frames_not_bounded": doc["frames_not_bounded"],
        **({"contact_lowered_share_median": _median(doc["contact"]["lowered_share"])} if "contact" in doc else {}),
    }


def _median(shares: dict[str, float]) -> float | None:
    return float(np.median(list(shares.values()))) if shares else None


def report_ground_bound(summary: dict[str, Any]) -> None:
    """The bound in words; the frames where it could not act on their own road are named."""
    hidden, unbounded = summary["frames_without_ground"], summary["frames_not_bounded"]
    if summary["frames_bounded"]:
        print(
            f"sfmdepth fit: the road plane bounds the depth of {summary['frames_bounded']} frames (a median "
            f"{100 * summary['beyond_share_median']:.1f} % of their pixels were far beyond it)",
            file=sys.stderr,
        )
    if summary.get("contact_lowered_share_median") is not None:
        print(
            "sfmdepth fit: what the fitted motion cannot explain stands on the road: a median "
            f"{100 * summary['contact_lowered_share_median']:.1f} % of each frame's pixels brought to the road "
            "depth at their foot (the contact bound; --no-contact-bound off)",
            file=sys.stderr,
        )
    if hidden:
        print(
            f"sfmdepth fit: the road is hidden in {len(hidden)} frames ({_shown(hidden)}): they are bounded by the "
            "plane of the nearest frame that shows it" + ("" if not unbounded else "; where none does, not at all"),
            file=sys.stderr,
        )


def _shown(names: list[str]) -> str:
    return ", ".join(names[:5]) + (" …" if len(names) > 5 else "")


def report_confidence(record: dict[str, Any], names: list[str]) -> None:
    """The fit's self-check in words: the median confidence, and the frames that fall well below it."""
    conf = record["confidence"]
    if conf["median"] is None:
        return
    low = [r for r in conf["per_frame"] if r["confidence"] is not None and r["confidence"] < LOW_CONFIDENCE]
    print(
        f"sfmdepth fit: confidence (share of pixels the fitted depth and motion explain better than no motion): "
        f"median {conf['median']:.2f}, lowest {conf['min']:.2f} (frame {names[conf['frame_of_min']]})",
        file=sys.stderr,
    )
    if low:
        print(
            f"sfmdepth fit: warning: {len(low)} of {len(names)} frames have a confidence below {LOW_CONFIDENCE:g} "
            f"(e.g. {', '.join(names[r['frame']] for r in low[:5])}): their depth is not checked by the video "
            "(a standing camera, traffic moving with the camera, little texture); treat it with care",
            file=sys.stderr,
        )


def write_confidence_maps(folder: Path, names: list[str], maps: list, dataset: VideoFolderDataset) -> None:
    """``<name>_conf.png``: the per-pixel confidence (``fit_confidence``) as 8-bit grey (255 = 1) at the
    frames' size; all black for a frame without two neighbours (no check)."""
    w, h = dataset.full_size
    for name, conf in zip(names, maps):
        if conf is None:
            conf = np.zeros((dataset.height, dataset.width), np.float32)
        full = resize_bilinear(torch.from_numpy(conf)[None, None], h, w)[0, 0].clamp(0.0, 1.0).numpy()
        grey = Image.fromarray(np.round(full * 255.0).astype(np.uint8))
        write_atomic(folder / f"{name}{CONF_SUFFIX}", lambda f, grey=grey: grey.save(f, format="PNG"))


# --------------------------------------------------------------------------------- metres from a speed
def speed_record(speed_from: Optional[str], speed: Optional[float], fps: Optional[float]) -> dict[str, Any]:
    """``fit.json``'s ``speed`` of ``--speed-from`` / ``--speed`` / ``--fps``, the speed checked
    (a file's problems named) before anything is written."""
    if fps is not None and not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"--fps must be a finite number > 0, got {fps}")
    read_speed(speed_from, speed)
    return {"speed_from": None if speed_from is None else str(Path(speed_from).resolve()), "speed_mps": speed,
            "fps": fps}  # fmt: skip


def _speed_times(record: dict[str, Any], dataset: VideoFolderDataset, used: list[int]) -> tuple[Any, Any, str]:
    """The speed and the used frames' times (``speed_scale.frame_times``; a frame folder's
    ``../timestamps.txt`` where there is one)."""
    names = frame_names(dataset)
    data = dataset.path
    stamps = data.parent / TIMESTAMPS if data.is_dir() else None
    speed = read_speed(record["speed_from"], record["speed_mps"])
    return frame_times(speed, [names[i] for i in used], used, record["fps"], stamps)


def check_speed(record: dict[str, Any], dataset: VideoFolderDataset, used: list[int]) -> None:
    """Before training: the speed covers the used frames, and enough pairs of them move by the
    speed (the net's translations, unknown yet, are taken as 1: only the speed's rule is checked)."""
    speed, times, how = _speed_times(record, dataset, used)
    speed_scale_doc(speed, [frame_names(dataset)[i] for i in used], times, np.ones(len(used) - 1), how)


def trajectory_of_fit(checkpoint: Path, dataset: VideoFolderDataset, used: list[int], device: str) -> np.ndarray:
    """The fit's pose net's camera-to-world trajectory ``(len(used), 4, 4)`` over the consecutive
    used frames (the triplets it was trained on): the speed's translations and the direction of
    travel (``ground.travel_direction``) both come from it."""
    dev = resolve_device(device)
    net, _ = load_pose_model(checkpoint, dev)
    return trajectory_from_frames(net, [dataset.frame_uint8(i) for i in used], dev)


def speed_scale_of_fit(
    traj: np.ndarray, dataset: VideoFolderDataset, used: list[int], record: dict[str, Any]
) -> dict[str, Any]:
    """The clip scale of the fit's pose net against the speed (``speed_scale.speed_scale_doc``):
    its translations between consecutive used frames (``traj``, :func:`trajectory_of_fit`)."""
    speed, times, how = _speed_times(record, dataset, used)
    doc = speed_scale_doc(speed, [frame_names(dataset)[i] for i in used], times, translation_norms(traj), how)
    return {**doc, "pairs_of": "consecutive frames fit trained on (frame_selection)"}


def write_speed_scale(depth_dir: Path, doc: dict[str, Any]) -> None:
    """``depth_scale.json`` of depth written with the speed's clip scale (``infer --depth-scale``
    wrote it as a factor): the speed's record, with infer's formats and its ground bound."""
    path = depth_dir / SCALE_FILE
    written = json.loads(path.read_text())
    doc = {**doc, "note": speed_note(doc), "formats": written.get("formats")}
    if "ground_bound" in written:
        doc["ground_bound"] = written["ground_bound"]
    write_text_atomic(path, json.dumps(doc, indent=1, sort_keys=True) + "\n")
