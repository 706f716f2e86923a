"""Metres from a known speed: ``poses --speed-from / --speed`` and ``fit --speed-from / --speed``
(docs/design.md "Depth in metres").

The pose net's translations are in the units of the net's depth (the two are trained together),
so one known length per clip puts both in metres. A speed gives one per pair of frames:

    d_k = ∫ v(t) dt over [t_k, t_k+1]   (trapezoid of the speed's samples, metres)
    s_k = d_k / |t_k|                   (|t_k|: the net's translation between the two frames)
    s   = median_k s_k                  over the pairs where the camera moves

A pair moves when its mean speed ``d_k / (t_k+1 − t_k) ≥`` :data:`MIN_MOVING_SPEED_MPS` and
``|t_k| >`` :data:`MIN_NET_TRANSLATION`: a standing car carries no scale (0 / 0), and a creeping
one's few centimetres are below what the net resolves. A speed, not a distance, so that the rule
does not depend on the frame rate (a 30 fps clip at 30 km/h moves 0.28 m a frame). Fewer than
:data:`MIN_MOVING_PAIRS` moving pairs is a :class:`TooFewMovingPairsError`.

The speed comes from one of:

* a KITTI OXTS folder (``data/<n:010d>.txt``, 30 numbers a line, ``timestamps.txt``): the
  horizontal speed ``hypot(vf, vl)`` (fields 8 and 9, parallel to the earth's surface; the upward
  ``vu`` adds < 0.1 % on a road and is the noisiest). Frame ``n`` (named by its KITTI number) is at
  record ``n``'s time (a ``_sync`` drive has one record per frame); a pair integrates every record
  between its frames (``--every`` skips records, not distance).
* a CSV whose first line is ``time_s,speed_mps``, linear between its rows; its time 0 is the first
  frame given. The frame times: a KITTI ``timestamps.txt`` beside the frames (``image_0X/`` of
  ``image_0X/data/``, frames named by number) where there is one, else frame ``i`` of the input
  (frames skipped by ``--every`` counted) at ``i / fps``.
* ``--speed V`` (m/s, constant), with the frame times of the CSV case.

A file's problem is a :class:`SpeedFileError` (a ``ValueError``) naming the file, line and value.
"""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .geometry.ground import median_and_spread

#: A pair moves at this mean speed or more, m/s: walking pace (3.6 km/h; 0.1 m a frame at KITTI's
#: 10 fps), far above the OXTS speed of a standing car (a few cm/s in drive 0013's records).
MIN_MOVING_SPEED_MPS = 1.0
#: A translation of the net at or below this (the net's units) is "standing": no scale from it.
MIN_NET_TRANSLATION = 1e-6
#: The clip scale needs at least this many moving pairs (a median of fewer is one pair's noise).
MIN_MOVING_PAIRS = 3
OXTS_FIELDS = 30
#: 0-based fields of an OXTS line: forward and leftward velocity, m/s (oxts/dataformat.txt).
OXTS_VF, OXTS_VL = 8, 9
CSV_HEADER = ("time_s", "speed_mps")
TIMESTAMPS = "timestamps.txt"


class SpeedFileError(ValueError):
    """A speed or timestamp file that cannot be read: the file, the line and the value are named."""


class TooFewMovingPairsError(ValueError):
    """Fewer than :data:`MIN_MOVING_PAIRS` pairs of frames in which the camera moves."""


@dataclass(frozen=True)
class Speed:
    """A speed over time: samples ``(times_s, speeds_mps)``, linear between them, or a constant."""

    kind: str  # "oxts", "csv" or "constant"
    source: str  # for the record and the messages
    path: Path | None = None
    times_s: np.ndarray | None = None  # None: the constant ``constant_mps`` (or OXTS not read yet)
    speeds_mps: np.ndarray | None = None
    constant_mps: float | None = None
    frame_times_s: np.ndarray | None = None  # OXTS: the time of each record (= of frame n)

    def distance_m(self, t0: float, t1: float) -> float:
        """``∫ v dt`` over ``[t0, t1]`` (exact for the piecewise-linear speed: a trapezoid)."""
        if self.constant_mps is not None:
            return self.constant_mps * (t1 - t0)
        t, v = self.times_s, self.speeds_mps
        inside = (t > t0) & (t < t1)
        ts = np.concatenate([[t0], t[inside], [t1]])  # type: ignore[index]
        vs = np.interp(ts, t, v)  # type: ignore[arg-type]
        return float(np.sum(0.5 * (vs[1:] + vs[:-1]) * np.diff(ts)))


