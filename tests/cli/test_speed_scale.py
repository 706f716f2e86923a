"""Metres from a known speed (issue 30 item 2): ``poses --speed-from / --speed`` and the readers
and scale of ``sfmdepth.speed_scale``.

The readers run on small OXTS folders and CSVs written here, whose speeds are chosen so that the
distances are exact sums (trapezoids of piecewise-linear speeds). The scale runs on trajectories
whose metric translations are known, divided by a known factor: the factor must come back. The
command line runs on the tiny checkpoint, on a fake pose net that returns the exact motions of a
known trajectory, and on the real OXTS of drive 0013.
"""

from __future__ import annotations

import json
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest
import torch

from sfmdepth import cli, poses
from sfmdepth import speed_scale as ss
from sfmdepth.data.image_io import save_png_atomic

DRIVE_0013 = "2011_09_26/2011_09_26_drive_0013_sync"
#: The net's units per metre of the known trajectories: the scale to recover is its inverse, 7.
UNITS_PER_M = 1 / 7


# --- files ------------------------------------------------------------------------------------


def _stamp(seconds: float) -> str:
    """A KITTI timestamp line ``seconds`` after 13:10:51 (nanoseconds written out)."""
    ns = round(seconds * 1e9)
    return f"2011-09-26 13:10:{51 + ns // 10**9:02d}.{ns % 10**9:09d}"


def _oxts(folder: Path, vf, vl=None, dt: float = 0.1) -> Path:
    """An OXTS folder: record n has forward speed ``vf[n]``, leftward ``vl[n]``, at time n · dt."""
    (folder / "data").mkdir(parents=True)
    vl = [0.0] * len(vf) if vl is None else vl
    for n, (f, left) in enumerate(zip(vf, vl)):
        fields = ["49.0", "8.4", "114.0", "0", "0", "1.8", "1.0", "1.0", str(f), str(left)] + ["0"] * 20
        (folder / "data" / f"{n:010d}.txt").write_text(" ".join(fields) + "\n")
    (folder / "timestamps.txt").write_text("".join(_stamp(n * dt) + "\n" for n in range(len(vf))))
    return folder


