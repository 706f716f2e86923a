"""The KITTI raw layout writer (`synthesize`) and the ``sfmdepth synth`` command."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import List

import numpy as np

from ...config import check_image_size
from ...files import remove_owned_files, write_owned_files
from ..image_io import save_npy_atomic, save_png16_atomic, save_png_atomic, write_atomic
from .camera import _render_camera
from .lidar import _render_lidar, check_lidar_sampling
from .rig import FRAME_RATE_HZ, T_C0_C2, T_C0_C3, SynthRig, rig_calibration
from .scene import _add_followers, _make_scene


def _fmt(values) -> str:
    return " ".join(f"{float(x):.6e}" for x in np.asarray(values).ravel())


def _calib_cam_to_cam_text(rig: SynthRig) -> str:
    lines = ["calib_time: 01-Jan-2000 00:00:00 (sfmdepth synth)", "corner_dist: 9.950000e-02"]
    size = (rig.width, rig.height)
    for cam in range(4):
        P = rig.P_rect(cam)
        t_cam = np.linalg.solve(rig.K, P[:, 3])
        lines += [
            f"S_0{cam}: {_fmt(size)}",
            f"K_0{cam}: {_fmt(rig.K)}",
            f"D_0{cam}: {_fmt(np.zeros(5))}",
            f"R_0{cam}: {_fmt(np.eye(3))}",
            f"T_0{cam}: {_fmt(t_cam)}",
            f"S_rect_0{cam}: {_fmt(size)}",
            f"R_rect_0{cam}: {_fmt(rig.R_rect_00)}",
            f"P_rect_0{cam}: {_fmt(P)}",
        ]
    return "\n".join(lines) + "\n"


def _calib_velo_to_cam_text(rig: SynthRig) -> str:
    return (
        "calib_time: 01-Jan-2000 00:00:00 (sfmdepth synth)\n"
        f"R: {_fmt(rig.R_velo_cam)}\n"
        f"T: {_fmt(rig.T_velo_cam)}\n"
        "delta_f: 0.000000e+00 0.000000e+00\n"
        "delta_c: 0.000000e+00 0.000000e+00\n"
    )


#: Per drive: every moving car's id (the value of its pixels in ``moving_0X``), size and true motion.
MOVING_OBJECTS_FILE = "moving_objects.json"


def _moving_objects(scene, frames: int) -> dict:
    """The drive's moving cars and their true world positions and velocities per frame.

    World frame as ``poses_02.txt`` (x right, y down, z forward, ground y = 0); a car's position
    is its box centre, its velocity the derivative of that centre (m/s) along the road.
    """
    objects = []
    follows = scene.mover_follows if scene.mover_follows is not None else np.zeros(len(scene.mover_speed), bool)
    for k in range(len(scene.mover_speed)):
        rows = []
        for f in range(frames):
            t = f / FRAME_RATE_HZ
            z = float(scene.mover_z(t)[k])
            x = float(scene.centre(np.array(z))) + float(scene.mover_lane[k])
            y = float(-scene.mover_size[k, 1] / 2 - 0.25)
            vz = float(scene.mover_vz(t)[k])
            rows.append([f, x, y, z, scene.centre_slope(z) * vz, 0.0, vz])
        kind = "with-camera" if follows[k] else "oncoming" if scene.mover_speed[k] < 0 else "ahead"
        objects.append(
            {
                "id": k + 1,
                "kind": kind,
                "size_m": [float(v) for v in scene.mover_size[k]],
                "speed_mps": float(scene.mover_speed[k]),
                "camera_speed_mps": float(scene.cam_speed),
                "columns": ["frame", "x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps"],
                "frames": rows,
            }
        )
    doc = {"format": "sfmdepth-moving-objects v1", "frame_rate_hz": FRAME_RATE_HZ, "objects": objects}
    if scene.stop_and_go:
        doc["camera_speed_mps_per_frame"] = [scene.speed(f / FRAME_RATE_HZ) for f in range(frames)]
    return doc


def _write_text(path: Path, text: str) -> None:
    write_atomic(path, lambda f: f.write(text.encode()))


#: The ownership record of a synth root: every file the render writes (``files.write_owned_files``).
MANIFEST_FILE = "synth_manifest.json"


def _planned_files(num_drives: int, frames: int, date: str, stereo: bool) -> List[str]:
    """Every file :func:`synthesize` writes, relative to the root (its layout, in one list)."""
    files = [f"{date}/calib_cam_to_cam.txt", f"{date}/calib_velo_to_cam.txt", "train_files.txt", "test_files.txt"]
    for d in range(num_drives):
        drive = f"{date}/{date}_drive_{d + 1:04d}_sync"
        files += [f"{drive}/poses_02.txt", f"{drive}/{MOVING_OBJECTS_FILE}"]
        for f in range(frames):
            for cam in (2, 3) if stereo else (2,):
                files += [
                    f"{drive}/image_0{cam}/data/{f:010d}.png",
                    f"{drive}/depth_0{cam}/data/{f:010d}.npy",
                    f"{drive}/moving_0{cam}/data/{f:010d}.png",
                ]
            files.append(f"{drive}/velodyne_points/data/{f:010d}.bin")
    return files


def _claim_output(out: Path, overwrite: bool, planned: List[str]) -> None:
    """The output-folder policy of ``synth``: a non-empty root needs ``overwrite``; with it the
    files of the previous render (its :data:`MANIFEST_FILE`) are removed first, so a render of
    fewer frames or drives leaves none of the old ones. A root without a manifest (a render of an
    sfmdepth before manifests, or a folder of the user's) has its same-named files replaced and
    nothing removed: which of its files are synth's is not known. Then the new manifest is written,
    before the first frame, so that an interrupted render's files are owned too."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"output folder {out} is a file")
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise ValueError(f"output folder {out} is not empty (pass overwrite=True / --overwrite)")
        remove_owned_files(out / MANIFEST_FILE)
    out.mkdir(parents=True, exist_ok=True)
    write_owned_files(out / MANIFEST_FILE, planned, "sfmdepth synth")


def synthesize(
    out_dir,
    seed: int = 0,
    num_drives: int = 3,
    frames_per_drive: int = 100,
    width: int = 416,
    height: int = 128,
    stereo: bool = False,
    num_test_drives: int = 1,
    test_every: int = 5,
    date: str = "2000_01_01",
    lidar_fov_deg: float = 100.0,
    lidar_azimuth_step_deg: float = 0.2,
    overwrite: bool = False,
    progress: bool = False,
    texture_grain: float = 0.0,
    stop_and_go: bool = False,
) -> Path:
    """Render synthetic drives in the KITTI raw layout (see module docstring).

    Args:
        out_dir: output root (created; must be empty unless `overwrite`).
        seed: everything is a deterministic function of it.
        num_drives: number of drives (``<date>_drive_0001_sync`` …).
        frames_per_drive: frames per drive (≥ 3), at 10 Hz.
        width: image width (px).
        height: image height (px).
        stereo: also render camera 3 (image_03, depth_03, ``r`` train lines).
        num_test_drives: how many of the last drives form the test split (0 … num_drives).
        test_every: test lines every this many frames.
        date: the date folder name, ``YYYY_MM_DD``.
        lidar_fov_deg: horizontal field of the saved scan, centred forward (360 for all).
        lidar_azimuth_step_deg: azimuth spacing of the LiDAR samples.
        overwrite: allow a non-empty out_dir: the files of the previous render (its
            ``synth_manifest.json``) are removed first, other files are kept.
        progress: print one line per drive to stderr.
        texture_grain: amplitude of a fine fractal grain added to every surface's brightness
            (0 = none, the demo's world; 2–4 bring the image-gradient statistics near real KITTI,
            see docs/recipes.md).
        stop_and_go: the camera brakes to a standstill, waits and pulls away again
            (``scene.STOP_AND_GO_PHASES``), with a car ahead and a truck beside it that move with
            it (kind ``with-camera`` in ``moving_objects.json``, which also gets the camera's
            speed per frame); the street is one way. False: the constant-speed world as before.

    Returns:
        The output root.

    Raises:
        ValueError: bad argument values, or a non-empty out_dir without `overwrite`.
    """
    out = Path(out_dir)
    if frames_per_drive < 3:
        raise ValueError(f"frames_per_drive must be ≥ 3 (a triplet), got {frames_per_drive}")
    if num_drives < 1:
        raise ValueError(f"num_drives must be ≥ 1, got {num_drives}")
    if not 0 <= num_test_drives <= num_drives:
        raise ValueError(f"num_test_drives must be in [0, {num_drives}], got {num_test_drives}")
    if width < 8 or height < 8:
        raise ValueError(f"image size must be at least 8×8, got {width}×{height}")
    if test_every < 1:
        raise ValueError(f"test_every must be ≥ 1, got {test_every}")
    if not (0 < lidar_fov_deg <= 360 and lidar_azimuth_step_deg > 0):
        raise ValueError(f"bad LiDAR sampling: fov {lidar_fov_deg}°, step {lidar_azimuth_step_deg}°")
    parts = date.split("_")
    if len(parts) != 3 or not all(p.isdigit() for p in parts):
        raise ValueError(f"date must look like YYYY_MM_DD, got {date!r}")
    if seed < 0:
        raise ValueError(f"seed must be ≥ 0, got {seed}")
    if not (math.isfinite(texture_grain) and texture_grain >= 0):
        raise ValueError(f"texture_grain must be a finite number ≥ 0, got {texture_grain}")
    check_image_size(width, height, "synth --width/--height")  # the loaders' cap: beyond it, memory runs out
    check_lidar_sampling(lidar_fov_deg, lidar_azimuth_step_deg)
    _claim_output(out, overwrite, _planned_files(num_drives, frames_per_drive, date, stereo))
    rig = rig_calibration(width, height)
    _write_text(out / date / "calib_cam_to_cam.txt", _calib_cam_to_cam_text(rig))
    _write_text(out / date / "calib_velo_to_cam.txt", _calib_velo_to_cam_text(rig))
    train_lines: List[str] = []
    test_lines: List[str] = []
    cams = (2, 3) if stereo else (2,)
    for d in range(num_drives):
        started = time.perf_counter()
        drive = f"{date}/{date}_drive_{d + 1:04d}_sync"
        folder = out / drive
        scene = _make_scene(np.random.default_rng([seed, d]), length_m=12.0 * frames_per_drive / FRAME_RATE_HZ)
        scene.texture_grain = float(texture_grain)
        if stop_and_go:
            scene.stop_and_go, scene.duration_s = True, frames_per_drive / FRAME_RATE_HZ
            _add_followers(scene, np.random.default_rng([seed, d, 1]))
        poses = []
        for f in range(frames_per_drive):
            R, p = scene.camera_pose(f)
            boxes = scene.boxes_at(f / FRAME_RATE_HZ)
            for cam in cams:
                t_cam = T_C0_C2 if cam == 2 else T_C0_C3
                centre = p - R @ t_cam  # X_c = X_c0 + t_cam  ⇒  camera centre at X_c0 = −t_cam
                img, depth, movers = _render_camera(scene, rig.K, width, height, R, centre, boxes)
                save_png_atomic(folder / f"image_0{cam}" / "data" / f"{f:010d}.png", img)
                save_npy_atomic(folder / f"depth_0{cam}" / "data" / f"{f:010d}.npy", depth)
                save_png16_atomic(folder / f"moving_0{cam}" / "data" / f"{f:010d}.png", movers)
                if cam == 2:
                    poses.append(np.hstack([R, centre[:, None]]).ravel())
            scan = _render_lidar(scene, rig, R, p, boxes, lidar_fov_deg, lidar_azimuth_step_deg)
            write_atomic(folder / "velodyne_points" / "data" / f"{f:010d}.bin", lambda fh: fh.write(scan.tobytes()))
        _write_text(folder / "poses_02.txt", "".join(_fmt(row) + "\n" for row in poses))
        _write_text(folder / MOVING_OBJECTS_FILE, json.dumps(_moving_objects(scene, frames_per_drive), indent=1) + "\n")
        inner = range(1, frames_per_drive - 1)
        is_test_drive = d >= num_drives - num_test_drives
        test_frames = [f for f in inner if f % test_every == 0] if is_test_drive else []
        test_lines += [f"{drive} {f:010d} l" for f in test_frames]
        if not is_test_drive or num_drives == 1:
            held_out = set(test_frames)
            for f in inner:
                if f not in held_out:
                    train_lines += [f"{drive} {f:010d} {'l' if cam == 2 else 'r'}" for cam in cams]
        if progress:
            n = frames_per_drive * len(cams)
            dt = time.perf_counter() - started
            print(f"synth: {drive}: {n} images in {dt:.1f} s ({n / dt:.1f} images/s)", file=sys.stderr)
    _write_text(out / "train_files.txt", "".join(line + "\n" for line in train_lines))
    _write_text(out / "test_files.txt", "".join(line + "\n" for line in test_lines))
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``sfmdepth synth``."""
    parser.add_argument("--out", required=True, type=Path, help="output root (KITTI raw layout)")
    parser.add_argument("--seed", type=int, default=0, help="random seed: same seed, same data set")
    parser.add_argument("--drives", type=int, default=3, help="number of drives")
    parser.add_argument("--frames", type=int, default=100, help="frames per drive (10 Hz)")
    parser.add_argument("--width", type=int, default=416, help="image width in pixels")
    parser.add_argument("--height", type=int, default=128, help="image height in pixels")
    parser.add_argument("--stereo", action="store_true", help="also render the right camera (image_03)")
    parser.add_argument("--test-drives", type=int, default=1, help="how many of the last drives are test drives")
    parser.add_argument("--test-every", type=int, default=5, help="a test line every N frames")
    parser.add_argument("--date", default="2000_01_01", help="date folder name YYYY_MM_DD")
    parser.add_argument("--lidar-fov", type=float, default=100.0, help="horizontal LiDAR field saved (degrees)")
    parser.add_argument("--lidar-step", type=float, default=0.2, help="LiDAR azimuth step (degrees)")
    parser.add_argument(
        "--texture-grain",
        type=float,
        default=0.0,
        help="amplitude of a fine texture grain on every surface (0 = none; the demo renders 4; "
        "docs/recipes.md has its image statistics against real KITTI)",
    )
    parser.add_argument(
        "--stop-and-go",
        action="store_true",
        help="the camera brakes to a halt, stands for a third of each drive and pulls away, with a car ahead "
        "and a truck beside it moving with it (traffic in a queue)",
    )
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help=f"write into a non-empty folder: the files of the previous render (listed in {MANIFEST_FILE}) are "
        "removed first, other files are kept",
    )


def run(args: argparse.Namespace) -> int:
    """Run ``sfmdepth synth`` with parsed `args`; returns the exit code."""
    started = time.perf_counter()
    try:
        out = synthesize(
            args.out,
            seed=args.seed,
            num_drives=args.drives,
            frames_per_drive=args.frames,
            width=args.width,
            height=args.height,
            stereo=args.stereo,
            num_test_drives=args.test_drives,
            test_every=args.test_every,
            date=args.date,
            lidar_fov_deg=args.lidar_fov,
            lidar_azimuth_step_deg=args.lidar_step,
            overwrite=args.overwrite,
            progress=True,
            texture_grain=args.texture_grain,
            stop_and_go=args.stop_and_go,
        )
    except (ValueError, OSError) as exc:
        print(f"sfmdepth synth: error: {exc}", file=sys.stderr)
        return 2
    n = args.drives * args.frames * (2 if args.stereo else 1)
    dt = time.perf_counter() - started
    print(f"synth: wrote {n} images of {args.width}x{args.height} to {out} in {dt:.1f} s ({n / dt:.1f} images/s)")
    return 0


if __name__ == "__main__":  # pragma: no cover - convenience
    _parser = argparse.ArgumentParser(prog="python -m sfmdepth.data.synth", description=__doc__.splitlines()[0])
    add_arguments(_parser)
    raise SystemExit(run(_parser.parse_args()))