def _number(text: str, where: str, what: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise SpeedFileError(f"{where}: {what} is {text!r}, not a number") from None
    if not math.isfinite(x):
        raise SpeedFileError(f"{where}: {what} is {text!r}, not a finite number")
    return x


def read_timestamps(path: Path) -> np.ndarray:
    """A KITTI ``timestamps.txt`` (``YYYY-MM-DD HH:MM:SS.fffffffff`` a line) as seconds after its
    first line, float64; times must increase."""
    if not path.is_file():
        raise SpeedFileError(f"{path}: no such file (KITTI timestamps, one a line)")
    ns: list[int] = []
    for no, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
        text = line.strip()
        whole, _, frac = text.partition(".")
        try:
            t = dt.datetime.strptime(whole, "%Y-%m-%d %H:%M:%S").replace(tzinfo=dt.timezone.utc)
            if frac and not frac.isdigit():
                raise ValueError
        except ValueError:
            raise SpeedFileError(f"{path} line {no}: {text!r} is not a time 'YYYY-MM-DD HH:MM:SS.fffffffff'") from None
        ns.append(int(t.timestamp()) * 10**9 + int((frac + "0" * 9)[:9] or 0))
        if len(ns) > 1 and ns[-1] <= ns[-2]:
            raise SpeedFileError(f"{path} line {no}: {text!r} is not after line {no - 1}; times must increase")
    if not ns:
        raise SpeedFileError(f"{path}: no timestamps")
    return (np.array(ns, dtype=np.int64) - ns[0]) / 1e9


def frame_number(name: str, what: str) -> int:
    """The KITTI frame number a frame's name is (``0000000042``)."""
    if not name.isdigit():
        raise SpeedFileError(f"{what}: frame {name!r} is not named by its frame number (e.g. 0000000042)")
    return int(name)


def read_oxts(folder: Path, names: Sequence[str]) -> Speed:
    """The horizontal speed of a KITTI OXTS folder from the first to the last frame of ``names``
    (each a KITTI frame number), every record between them read."""
    stamps = read_timestamps(folder / TIMESTAMPS)
    numbers = [frame_number(n, str(folder)) for n in names]
    first, last = min(numbers), max(numbers)
    if last >= len(stamps):
        raise SpeedFileError(f"{folder / TIMESTAMPS}: {len(stamps)} lines, no time for frame {last}")
    speeds = []
    for n in range(first, last + 1):
        path = folder / "data" / f"{n:010d}.txt"
        if not path.is_file():
            raise SpeedFileError(f"{path}: no such file (the OXTS record of frame {n})")
        lines = [ln for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
        fields = lines[0].split() if lines else []
        if len(fields) != OXTS_FIELDS:
            raise SpeedFileError(f"{path} line 1: {len(fields)} fields, an OXTS record has {OXTS_FIELDS}")
        vf = _number(fields[OXTS_VF], f"{path} line 1", f"field {OXTS_VF} (vf, m/s)")
        vl = _number(fields[OXTS_VL], f"{path} line 1", f"field {OXTS_VL} (vl, m/s)")
        speeds.append(math.hypot(vf, vl))
    times = stamps[first : last + 1]
    return Speed("oxts", f"OXTS {folder}", folder, times, np.array(speeds), frame_times_s=stamps)


def read_speed_csv(path: Path) -> Speed:
    """A CSV ``time_s,speed_mps``: times increasing, speeds finite and ≥ 0, at least two rows."""
    if not path.is_file():
        raise SpeedFileError(f"{path}: no such file")
    rows = [(no, ln) for no, ln in enumerate(path.read_text(errors="replace").splitlines(), 1) if ln.strip()]
    if not rows or tuple(c.strip() for c in rows[0][1].split(",")) != CSV_HEADER:
        got = rows[0][1].strip() if rows else "(empty)"
        raise SpeedFileError(f"{path} line {rows[0][0] if rows else 1}: the header must be "
                             f"'{','.join(CSV_HEADER)}', got {got!r}")  # fmt: skip
    times, speeds = [], []
    for no, line in rows[1:]:
        cells = line.split(",")
        where = f"{path} line {no}"
        if len(cells) != 2:
            raise SpeedFileError(f"{where}: {line.strip()!r} has {len(cells)} fields, not 2 (time_s,speed_mps)")
        t = _number(cells[0].strip(), where, "time_s")
        v = _number(cells[1].strip(), where, "speed_mps")
        if v < 0:
            raise SpeedFileError(f"{where}: speed_mps is {v:g}, a speed is >= 0")
        if times and t <= times[-1]:
            raise SpeedFileError(f"{where}: time_s {t:g} is not after {times[-1]:g}; times must increase")
        times.append(t)
        speeds.append(v)
    if len(times) < 2:
        raise SpeedFileError(f"{path}: {len(times)} row(s) under the header; a speed over time needs at least 2")
    return Speed("csv", f"CSV {path}", path, np.array(times), np.array(speeds))


def read_speed(speed_from: str | Path | None, speed: float | None) -> Speed:
    """The speed of ``--speed-from PATH`` (an OXTS folder or a CSV) or ``--speed V`` (m/s > 0; one
    of them). An OXTS folder's records are read by :func:`frame_times`, which knows the frames."""
    if (speed_from is None) == (speed is None):
        raise ValueError("give one speed: --speed-from PATH or --speed V")
    if speed is not None:
        if isinstance(speed, bool) or not (math.isfinite(speed) and speed > 0):
            raise ValueError(f"--speed must be a finite speed in m/s > 0, got {speed!r}")
        return Speed("constant", f"--speed {speed:g} m/s", constant_mps=float(speed))
    path = Path(speed_from)  # type: ignore[arg-type]
    if path.is_dir():
        if not (path / "data").is_dir():
            raise SpeedFileError(f"--speed-from {path}: a folder must be KITTI OXTS (data/*.txt, timestamps.txt)")
        return Speed("oxts", f"OXTS {path}", path, frame_times_s=read_timestamps(path / TIMESTAMPS))
    return read_speed_csv(path)


def frame_times(
    speed: Speed, names: Sequence[str], indices: Sequence[int], fps: float | None, timestamps: Path | None
) -> tuple[Speed, np.ndarray, str]:
    """The frames' times in the speed's clock (module docs): ``(speed, times_s, how)``; an OXTS
    speed comes back with its records read.

    Args:
        names: the frames, in order; ``indices``: each one's place in the input (``--every``
            counted), for ``fps``; ``timestamps``: a KITTI ``timestamps.txt`` beside them, or None.
    """
    if speed.kind == "oxts":
        speed = read_oxts(speed.path, names)  # type: ignore[arg-type]
        t = speed.frame_times_s[[frame_number(n, speed.source) for n in names]]  # type: ignore[index]
        how = "the OXTS record of each frame (its frame number)"
    elif timestamps is not None and timestamps.is_file() and all(n.isdigit() for n in names):
        stamps = read_timestamps(timestamps)
        numbers = [int(n) for n in names]
        if max(numbers) >= len(stamps):
            raise SpeedFileError(f"{timestamps}: {len(stamps)} lines, no time for frame {max(numbers)}")
        t = stamps[numbers] - stamps[numbers[0]]
        how = f"{timestamps}, from the first frame"
    elif fps is None:
        raise ValueError("the speed's time needs the frames' times: give --fps (frame i at i / fps; KITTI raw: 10)")
    else:  # fps: checked by the commands
        t = (np.asarray(indices, dtype=np.float64) - indices[0]) / fps
        how = f"frame i at i / fps, fps = {fps:g}"
    if speed.kind == "csv":
        lo, hi = speed.times_s[0], speed.times_s[-1]
        for name, ti in zip(names, t):
            if not lo <= ti <= hi:
                raise SpeedFileError(f"{speed.path}: frame {name} at {ti:g} s is outside the CSV's "
                                     f"times {lo:g} to {hi:g} s")  # fmt: skip
    return speed, np.asarray(t, dtype=np.float64), how


def translation_norms(traj: np.ndarray) -> np.ndarray:
    """``|t_k|`` of consecutive camera-to-world poses ``(N, 4, 4)``: the camera centres' distance (= |t| of T_{k+1←k})."""
    return np.linalg.norm(np.diff(np.asarray(traj)[:, :3, 3], axis=0), axis=1)


def speed_scale_doc(
    speed: Speed, names: Sequence[str], times_s: np.ndarray, norms: np.ndarray, how: str
) -> dict[str, Any]:
    """The clip scale (module docs) and its record (``metric_scale`` of ``poses``, ``depth_scale.json``
    of ``fit``); ``norms[k]``: the net's ``|t|`` from ``names[k]`` to ``names[k+1]``.

    Raises:
        TooFewMovingPairsError: fewer than :data:`MIN_MOVING_PAIRS` pairs move (the numbers named).
    """
    if len(norms) != len(names) - 1 or len(times_s) != len(names):
        raise ValueError(f"{len(names)} frames, {len(times_s)} times and {len(norms)} pair translations")
    pairs, scales, used = [], {}, set()
    for k, t_norm in enumerate(norms):
        d = speed.distance_m(float(times_s[k]), float(times_s[k + 1]))
        fast = d >= MIN_MOVING_SPEED_MPS * float(times_s[k + 1] - times_s[k])
        moving = bool(fast and t_norm > MIN_NET_TRANSLATION)
        key = f"{names[k]}-{names[k + 1]}"
        if moving:
            scales[key] = d / float(t_norm)
            used.update((k, k + 1))
        pairs.append({"pair": key, "distance_m": d, "translation": float(t_norm), "fast": bool(fast), "moving": moving})
    if len(scales) < MIN_MOVING_PAIRS:
        fast = sum(p["fast"] for p in pairs)
        raise TooFewMovingPairsError(
            f"{speed.source}: the camera moves in {len(scales)} of {len(pairs)} pairs of frames ({fast} at >= "
            f"{MIN_MOVING_SPEED_MPS:g} m/s by the speed, {int(np.sum(norms > MIN_NET_TRANSLATION))} have a net "
            f"translation > {MIN_NET_TRANSLATION:g}); the clip scale needs {MIN_MOVING_PAIRS}: a standing camera "
            "carries no scale"
        )
    s = np.array(list(scales.values()))
    clip, spread = median_and_spread(s)
    return {
        "scale": "speed",
        "method": (
            "per pair of consecutive frames, the distance the speed covers (trapezoid of the speed over the "
            "pair's time) over the pose net's translation |t| gives s_k = distance_m / |t|; the clip scale is the "
            f"median of s_k over the pairs that move (mean speed >= {MIN_MOVING_SPEED_MPS:g} m/s, |t| > "
            f"{MIN_NET_TRANSLATION:g}) (docs/design.md 'Depth in metres')"
        ),
        "speed_source": speed.source,
        "frame_times": how,
        "min_speed_mps": MIN_MOVING_SPEED_MPS,
        "pairs": pairs,
        "scales": scales,
        "pairs_used": list(scales),
        "frames_used": [names[i] for i in sorted(used)],
        "clip_scale": clip,
        "spread": spread,
        "scale_min": float(s.min()),
        "scale_max": float(s.max()),
        "distance_m": float(sum(p["distance_m"] for p in pairs)),
        "units": {"translation": "the net's units", "scales": "metres per unit of the net (depth and translation)"},
    }


def speed_note(doc: dict[str, Any]) -> str:
    """A one-line account of a clip scale from a speed."""
    return (
        f"metres, from the speed ({doc['speed_source']}): clip scale {doc['clip_scale']:.6g} (+/- "
        f"{100 * doc['spread']:.1f} % over {len(doc['pairs_used'])} of {len(doc['pairs'])} pairs of frames)"
    )
