"""Scoring predictions for the demo and the studies: the kitti-eval call, metric names,
region rows, and the two reference predictions (constant depth, true depth).

``kitti-eval`` (``warpcore.kitti.evaluate``) is the single source of the protocol (docs/design.md
"Evaluation"); this module only chooses its inputs and names its outputs. Where the data holds
moving-object masks (``<drive>/moving_0X/data/<frame>.png``, written by ``sfmdepth synth``), every
report also carries the seven metrics on the moving and on the static pixels, with the median
scale of each frame computed once on all its pixels (``kitti-eval eval --regions``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional

import numpy as np
import warpcore.kitti

from .data.image_io import save_npy_atomic
from .data.kitti import read_split

#: The seven metrics of every KITTI depth table, in the monodepth2 order.
METRICS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
#: Their column headers.
LABELS = {
    "abs_rel": "AbsRel",
    "sq_rel": "SqRel",
    "rmse": "RMSE",
    "rmse_log": "RMSElog",
    "a1": "δ<1.25",
    "a2": "δ<1.25²",
    "a3": "δ<1.25³",
}
#: The regions of ``kitti-eval eval --regions``: pixels inside the moving-object masks, and outside.
REGIONS = ("moving", "static")
#: Per region, beside the seven metrics: the mean over frames of the median of prediction / truth
#: on the region's pixels (> 1: predicted too far, < 1: too near).
RATIO = "pred_over_gt"
#: Folder of a camera's moving-object masks inside a drive, by split side.
MASK_DIRS = {"l": "moving_02", "r": "moving_03"}


def region_key(region: str, metric: str) -> str:
    """The flat name of a region's metric, e.g. ``"moving/abs_rel"``."""
    return f"{region}/{metric}"


#: Every flat key a report with regions adds.
REGION_KEYS = tuple(region_key(r, k) for r in REGIONS for k in (*METRICS, RATIO))


def mask_path(data_root: Path, drive: str, frame: int, side: str) -> Path:
    """The moving-object mask of one split line (uint16 PNG, instance ids, 0 = static)."""
    return Path(data_root) / drive / MASK_DIRS[side] / "data" / f"{frame:010d}.png"


def regions_root(data_root: Path, split: Path) -> Optional[Path]:
    """``data_root`` when every line of ``split`` has a moving-object mask there, ``None`` when none has.

    Raises:
        ValueError: some lines have a mask and others do not (a half-written data set), naming
            the first line without one.
    """
    entries = read_split(split)
    have = [mask_path(data_root, e.drive, e.frame, e.side).is_file() for e in entries]
    if not any(have):
        return None
    if not all(have):
        e = entries[have.index(False)]
        raise ValueError(
            f"{split}: {sum(have)} of {len(have)} lines have a moving-object mask under {data_root}, "
            f"but {e.drive} {e.frame} {e.side} has none ({mask_path(data_root, e.drive, e.frame, e.side)})"
        )
    return Path(data_root)


def kitti_eval(pred_dir: Path, data_root: Path, split: Path, regions: Optional[Path] = None) -> dict[str, Any]:
    """kitti-eval of a folder of depth predictions (``000000.npy`` … in split order) against the
    LiDAR ground truth of ``data_root`` (median scaling, Garg crop, 80 m cap); region rows when
    ``regions`` (a root holding the masks) is given. Returns the report of ``kitti-eval --json``."""
    kwargs: dict[str, Any] = {"split": split, "pred_kind": "depth"}
    if regions is not None:
        kwargs["regions"] = regions
    return warpcore.kitti.evaluate(pred_dir, data_root, **kwargs)


def frames_as_predictions(depth_dir: Path, split: Path, out_dir: Path) -> int:
    """The depth files of ``sfmdepth infer`` / ``fit`` (``<frame:010d>_depth.npy``, KITTI frame
    names) of the frames a split lists, as kitti-eval's prediction folder (``000000.npy`` … in
    split order); returns the number of lines.

    Raises:
        FileNotFoundError: a split line whose frame has no depth file (named).
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    entries = read_split(split)
    for i, e in enumerate(entries):
        src = Path(depth_dir) / f"{e.frame:010d}_depth.npy"
        if not src.is_file():
            raise FileNotFoundError(f"{split} line {e.line_no} ({e.drive} {e.frame}): no depth file {src}")
        save_npy_atomic(out_dir / f"{i:06d}.npy", np.load(src))
    return len(entries)


def flat_metrics(report: dict[str, Any]) -> dict[str, float]:
    """The seven metrics of a report and, when it has regions, :data:`REGION_KEYS`.

    A region without any pixel in the split has no value (the key is absent).
    """
    out = {k: float(report[k]) for k in METRICS}
    for region, values in (report.get("regions") or {}).items():
        if region not in REGIONS or not isinstance(values, dict) or not values.get("frames"):
            continue
        for k in (*METRICS, RATIO):
            if values.get(k) is not None:
                out[region_key(region, k)] = float(values[k])
    return out


def write_constant(pred_like: Path, out_dir: Path) -> None:
    """A constant map of each prediction's shape: after median scaling it predicts each frame's
    median true depth everywhere (the floor any model has to beat)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    for p in sorted(Path(pred_like).glob("*.npy")):
        save_npy_atomic(out_dir / p.name, np.ones_like(np.load(p)))


def write_true_depth(data_root: Path, split: Path, out_dir: Path) -> bool:
    """The generator's true dense depth (``depth_02/data/*.npy``) as predictions (the ceiling that
    the LiDAR sampling allows); False when the data has none."""
    out_dir.mkdir(parents=True, exist_ok=True)
    for i, e in enumerate(read_split(split)):
        cam = "02" if e.side == "l" else "03"
        p = Path(data_root) / e.drive / f"depth_{cam}" / "data" / f"{e.frame:010d}.npy"
        if not p.is_file():
            return False
        save_npy_atomic(out_dir / f"{i:06d}.npy", np.load(p).astype(np.float32))
    return True


def format_table(rows: list[tuple[str, dict[str, Any]]]) -> str:
    """The monodepth2-style metric table, one row per model; a region table below it when the
    reports have regions (AbsRel and δ<1.25 on moving and static pixels, and the moving pixels'
    median prediction / truth)."""
    width = max(len(name) for name, _ in rows) + 2
    headers = ("AbsRel", "SqRel", "RMSE", "RMSElog", "d<1.25", "d<1.25^2", "d<1.25^3")
    lines = [" " * width + "".join(f"{h:>10}" for h in headers)]
    for name, report in rows:
        lines.append(f"{name:<{width}}" + "".join(f"{report[k]:>10.4f}" for k in METRICS))
    flat = [(name, flat_metrics(report)) for name, report in rows]
    if any(region_key("moving", "abs_rel") in f for _, f in flat):
        cols = [
            ("moving AbsRel", region_key("moving", "abs_rel")),
            ("static AbsRel", region_key("static", "abs_rel")),
            ("moving d<1.25", region_key("moving", "a1")),
            ("static d<1.25", region_key("static", "a1")),
            ("moving pred/true", region_key("moving", RATIO)),
        ]
        lines += ["", " " * width + "".join(f"{h:>18}" for h, _ in cols)]
        for name, f in flat:
            cells = "".join(f"{f[k]:>18.4f}" if k in f else f"{'–':>18}" for _, k in cols)
            lines.append(f"{name:<{width}}" + cells)
    return "\n".join(lines)