def _csv(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _names(n: int) -> list[str]:
    return [f"{k:010d}" for k in range(n)]


# --- the readers --------------------------------------------------------------------------------


def test_oxts_gives_the_horizontal_speed_at_the_records_times(tmp_path):
    # vf = 3, vl = 4 m/s: the horizontal speed is hypot = 5 m/s exactly; records 0.1 s apart, so each
    # pair of consecutive frames covers 0.5 m. Frames 0, 2, 4 (--every 2) cover 1.0 m a pair:
    # every record between them counts.
    folder = _oxts(tmp_path / "oxts", [3.0] * 5, [4.0] * 5)
    speed = ss.read_speed(folder, None)
    speed, t, how = ss.frame_times(speed, _names(5), range(5), None, None)
    np.testing.assert_allclose(t, [0.0, 0.1, 0.2, 0.3, 0.4], atol=1e-12)  # the timestamps, to the nanosecond
    np.testing.assert_allclose(speed.speeds_mps, 5.0)
    assert speed.distance_m(t[0], t[1]) == pytest.approx(0.5, rel=1e-12)
    every2 = ["0000000000", "0000000002", "0000000004"]
    speed2, t2, _ = ss.frame_times(ss.read_speed(folder, None), every2, [0, 2, 4], None, None)
    assert speed2.distance_m(t2[0], t2[1]) == pytest.approx(1.0, rel=1e-12)
    assert "OXTS" in how


def test_oxts_distance_is_the_trapezoid_of_the_speeds(tmp_path):
    # Speeds 0, 2, 4, 4 m/s at 0.1 s steps: the trapezoids are 0.1, 0.3, 0.4 m; frames 0 and 3
    # enclose all three: 0.8 m.
    folder = _oxts(tmp_path / "oxts", [0.0, 2.0, 4.0, 4.0])
    speed, t, _ = ss.frame_times(ss.read_speed(folder, None), _names(4), range(4), None, None)
    d = [speed.distance_m(t[k], t[k + 1]) for k in range(3)]
    np.testing.assert_allclose(d, [0.1, 0.3, 0.4], rtol=1e-9)
    assert speed.distance_m(t[0], t[3]) == pytest.approx(0.8, rel=1e-9)


def test_csv_is_interpolated_linearly_at_the_frame_times(tmp_path):
    # v(t) = 10 t between the rows (0, 0) and (1, 10): frames at 0.2 and 0.4 s (fps 5, frame 1 and 2)
    # cover ∫ 10 t dt = 5 (0.4² − 0.2²) = 0.6 m, although no row lies between them.
    path = _csv(tmp_path / "v.csv", "time_s,speed_mps\n0,0\n1,10\n")
    speed = ss.read_speed(path, None)
    speed, t, how = ss.frame_times(speed, ["a", "b", "c"], [0, 1, 2], 5.0, None)
    np.testing.assert_allclose(t, [0.0, 0.2, 0.4])
    assert speed.distance_m(t[1], t[2]) == pytest.approx(0.6, rel=1e-12)
    assert "fps = 5" in how
    # A KITTI timestamps.txt beside the frames gives their times instead (here 0.25 s apart, from
    # the first frame given, frame 2): frames 2 and 3 are at 0 and 0.25 s: 5 · 0.25² = 0.3125 m.
    stamps = tmp_path / "timestamps.txt"
    stamps.write_text("".join(_stamp(0.25 * n) + "\n" for n in range(4)))
    speed, t, how = ss.frame_times(ss.read_speed(path, None), ["0000000002", "0000000003"], [0, 1], 5.0, stamps)
    np.testing.assert_allclose(t, [0.0, 0.25], atol=1e-12)
    assert speed.distance_m(t[0], t[1]) == pytest.approx(0.3125, rel=1e-12)
    assert str(stamps) in how


def test_constant_speed_needs_the_frame_rate(tmp_path):
    # 2 m/s over frames 1/4 s apart: 0.5 m a pair. Without --fps (and no timestamps) it is refused.
    speed, t, _ = ss.frame_times(ss.read_speed(None, 2.0), ["a", "b"], [0, 1], 4.0, None)
    assert speed.distance_m(t[0], t[1]) == pytest.approx(0.5)
    with pytest.raises(ValueError, match="give --fps"):
        ss.frame_times(ss.read_speed(None, 2.0), ["a", "b"], [0, 1], None, None)


# --- the scale ------------------------------------------------------------------------------------


def _known_trajectory(distances_m, jitter: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(metric, net)`` camera-to-world trajectories driving forward (z) by ``distances_m`` per
    pair, turning a little about y; the net's is the metric one in its units (× 1/7), with
    ``jitter`` {frame: x offset in net units} added (a standing net is never exactly still)."""
    n = len(distances_m) + 1
    C = np.tile(np.eye(4), (n, 1, 1))
    heading = 0.0
    for k, d in enumerate(distances_m):
        heading += 0.02
        C[k + 1, :3, 3] = C[k, :3, 3] + d * np.array([np.sin(heading), 0.0, np.cos(heading)])
    net = C.copy()
    net[:, :3, 3] *= UNITS_PER_M
    for k, dx in (jitter or {}).items():
        net[k, 0, 3] += dx
    return C, net


def test_clip_scale_recovers_the_factor_and_ignores_standing_pairs():
    # Speeds (m/s at 10 fps): standing, standing, creeping (mean 0.25 m/s < 1 m/s), then moving. The net
    # jitters by 0.01 units while the car stands: a scale from those pairs would be 0, and from the
    # creep a fraction of 7; only the 5 moving pairs count, each exactly 7 (distance / (distance / 7)).
    v = [0.0, 0.0, 0.0, 0.5, 5.0, 10.0, 10.0, 10.0, 0.0, 0.0]
    d = [0.05 * (a + b) for a, b in zip(v, v[1:])]  # trapezoids of 0.1 s
    _, net = _known_trajectory(d, jitter={1: 0.01, 9: 0.01})
    names = _names(len(v))
    speed = ss.Speed("csv", "CSV test", None, np.arange(len(v)) / 10.0, np.array(v))
    doc = ss.speed_scale_doc(speed, names, np.arange(len(v)) / 10.0, ss.translation_norms(net), "test")
    assert doc["clip_scale"] == pytest.approx(7.0, rel=1e-12)
    assert doc["spread"] == pytest.approx(0.0, abs=1e-12)
    assert doc["pairs_used"] == [f"{names[k]}-{names[k + 1]}" for k in range(3, 8)]
    assert doc["frames_used"] == names[3:9]
    assert [p["moving"] for p in doc["pairs"]] == [False, False, False] + [True] * 5 + [False]
    assert doc["distance_m"] == pytest.approx(sum(d))


def test_too_few_moving_pairs_is_named_with_the_numbers():
    # The car starts and stops: two moving pairs (0.25 m in 0.1 s each, 2.5 m/s), two standing:
    # fewer than MIN_MOVING_PAIRS = 3.
    v = [0.0, 0.0, 0.0, 5.0, 0.0]
    d = [0.05 * (a + b) for a, b in zip(v, v[1:])]
    _, net = _known_trajectory(d)
    speed = ss.Speed("csv", "CSV v.csv", None, np.arange(5) / 10.0, np.array(v))
    with pytest.raises(ss.TooFewMovingPairsError, match=r"moves in 2 of 4 pairs .* needs 3") as exc:
        ss.speed_scale_doc(speed, _names(5), np.arange(5) / 10.0, ss.translation_norms(net), "test")
    assert isinstance(exc.value, ValueError) and "CSV v.csv" in str(exc.value)


# --- refusals ------------------------------------------------------------------------------------


def _bad_oxts(tmp_path: Path, case: str) -> tuple[Path, str]:
    folder = _oxts(tmp_path / "oxts", [5.0] * 6)
    rec = folder / "data" / "0000000002.txt"
    fields = rec.read_text().split()
    if case == "oxts_fields":
        rec.write_text(" ".join(fields[:12]) + "\n")
        return folder, f"{rec} line 1: 12 fields"
    if case == "oxts_text":
        rec.write_text(" ".join(fields[:8] + ["fast"] + fields[9:]) + "\n")
        return folder, f"{rec} line 1: field 8 (vf, m/s) is 'fast'"
    if case == "oxts_nan":
        rec.write_text(" ".join(fields[:9] + ["nan"] + fields[10:]) + "\n")
        return folder, f"{rec} line 1: field 9 (vl, m/s) is 'nan', not a finite number"
    if case == "oxts_missing":
        rec.unlink()
        return folder, f"{rec}: no such file"
    if case == "oxts_no_stamps":
        (folder / "timestamps.txt").unlink()
        return folder, f"{folder / 'timestamps.txt'}: no such file"
    if case == "oxts_stamps_back":
        lines = (folder / "timestamps.txt").read_text().splitlines()
        lines[3] = lines[1]
        (folder / "timestamps.txt").write_text("\n".join(lines) + "\n")
        return folder, f"{folder / 'timestamps.txt'} line 4: '{lines[1]}' is not after line 3"
    if case == "oxts_stamps_text":
        (folder / "timestamps.txt").write_text(_stamp(0) + "\nyesterday\n")
        return folder, f"{folder / 'timestamps.txt'} line 2: 'yesterday' is not a time"
    raise AssertionError(case)


CSV_CASES = {
    # case: (file text, the message after the CSV's path)
    "csv_header": ("time,speed\n0,1\n1,1\n", " line 1: the header must be 'time_s,speed_mps', got 'time,speed'"),
    "csv_text": ("time_s,speed_mps\n0,1\n0.5,quick\n", " line 3: speed_mps is 'quick', not a number"),
    "csv_negative": ("time_s,speed_mps\n0,1\n0.5,-2\n", " line 3: speed_mps is -2, a speed is >= 0"),
    "csv_inf": ("time_s,speed_mps\n0,inf\n1,1\n", " line 2: speed_mps is 'inf', not a finite number"),
    "csv_back": ("time_s,speed_mps\n0,1\n1,1\n0.5,1\n", " line 4: time_s 0.5 is not after 1"),
    "csv_fields": ("time_s,speed_mps\n0,1,2\n", " line 2: '0,1,2' has 3 fields"),
    # 6 frames at 10 fps end at 0.5 s; the CSV stops at 0.3 s.
    "csv_short": (
        "time_s,speed_mps\n0,1\n0.3,1\n",
        ": frame 0000000004 at 0.4 s is outside the CSV's times 0 to 0.3 s",
    ),
}


@pytest.mark.parametrize("case", ["oxts_fields", "oxts_text", "oxts_nan", "oxts_missing", "oxts_no_stamps",
                                  "oxts_stamps_back", "oxts_stamps_text", *CSV_CASES])  # fmt: skip
def test_bad_speed_files_name_the_file_line_and_value(case, tmp_path, tiny_checkpoint, capsys, one_torch_thread):
    if case in CSV_CASES:
        text, tail = CSV_CASES[case]
        path = _csv(tmp_path / "v.csv", text)
        message = f"{path}{tail}"
    else:
        path, message = _bad_oxts(tmp_path, case)
    # The function refuses with a SpeedFileError (a ValueError) …
    with pytest.raises(ss.SpeedFileError) as exc:
        speed = ss.read_speed(path, None)
        ss.frame_times(speed, _names(6), range(6), 10.0, None)
    assert message in str(exc.value)
    # … and the command line with exit 2 and the message, writing nothing.
    frames = _frames(tmp_path / "frames", 6)
    out = tmp_path / "t.txt"
    argv = ["poses", str(frames), "--checkpoint", str(tiny_checkpoint), "--device", "cpu", "--out", str(out)]
    assert cli.main([*argv, "--speed-from", str(path), "--fps", "10"]) == cli.EXIT_ERROR
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not out.exists()


def test_the_refusal_through_python_m_sfmdepth_has_no_traceback(tmp_path, tiny_checkpoint):
    # The installed entry point, as a user runs it: exit 2, one line on stderr, no traceback.
    path = _csv(tmp_path / "v.csv", "speed\n1\n")
    frames = _frames(tmp_path / "frames", 4)
    argv = ["poses", str(frames), "--checkpoint", str(tiny_checkpoint), "--out", str(tmp_path / "t.txt")]
    r = subprocess.run(
        [sys.executable, "-m", "sfmdepth", *argv, "--speed-from", str(path), "--threads", "1"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == cli.EXIT_ERROR
    assert f"sfmdepth poses: error: {path} line 1: the header must be 'time_s,speed_mps'" in r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--camera-height", "1.65", "--speed", "5"], "--camera-height and --speed are 2 scales; give one"),
        (["--camera-height", "1.65", "--speed-from", "v.csv"], "--camera-height and --speed-from are 2 scales"),
        (["--speed-from", "v.csv", "--speed", "5"], "--speed-from and --speed are 2 scales"),
        (["--speed", "-1", "--fps", "10"], "--speed must be a finite speed in m/s > 0, got -1"),
        (["--speed", "5"], "give --fps"),  # a folder of frames without timestamps.txt has no times
    ],
)
def test_speed_option_refusals(extra, message, tmp_path, tiny_checkpoint, capsys, one_torch_thread):
    frames = _frames(tmp_path / "frames", 4)
    _csv(tmp_path / "v.csv", "time_s,speed_mps\n0,1\n1,1\n")
    extra = [str(tmp_path / e) if e == "v.csv" else e for e in extra]
    argv = ["poses", str(frames), "--checkpoint", str(tiny_checkpoint), "--device", "cpu"]
    assert cli.main([*argv, "--out", str(tmp_path / "t.txt"), *extra]) == cli.EXIT_ERROR
    assert message in capsys.readouterr().err
    assert not (tmp_path / "t.txt").exists()


# --- the command line -------------------------------------------------------------------------------


def _frames(folder: Path, n: int, seed: int = 0) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    for k in range(n):
        save_png_atomic(folder / f"{k:010d}.png", rng.integers(0, 256, (3, 40, 80), dtype=np.uint8))
    return folder


def test_poses_speed_on_the_tiny_checkpoint(tmp_path, tiny_checkpoint, one_torch_thread):
    # 5 m/s at 10 fps: 0.5 m between every two frames. The metric trajectory is the relative one
    # times the clip scale, which is the median over the pairs of 0.5 / |t_k| of the relative run
    # (every pair moves at 5 m/s >= 1 m/s; the tiny net's |t_k| are far above 1e-6).
    frames = _frames(tmp_path / "frames", 6)
    base = ["poses", str(frames), "--checkpoint", str(tiny_checkpoint), "--device", "cpu"]
    assert cli.main([*base, "--out", str(tmp_path / "rel.txt")]) == 0
    assert cli.main([*base, "--out", str(tmp_path / "m.txt"), "--speed", "5", "--fps", "10"]) == 0
    rel = np.loadtxt(tmp_path / "rel.txt").reshape(-1, 3, 4)
    metric = np.loadtxt(tmp_path / "m.txt").reshape(-1, 3, 4)
    norms = np.linalg.norm(np.diff(rel[:, :, 3], axis=0), axis=1)
    side = json.loads((tmp_path / "m.txt.json").read_text())
    doc = side["metric_scale"]
    assert doc["scale"] == "speed" and doc["speed_source"] == "--speed 5 m/s"
    assert doc["clip_scale"] == pytest.approx(float(np.median(0.5 / norms)), rel=1e-6)  # rel: the 9-digit file
    assert len(doc["pairs_used"]) == 5 and side["scale"].startswith("translations in metres, from the speed")
    np.testing.assert_allclose(metric[:, :, :3], rel[:, :, :3], atol=1e-8)
    np.testing.assert_allclose(metric[:, :, 3], rel[:, :, 3] * doc["clip_scale"], rtol=1e-6, atol=1e-9)
    # TUM: the scale note is in the header, the timestamps still index / fps.
    assert cli.main([*base, "--out", str(tmp_path / "m.tum"), "--format", "tum", "--speed", "5", "--fps", "10"]) == 0
    text = (tmp_path / "m.tum").read_text()
    assert "# scale: translations in metres, from the speed (--speed 5 m/s)" in text
    np.testing.assert_allclose(np.loadtxt(tmp_path / "m.tum")[:, 0], np.arange(6) / 10)


def test_poses_speed_from_oxts_recovers_a_known_trajectory(tmp_path, monkeypatch):
    # A fake pose net returns the exact motions of a known trajectory in its units (metres × 1/7),
    # jittering while the car stands; the OXTS speeds are those of the same trajectory. The
    # written trajectory must be the metric one wherever the car moves: scale exactly 7 (float32
    # pose vectors: 1e-6), standing pairs ignored. Frame k is grey 10 k (the net reads k from it).
    v = [0.0, 0.0, 0.5, 5.0, 10.0, 10.0, 10.0, 0.0]
    d = [0.05 * (a + b) for a, b in zip(v, v[1:])]
    C, net_traj = _known_trajectory(d, jitter={1: 0.01})
    folder = tmp_path / "drive" / "image_02" / "data"
    folder.mkdir(parents=True)
    for k in range(len(v)):
        save_png_atomic(folder / f"{k:010d}.png", np.full((3, 20, 30), 10 * k, np.uint8))
    oxts = _oxts(tmp_path / "drive" / "oxts", v)

    def fake_net(img_tgt, img_srcs):
        out = []
        for tgt in img_tgt:
            k = int(round(float(tgt.mean()) * 255 / 10))
            vecs = []
            for s in (k - 1, k + 1):  # T_{s<-k}: pure translations (the known rotation is ignored by design)
                vecs.append([*(net_traj[k, :3, 3] - net_traj[s, :3, 3]), 0.0, 0.0, 0.0])
            out.append(vecs)
        return torch.tensor(out, dtype=torch.float32), None

    monkeypatch.setattr(
        poses, "load_pose_model", lambda *a, **k: (fake_net, types.SimpleNamespace(height=32, width=64))
    )
    out = tmp_path / "t.txt"
    written = poses.poses("unused.pt", out, source=folder, device="cpu", batch_size=2, speed_from=oxts)
    assert written[0] == out
    traj = np.loadtxt(out).reshape(-1, 3, 4)
    doc = json.loads((tmp_path / "t.txt.json").read_text())["metric_scale"]
    assert doc["clip_scale"] == pytest.approx(7.0, rel=1e-6)
    # Not used: pair 0-1 (standing, the net jitters) and 1-2 (0.025 m in 0.1 s: creeping at 0.25 m/s);
    # 6-7 (10 m/s to 0: 0.5 m, 5 m/s) moves.
    assert doc["pairs_used"] == [f"{k:010d}-{k + 1:010d}" for k in range(2, 7)]
    # Frames 2 … 7 in metres: the known positions relative to frame 2 (the jitter sits in frame 1).
    np.testing.assert_allclose(traj[2:, :, 3] - traj[2, :, 3], C[2:, :3, 3] - C[2, :3, 3], atol=1e-5)


def test_poses_speed_from_the_real_oxts_of_drive_0013(tmp_path, tiny_checkpoint, one_torch_thread):
    root = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "kitti_sample"
    drive = root / DRIVE_0013
    if not (drive / "oxts" / "timestamps.txt").is_file():
        pytest.skip(f"the real OXTS of drive 0013 not found at {drive / 'oxts'}")
    import warpcore.kitti

    # (1) The speed against the GPS: the OXTS camera trajectory (from the GPS positions) as the
    # "net's" trajectory must get a clip scale of 1 to within 1 %: two measurements of the same
    # motion by the same unit (measured: 0.996, the pairs 0.984-1.005).
    names = _names(72)
    speed, t, _ = ss.frame_times(ss.read_speed(drive / "oxts", None), names, range(72), None, None)
    doc = ss.speed_scale_doc(speed, names, t, ss.translation_norms(warpcore.kitti.poses_from_oxts(drive)), "oxts")
    assert doc["clip_scale"] == pytest.approx(1.0, abs=0.01) and len(doc["pairs_used"]) == 71
    # (2) The command line on the first 10 frames with the tiny net: the clip scale is the median
    # of d_k / |t_k|, d_k computed here independently (numpy trapezoid of hypot(vf, vl) over the
    # timestamps, parsed with numpy's datetime64).
    out = tmp_path / "t.txt"
    argv = ["poses", str(drive / "image_02" / "data"), "--checkpoint", str(tiny_checkpoint), "--device", "cpu"]
    assert cli.main([*argv, "--max-frames", "10", "--out", str(out), "--speed-from", str(drive / "oxts")]) == 0
    side = json.loads((tmp_path / "t.txt.json").read_text())
    assert cli.main([*argv, "--max-frames", "10", "--out", str(tmp_path / "rel.txt")]) == 0
    rel = np.loadtxt(tmp_path / "rel.txt").reshape(-1, 3, 4)
    norms = np.linalg.norm(np.diff(rel[:, :, 3], axis=0), axis=1)
    stamps = np.array((drive / "oxts" / "timestamps.txt").read_text().split("\n")[:10], dtype="datetime64[ns]")
    secs = (stamps - stamps[0]).astype(np.float64) / 1e9
    v = [np.hypot(*np.loadtxt(drive / "oxts" / "data" / f"{n}.txt")[8:10]) for n in names[:10]]
    dist = 0.5 * (np.array(v[1:]) + v[:-1]) * np.diff(secs)  # the car drives ~11 m/s: every pair moves
    assert side["metric_scale"]["clip_scale"] == pytest.approx(float(np.median(dist / norms)), rel=1e-6)
    assert side["metric_scale"]["speed_source"] == f"OXTS {drive / 'oxts'}"


# --- fit --------------------------------------------------------------------------------------------


def _clip(tmp_path: Path) -> tuple[Path, Path]:
    """8 frames of a noise texture sliding sideways (40x70; every frame moves, so fit uses all) and
    their intrinsics."""
    base = (np.random.default_rng(0).random((40, 90, 3)) * 255).astype(np.uint8)
    folder = tmp_path / "clip"
    folder.mkdir()
    for i in range(8):
        save_png_atomic(folder / f"{i:010d}.png", np.ascontiguousarray(base[:, i : i + 70].transpose(2, 0, 1)))
    intr = tmp_path / "intr.json"
    intr.write_text(json.dumps({"fx": 50.0, "fy": 48.0, "cx": 35.0, "cy": 20.0}))
    return folder, intr


def _fit(folder: Path, intr: Path, out: Path, *extra: str) -> int:
    args = ["fit", str(folder), "--intrinsics", str(intr), "--out", str(out), "--preset", "cpu-tiny", "--steps", "1"]
    return cli.main([*args, "--init", "none", "--threads", "1", "--no-progress", *extra])


def test_fit_speed_writes_the_depth_in_metres(tmp_path, one_torch_thread):
    # fit's clip scale is that of its pose net between the used frames (here all 8: the texture
    # slides by a pixel a frame), so `poses --speed 5 --fps 10` on the fit's checkpoint must find the
    # same scale; the depth files must be the relative depth (infer, no scale, the ground bound
    # as fit applies it) times it.
    folder, intr = _clip(tmp_path)
    out = tmp_path / "fit"
    assert _fit(folder, intr, out, "--speed", "5", "--fps", "10") == 0
    record = json.loads((out / "fit.json").read_text())
    assert record["frame_selection"]["frames_used"] == 8
    assert record["speed"] == {"speed_from": None, "speed_mps": 5.0, "fps": 10.0}
    doc = json.loads((out / "depth" / "depth_scale.json").read_text())
    assert doc["scale"] == "speed" and len(doc["pairs_used"]) == 7 and doc["note"].startswith("metres, from the speed")
    assert record["metric_scale"]["clip_scale"] == doc["clip_scale"]
    # The bound (fit's default) is kept in the speed's record.
    assert "beyond_share" in doc["ground_bound"] and record["ground_bound"] is True
    ckpt = out / "run" / "checkpoints" / "last.pt"
    argv = ["poses", str(folder), "--checkpoint", str(ckpt), "--device", "cpu", "--out", str(tmp_path / "t.txt")]
    assert cli.main([*argv, "--speed", "5", "--fps", "10"]) == 0
    side = json.loads((tmp_path / "t.txt.json").read_text())["metric_scale"]
    assert side["clip_scale"] == pytest.approx(doc["clip_scale"], rel=1e-9)
    rel = tmp_path / "rel"
    argv = ["infer", str(folder), "--checkpoint", str(ckpt), "--out", str(rel), "--format", "npy", "--ground-bound"]
    assert cli.main([*argv, "--intrinsics", str(out / "intrinsics.json")]) == 0
    for name in ("0000000000", "0000000005"):
        metres, units = np.load(out / "depth" / f"{name}_depth.npy"), np.load(rel / f"{name}_depth.npy")
        np.testing.assert_allclose(metres, units * np.float32(doc["clip_scale"]), rtol=1e-5)


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--speed", "5", "--camera-height", "1.65"], "--camera-height and --speed are 2 scales; give one"),
        (["--speed-from", "bad.csv"], "bad.csv line 1: the header must be 'time_s,speed_mps'"),
        (["--speed", "5", "--fps", "0"], "--fps must be a finite number > 0, got 0"),
        # 8 frames at 10 fps end at 0.7 s, the CSV at 0.5 s: checked before training.
        (["--speed-from", "short.csv", "--fps", "10"], "frame 0000000006 at 0.6 s is outside the CSV's times"),
        # Standing still (0 m/s throughout): no pair moves by the speed, refused before training.
        (["--speed-from", "stand.csv", "--fps", "10"], "the camera moves in 0 of 7 pairs of frames"),
    ],
)
def test_fit_speed_refusals_come_before_training(extra, message, tmp_path, capsys, one_torch_thread):
    folder, intr = _clip(tmp_path)
    _csv(tmp_path / "bad.csv", "t,v\n0,1\n")
    _csv(tmp_path / "short.csv", "time_s,speed_mps\n0,5\n0.5,5\n")
    _csv(tmp_path / "stand.csv", "time_s,speed_mps\n0,0\n1,0\n")
    extra = [str(tmp_path / e) if e.endswith(".csv") else e for e in extra]
    out = tmp_path / "fit"
    assert _fit(folder, intr, out, *extra) == cli.EXIT_ERROR
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not out.exists()  # a refused start removes the folder it made: nothing was trained


def test_fit_resume_refuses_a_speed(tmp_path, capsys, one_torch_thread):
    # The speed belongs to the recorded fit: --resume with one is refused by name, never ignored.
    folder, intr = _clip(tmp_path)
    out = tmp_path / "fit"
    argv = ["fit", "--resume", "--out", str(out), "--no-progress", "--threads", "1", "--speed", "5"]
    assert cli.main(argv) == cli.EXIT_ERROR
    assert "--speed would change it" in capsys.readouterr().err
