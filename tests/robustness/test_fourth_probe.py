"""The fourth hostile probe (issue 32), sfmdepth side: each finding as the probe ran it, now a
named error before anything is written, or the right result. The shared mechanisms under test:
the output-is-an-input check (``files.check_outputs``, the twin of kitti-eval's), the output-folder
policy with synth's ownership record (``data.synth.writer``), the size caps
(``config.check_image_size``), the frame-by-frame video decoder (``data.footage``), the one
frame-name filter (``data.image_io.image_files``), the one intrinsics-vs-frame check
(``data.intrinsics``), the checkpoint writer and the synthetic-start cache."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from sfmdepth import cli
from sfmdepth.data.synth import synthesize


@pytest.fixture(autouse=True)
def _one_thread(one_torch_thread):
    yield


# ------------------------------------------------------------------------------ 1. figure
@pytest.fixture(scope="module")
def fig_root(tmp_path_factory) -> Path:
    return synthesize(tmp_path_factory.mktemp("fig4") / "kitti", seed=1, num_drives=1, frames_per_drive=6, test_every=2)


def _figure(root: Path, split: Path, out: Path, *checkpoints: str) -> int:
    argv = ["figure", "--data", str(root), "--split", str(split), "--out", str(out)]
    for c in checkpoints:
        argv += ["--checkpoint", c]
    return cli.main(argv)


@pytest.mark.parametrize("target", ["checkpoint", "split", "frame"])
def test_figure_out_onto_one_of_its_inputs_is_refused(fig_root, tiny_checkpoint, tmp_path, capsys, target):
    # The probe wrote the PNG over the checkpoint it draws, the split it reads and a frame of
    # --data, exit 0. Each is an input: refused by name, exit 2, the input's bytes unchanged.
    # Copies: on the old code the probe destroys them.
    root = shutil.copytree(fig_root, tmp_path / "kitti")
    ckpt = shutil.copy(tiny_checkpoint, tmp_path / "model.pt")
    split = shutil.copy(fig_root / "test_files.txt", tmp_path / "split.txt")
    frame = next(root.rglob("image_02/data/*.png"))
    out = {"checkpoint": Path(ckpt), "split": Path(split), "frame": frame}[target]
    before = out.read_bytes()
    assert _figure(root, Path(split), out, f"m={ckpt}") == cli.EXIT_ERROR
    err = capsys.readouterr().err
    flag = {"checkpoint": "--checkpoint m", "split": "--split", "frame": "--data"}[target]
    assert flag in err and ("is the input" in err or "inside the input folder" in err)
    assert out.read_bytes() == before


def test_figure_out_with_a_jpeg_name_is_refused(fig_root, tiny_checkpoint, tmp_path, capsys):
    # The figure is always PNG bytes: x.jpg would be a PNG under a JPEG name. Refused by name.
    out = tmp_path / "x.jpg"
    assert _figure(fig_root, fig_root / "test_files.txt", out, f"m={tiny_checkpoint}") == cli.EXIT_ERROR
    assert ".png" in capsys.readouterr().err and not out.exists()


def test_figure_duplicate_row_labels_are_refused(fig_root, tiny_checkpoint, tmp_path, capsys):
    # Two rows titled "m" cannot be told apart in the picture.
    out = tmp_path / "x.png"
    rc = _figure(fig_root, fig_root / "test_files.txt", out, f"m={tiny_checkpoint}", f"m={tiny_checkpoint}")
    assert rc == cli.EXIT_ERROR
    assert "'m' is given twice" in capsys.readouterr().err and not out.exists()


def test_figure_on_real_kitti_says_no_masks_and_shows_the_lidar(kitti_sample, tiny_checkpoint, tmp_path, monkeypatch):
    # Real KITTI has LiDAR and no moving-object masks. Before: every row title said "moving nan"
    # and the ground-truth panel was uniformly the darkest colour, because the 95th percentile
    # over all pixels of a scan covering a few % of them is 0. Now the titles say "no masks" and
    # the panel's lit pixels cover at least the projected points (each point is drawn as a square).
    import matplotlib.axes
    import warpcore.kitti

    titles, images = [], []
    set_title, imshow = matplotlib.axes.Axes.set_title, matplotlib.axes.Axes.imshow
    monkeypatch.setattr(
        matplotlib.axes.Axes, "set_title", lambda ax, t, *a, **k: (titles.append(t), set_title(ax, t, *a, **k))[1]
    )
    monkeypatch.setattr(
        matplotlib.axes.Axes, "imshow", lambda ax, x, *a, **k: (images.append(np.asarray(x)), imshow(ax, x, *a, **k))[1]
    )
    split = tmp_path / "split.txt"
    split.write_text("2011_09_26/2011_09_26_drive_0013_sync 0000000005 l\n")
    assert _figure(kitti_sample, split, tmp_path / "real.png", f"tiny={tiny_checkpoint}") == 0
    assert not any("nan" in t for t in titles)
    assert any("no masks" in t for t in titles)
    velo = kitti_sample / "2011_09_26/2011_09_26_drive_0013_sync/velodyne_points/data/0000000005.bin"
    gt = warpcore.kitti.gt_depth_from_velodyne(velo, kitti_sample / "2011_09_26", 2)
    panel = images[1]  # row 0: the frame, then the ground truth
    assert panel.shape[:2] == gt.shape
    darkest = np.all(panel == (0, 0, 4), axis=-1)
    assert (~darkest).sum() >= (gt > 0).sum() > 0


# ------------------------------------------------------------------------------ 2. synth --overwrite
def _files(root: Path) -> set[str]:
    return {p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file()}


def test_synth_overwrite_with_fewer_frames_leaves_no_old_frame(tmp_path):
    # The probe rendered 5 frames, then --overwrite with 3: frames 3 and 4 stayed in image_02,
    # depth_02, moving_02 and velodyne_points beside the new poses (3 rows). The first render's
    # manifest lists its files, and --overwrite removes exactly those first: after it, the files
    # are those of a fresh 3-frame render (same names), plus the user's own note, untouched.
    root = tmp_path / "kitti"
    kw = dict(seed=3, num_drives=1, width=64, height=32, test_every=1)
    assert cli.main(["synth", "--out", str(root), "--frames", "5", "--stereo", "--seed", "3", "--width", "64",
                     "--height", "32", "--drives", "1", "--test-every", "1"]) == 0  # fmt: skip
    (root / "notes.txt").write_text("mine")
    assert cli.main(["synth", "--out", str(root), "--frames", "3", "--seed", "3", "--width", "64", "--height",
                     "32", "--drives", "1", "--test-every", "1", "--overwrite"]) == 0  # fmt: skip
    fresh = synthesize(tmp_path / "fresh", frames_per_drive=3, **kw)
    assert _files(root) == _files(fresh) | {"notes.txt"}
    assert not [f for f in _files(root) if "0000000003" in f or "0000000004" in f or "image_03" in f]
    assert (root / "notes.txt").read_text() == "mine"


def test_synth_manifest_lists_exactly_the_files_written(tmp_path):
    # The manifest is written before the first frame from the planned layout; it must be that
    # layout's files exactly (a file written but not listed would survive an --overwrite).
    from sfmdepth.files import owned_files

    root = synthesize(tmp_path / "k", seed=0, num_drives=2, frames_per_drive=3, width=64, height=32, stereo=True)
    listed = {p.relative_to(root).as_posix() for p in owned_files(root / "synth_manifest.json")}
    assert listed == _files(root) - {"synth_manifest.json"}


def test_synth_overwrite_with_a_corrupt_manifest_is_refused_by_name(tmp_path, capsys):
    # A manifest that is not one cannot say which files are synth's: nothing is removed, the
    # refusal names the manifest (not a JSON traceback).
    root = synthesize(tmp_path / "k", seed=0, num_drives=1, frames_per_drive=3, width=64, height=32)
    (root / "synth_manifest.json").write_text('{"format": "sfmdepth-owned-files v1", "files": ["../../etc/x"]}')
    before = _files(root)
    assert cli.main(["synth", "--out", str(root), "--frames", "3", "--overwrite"]) == cli.EXIT_ERROR
    assert "synth_manifest.json" in capsys.readouterr().err
    assert _files(root) == before


# ------------------------------------------------------------------------------ 3. synth size caps
@pytest.mark.parametrize(
    "options, message",
    [
        # One side beyond the loaders' cap of 16384 px (config.MAX_IMAGE_SIDE).
        (["--width", "16385", "--height", "8"], "size cap"),
        # 8192 x 8193 = 67.1 M px, over the loaders' 64 Mpx = 67,108,864 px by one row of 8192.
        (["--width", "8192", "--height", "8193"], "size cap"),
        # 64 beams x 360 / 0.005 = 4.6 M rays a scan, over the cap of 2^22 = 4,194,304.
        (["--lidar-fov", "360", "--lidar-step", "0.005"], "--lidar-step"),
        # 64 x 100 / 1e-300 is infinite: named too, not an OverflowError.
        (["--lidar-step", "1e-300"], "--lidar-step"),
    ],
)
def test_synth_beyond_the_size_caps_is_a_named_usage_error(tmp_path, capsys, options, message):
    # The probe got MemoryError tracebacks. Refused before anything is written (no folder).
    out = tmp_path / "k"
    assert cli.main(["synth", "--out", str(out), "--frames", "3", "--drives", "1", *options]) == cli.EXIT_ERROR
    err = capsys.readouterr().err
    assert "sfmdepth synth: error:" in err and message in err
    assert not out.exists()


# ------------------------------------------------------------------------------ 4. variable frame rate
def _ffmpeg(*args) -> None:
    import subprocess

    import imageio_ffmpeg

    subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-y", "-v", "error", *map(str, args)], check=True)


#: Per-frame durations (s) of the VFR clip: 40 ms to 1 s, as a phone records a scene that stalls.
VFR_DURATIONS_S = [0.04, 0.5, 0.04, 1.0, 0.04, 0.3, 0.04, 0.9, 0.2]


def _vfr_video(folder: Path) -> tuple[Path, list[int]]:
    """A 9-frame variable-frame-rate H.264 clip: frame i is a flat grey of level 20 + 25·i, shown
    for VFR_DURATIONS_S[i] (concat demuxer with per-frame durations, timestamps kept)."""
    from PIL import Image

    folder.mkdir()
    levels = [20 + 25 * i for i in range(len(VFR_DURATIONS_S))]
    lines = []
    for i, (level, d) in enumerate(zip(levels, VFR_DURATIONS_S)):
        Image.fromarray(np.full((32, 64, 3), level, np.uint8)).save(folder / f"{i}.png")
        lines += [f"file '{folder / f'{i}.png'}'", f"duration {d}"]
    (folder / "list.txt").write_text("\n".join(lines) + "\n")
    video = folder / "vfr.mp4"
    _ffmpeg("-f", "concat", "-safe", "0", "-i", folder / "list.txt", "-fps_mode", "vfr", "-c:v", "libx264",
            "-pix_fmt", "yuv420p", video)  # fmt: skip
    return video, levels


def test_vfr_video_is_decoded_frame_by_frame(tmp_path):
    # The probe's 9-frame VFR clip became 40 frames: resampled to its nominal rate, long frames
    # repeated and short ones dropped. Decoded as stored, the clip is its 9 frames, each once and
    # in order: frame i's mean is its grey level (H.264 keeps a flat grey within a few levels),
    # and the names count the decoded frames.
    from sfmdepth.data.footage import iter_inputs

    video, levels = _vfr_video(tmp_path / "clip")
    frames = list(iter_inputs(video))
    assert [name for name, _ in frames] == [f"frame_{i:06d}" for i in range(len(levels))]
    means = [float(f.mean()) for _, f in frames]
    assert np.allclose(means, levels, atol=4), means


def test_header_only_video_is_named(tmp_path):
    # An MP4 made of 0 frames holds a header and no video stream: ffmpeg's own last line was
    # "At least one output file must be specified", which says nothing about the file.
    from sfmdepth.data.errors import DataError
    from sfmdepth.data.footage import iter_inputs

    video = tmp_path / "empty.mp4"
    _ffmpeg("-f", "lavfi", "-i", "color=c=red:s=64x32:r=10", "-frames:v", "0", "-c:v", "libx264", video)
    with pytest.raises(DataError, match="has no video stream") as info:
        list(iter_inputs(video))
    assert "output file" not in str(info.value)


# ------------------------------------------------------------------------------ 5. hidden files
def test_hidden_files_are_not_frames(tmp_path):
    # macOS writes an AppleDouble "._<name>" (a few bytes of metadata, not an image) beside each
    # file it copies to a foreign disk; ".x.png" is hidden by convention. Neither is a frame: the
    # folder's frames are the 3 visible ones, in name order.
    from sfmdepth.data.footage import image_inputs
    from sfmdepth.data.image_io import image_files, save_png_atomic

    rng = np.random.default_rng(0)
    for name in ("0001.png", "0002.png", "0003.png", ".x.png"):
        save_png_atomic(tmp_path / name, rng.integers(0, 255, (3, 32, 64), dtype=np.uint8))
    (tmp_path / "._0001.png").write_bytes(b"\x00\x05\x16\x07\x00\x02\x00\x00Mac OS X        ")
    assert [p.name for p in image_files(tmp_path)] == ["0001.png", "0002.png", "0003.png"]
    assert [name for name, _ in image_inputs(tmp_path)] == ["0001", "0002", "0003"]


# ------------------------------------------------------------------------------ 6. intrinsics vs frames
def _write_json(path: Path, doc) -> Path:
    path.write_text(json.dumps(doc))
    return path


def test_intrinsics_of_another_aspect_ratio_are_refused(tmp_path):
    # 640x480 intrinsics for 1242x375 frames: scaled anisotropically, fx by 1.94 and fy by 0.78,
    # a camera stretched by (1242/375)/(640/480) = 2.48 in silence. Refused naming both sizes.
    from sfmdepth.data.errors import DataError
    from sfmdepth.data.footage import read_intrinsics

    cam = _write_json(tmp_path / "cam.json", {"fx": 500, "fy": 500, "cx": 320, "cy": 240, "width": 640, "height": 480})
    with pytest.raises(DataError, match=r"640x480.*1242x375"):
        read_intrinsics(cam, 2)((1242, 375))
    # The same camera at half its size is the same aspect: K halves exactly.
    K = read_intrinsics(cam, 2)((320, 240))
    np.testing.assert_allclose(K[[0, 0, 1, 1], [0, 2, 1, 2]], [250, 160, 250, 120])


def test_kitti_calibration_of_another_aspect_ratio_is_refused(tmp_path):
    # A KITTI calibration (S_rect_02 = 1242x375) for frames of 640x480.
    from sfmdepth.data.errors import DataError
    from sfmdepth.data.footage import read_intrinsics
    from sfmdepth.data.synth import synthesize

    root = synthesize(tmp_path / "k", seed=0, num_drives=1, frames_per_drive=3, width=208, height=64)
    calib = next(root.glob("*/calib_cam_to_cam.txt"))
    with pytest.raises(DataError, match=r"calib_cam_to_cam\.txt.*208x64.*640x480"):
        read_intrinsics(calib, 2)((640, 480))
    # 416x128 is the calibration's 208x64 doubled: accepted.
    assert read_intrinsics(calib, 2)((416, 128)).shape == (3, 3)


@pytest.mark.parametrize("cx, cy, named", [(5000.0, 100.0, "5000"), (600.0, 400.0, "400")])
def test_principal_point_outside_the_frame_is_refused(tmp_path, cx, cy, named):
    # A 1242x375 frame spans x in [-0.5, 1241.5], y in [-0.5, 374.5] (pixel centres at integers):
    # cx = 5000 px, or cy = 400 px below its bottom row, is no camera of these frames.
    from sfmdepth.data.errors import DataError
    from sfmdepth.data.footage import read_intrinsics

    cam = _write_json(tmp_path / "cam.json", {"fx": 700, "fy": 700, "cx": cx, "cy": cy})
    with pytest.raises(DataError, match="principal point") as info:
        read_intrinsics(cam, 2)((1242, 375))
    assert named in str(info.value)


# ------------------------------------------------------------------------------ 7. full disk at a checkpoint
def test_full_disk_reports_the_free_space_while_the_partial_file_holds_it(tmp_path, monkeypatch):
    # A disk that the partial checkpoint filled: while its temporary file exists the disk has
    # 0 bytes free; once it is removed, 1 GiB "free" again. The message must give the state the
    # write failed in (0 MiB), not the 1024 MiB measured after the temp file was cleaned up,
    # which told the user there was room.
    import shutil as shutil_mod

    import torch

    from sfmdepth import checkpoint

    def disk_usage(folder):
        temp_exists = any(p.name.endswith(".tmp") for p in Path(folder).iterdir())
        return shutil_mod._ntuple_diskusage(2**40, 2**40, 0 if temp_exists else 2**30)

    def save(obj, f):
        f.write(b"x" * 4096)
        raise RuntimeError("[enforce fail at inline_container.cc:783] . PytorchStreamWriter failed writing file")

    monkeypatch.setattr(checkpoint.shutil, "disk_usage", disk_usage)
    monkeypatch.setattr(checkpoint.torch, "save", save)
    with pytest.raises(OSError, match=r"cannot write checkpoint .*last\.pt.*\(0 MiB free") as info:
        checkpoint.save_checkpoint_file({"w": torch.zeros(4)}, tmp_path / "last.pt")
    assert "1024 MiB" not in str(info.value)
    assert list(tmp_path.iterdir()) == []  # still no torn file, no temp file


# ------------------------------------------------------------------------------ 8. study --eval-every
def test_study_rerun_with_another_eval_every_names_the_option(tmp_path):
    # A study's run trained with --eval-every 2 (its config's checkpoint_every = 2), re-run with
    # --eval-every 4: the refusal names the option the user typed and both values, not the
    # internal field checkpoint_every.
    import dataclasses

    from sfmdepth import config
    from sfmdepth.study import runner

    cfg = config.config_from_preset("cpu-tiny", dataset="kitti", data=str(tmp_path / "data"), steps=4)
    run_dir = tmp_path / "runs" / "full" / "seed0"
    run_dir.mkdir(parents=True)
    (run_dir / "config.json").write_text(json.dumps(dataclasses.replace(cfg, checkpoint_every=2).to_dict()))
    run = runner._Run("full", 0, dataclasses.replace(cfg, checkpoint_every=4), run_dir)
    with pytest.raises(ValueError) as info:
        runner._run_state(run, tmp_path, 4, 4, False)
    message = str(info.value)
    assert "--eval-every 2 there, 4 now" in message and "checkpoint_every" not in message


# ------------------------------------------------------------------------------ 9. refused train
def test_refused_train_leaves_no_empty_run_folder(tmp_path, capsys):
    # A frame folder of 2 images is refused ("a triplet needs 3") as the trainer builds its data,
    # after the run folder (and its missing parent) were made for the lock. Nothing was written
    # there, so neither is left behind; a run folder that existed before stays.
    from sfmdepth.data.image_io import save_png_atomic

    frames = tmp_path / "frames"
    for i in range(2):
        save_png_atomic(frames / f"{i}.png", np.zeros((3, 32, 64), np.uint8))
    cam = _write_json(tmp_path / "cam.json", {"fx": 50.0, "fy": 50.0, "cx": 31.5, "cy": 15.5})
    argv = ["train", "--preset", "cpu-tiny", "--dataset", "video", "--data", str(frames), "--intrinsics", str(cam)]
    new = tmp_path / "new" / "run"
    assert cli.main([*argv, "--run-dir", str(new)]) == cli.EXIT_ERROR
    assert "triplet needs 3" in capsys.readouterr().err
    assert not (tmp_path / "new").exists()
    old = tmp_path / "old"
    old.mkdir()
    assert cli.main([*argv, "--run-dir", str(old)]) == cli.EXIT_ERROR
    assert old.is_dir()


# ------------------------------------------------------------------------------ 10. synthetic-start cache
def _cache_entry(cache: Path, tiny_checkpoint: Path):
    """A cache entry of the default start for a cpu-real fit, holding a valid start.pt (any
    verified checkpoint will do: the record is read after the weights are verified)."""
    from sfmdepth import config
    from sfmdepth.synthetic_start import START_FILE, START_STEPS, WORLD, start_config, start_key

    fit_cfg = config.config_from_preset("cpu-real")
    final = cache / "synthetic-start" / start_key(start_config(fit_cfg, START_STEPS), dict(WORLD))
    final.mkdir(parents=True)
    shutil.copy(tiny_checkpoint, final / START_FILE)
    return fit_cfg, final


@pytest.mark.parametrize("record", [None, "{not json", "[1, 2]"])
def test_missing_or_corrupt_start_record_names_the_file_and_the_way_out(tmp_path, tiny_checkpoint, record):
    # Before: a bare "[Errno 2] No such file or directory" or a JSONDecodeError naming no file.
    from sfmdepth.checkpoint import CheckpointError
    from sfmdepth.synthetic_start import RECORD_FILE, synthetic_start

    fit_cfg, final = _cache_entry(tmp_path, tiny_checkpoint)
    if record is not None:
        (final / RECORD_FILE).write_text(record)
    with pytest.raises(CheckpointError) as info:
        synthetic_start(fit_cfg, tmp_path, progress=False)
    message = str(info.value)
    assert RECORD_FILE in message and f"delete the cache entry {final}" in message


def test_full_cache_names_the_cache(tmp_path, monkeypatch):
    # The build's first write (the world's render) meets a full disk: ENOSPC's own message names
    # no file; the refusal names the cache folder and --cache / $SFMDEPTH_CACHE.
    import errno

    from sfmdepth import config
    from sfmdepth.data import synth
    from sfmdepth.synthetic_start import synthetic_start

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(synth, "synthesize", full)
    with pytest.raises(OSError) as info:
        synthetic_start(config.config_from_preset("cpu-real"), tmp_path / "cache", progress=False)
    message = str(info.value)
    assert info.value.errno == errno.ENOSPC
    assert str(tmp_path / "cache" / "synthetic-start") in message and "--cache" in message
