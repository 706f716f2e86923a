"""The second hostile probe (13 BAD, 25 WEAK), sfmdepth side: each case as the probe ran it, now a
named error before anything is written, or the right result. The shared mechanisms under test:
the folder lock (``files.lock_folder``), the output-folder policy (``files.prepare_output_folder``,
``--overwrite``), the typed intrinsics reader (``data.folder.read_intrinsics_json``), the checks
``infer`` makes before its first write, the size cap (``config.check_image_size``), natural name
order (``files.natural_key``) and the typed config (``TrainConfig.validate``)."""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import textwrap
import zlib
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from sfmdepth import checkpoint, cli, config, files, predict, study, train
from sfmdepth.data.errors import DataError
from sfmdepth.data.folder import VideoFolderDataset, intrinsics_from_json
from sfmdepth.data.image_io import read_rgb_uint8, save_png_atomic

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "train"))
from tinydata import TinyDataset, tiny_config  # noqa: E402

PYTHON_SRC = Path(__file__).resolve().parents[2] / "python"


@pytest.fixture(autouse=True)
def _one_thread(one_torch_thread):
    yield


def _frames(folder: Path, names, size=(64, 32), seed=0) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    for name in names:
        w, h = size
        save_png_atomic(folder / name, rng.integers(0, 255, (3, h, w), dtype=np.uint8))
    return folder


def _infer(*args) -> int:
    return cli.main(["infer", *map(str, args), "--device", "cpu"])


def _listing(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir()) if folder.exists() else []


def _json(tmp_path: Path, doc, name="cam.json") -> Path:
    path = tmp_path / name
    path.write_text(json.dumps(doc))
    return path


class _Holder:
    """Another process holding ``files.lock_folder(folder)`` until stopped."""

    def __init__(self, folder: Path) -> None:
        code = textwrap.dedent(
            f"""
            import sys, time
            from sfmdepth.files import lock_folder
            with lock_folder({str(folder)!r}, "holder"):
                print("held", flush=True)
                sys.stdin.read()
            """
        )
        env = {**os.environ, "PYTHONPATH": str(PYTHON_SRC)}
        self.proc = subprocess.Popen(
            [sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env
        )
        assert self.proc.stdout.readline().strip() == "held"

    def stop(self) -> None:
        self.proc.communicate(timeout=30)  # closes its stdin (it exits, releasing the lock) and stdout


# ------------------------------------------------------------------------------ BAD 2, WEAK: locks
def test_a_second_train_on_a_locked_run_dir_is_refused_naming_the_pid(tmp_path, capsys, monkeypatch):
    # BAD 2: two trains on one --run-dir both exited 0 and left config of B beside last.pt of A.
    monkeypatch.setattr(train, "build_dataset", lambda cfg: TinyDataset(2))
    run = tmp_path / "run"
    holder = _Holder(run)
    try:
        argv = ["train", "--preset", "cpu-tiny", "--run-dir", str(run), "--height", "32", "--width", "64"]
        rc = cli.main([*argv, "--steps", "1"])
        err = capsys.readouterr().err
    finally:
        holder.stop()
    assert rc == cli.EXIT_ERROR, err
    assert str(run) in err and f"pid {holder.proc.pid}" in err and "in use" in err
    assert _listing(run) == []  # nothing of the refused run; the holder's lock file is gone
    # Once the holder is gone the folder is free again.
    assert cli.main([*argv, "--steps", "1"]) == 0


def test_a_second_study_on_a_locked_folder_is_refused(tmp_path, monkeypatch):
    # WEAK: two identical studies at once: one died with a raw [Errno 2] when the other's
    # stale-temp cleanup deleted its in-flight checkpoint temporary.
    def no_training(*a, **k):
        raise AssertionError("the study trained although its folder is locked")

    monkeypatch.setattr(train, "Trainer", no_training)
    out = tmp_path / "study"
    holder = _Holder(out)
    try:
        with pytest.raises(files.FolderInUseError, match=f"pid {holder.proc.pid}"):
            study.run_study(out, ["full"], [0], steps=1, preset="cpu-tiny", progress=False)
    finally:
        holder.stop()


def test_the_lock_is_released_and_reentrant(tmp_path):
    folder = tmp_path / "f"
    with files.lock_folder(folder, "a"):
        assert (folder / files.LOCK_NAME).read_text().strip() == str(os.getpid())
        with files.lock_folder(folder, "b"):  # the same process (cli -> train.run) shares it
            pass
        assert (folder / files.LOCK_NAME).is_file()
    assert _listing(folder) == []


# ------------------------------------------------------------------------------ BAD 3: study test set
def test_a_finished_study_rerun_with_another_test_split_is_refused(tmp_path, kitti_sample, monkeypatch):
    # BAD 3: runs scored on 3 frames, baselines on 10, in one table.
    drive = "2011_09_26/2011_09_26_drive_0013_sync"
    train_split, first, second = (tmp_path / n for n in ("train.txt", "test_a.txt", "test_b.txt"))
    train_split.write_text("".join(f"{drive} {i} l\n" for i in range(1, 6)))
    first.write_text("".join(f"{drive} {i} l\n" for i in (5, 10, 15)))
    second.write_text("".join(f"{drive} {i} l\n" for i in range(1, 11)))
    out = tmp_path / "study"
    out.mkdir()
    # What a study scored on `first` before the identity was recorded leaves: its report's data
    # block with the split and its number of lines.
    scored = {"data": {"root": str(kitti_sample.resolve()), "test_split": str(first.resolve()), "n_test": 3}}
    (out / "study.json").write_text(json.dumps(scored))

    def no_training(*a, **k):
        raise AssertionError("trained on a study folder of another test set")

    monkeypatch.setattr(train, "Trainer", no_training)
    args = dict(steps=1, preset="cpu-tiny", data=kitti_sample, train_split=train_split, progress=False)
    with pytest.raises(ValueError, match="another test set") as exc:
        study.run_study(out, ["full"], [0], test_split=second, **args)
    assert str(second.resolve()) in str(exc.value) and "another --out" in str(exc.value)
    # A run's metrics.json records the test set too (with the split's hash): an edited split file
    # under the same name is another test set.
    run = out / "runs" / "full" / "seed0"
    run.mkdir(parents=True)
    (out / "study.json").unlink()
    recorded = study._test_set_id(out.resolve(), kitti_sample.resolve(), first.resolve())
    (run / "metrics.json").write_text(json.dumps({"test_set": recorded}))
    first.write_text(f"{drive} 5 l\n")
    with pytest.raises(ValueError, match="another test set"):
        study.run_study(out, ["full"], [0], test_split=first, **args)


# ------------------------------------------------------------------------------ BAD 4, 5, 9: infer outputs
def test_infer_into_a_used_folder_is_refused_unless_overwrite(tmp_path, tiny_checkpoint, capsys):
    # BAD 4: a second infer kept the first one's files of another scale and rewrote depth_scale.json.
    frames = _frames(tmp_path / "frames", ["a.png", "b.png"])
    out = tmp_path / "out"
    assert _infer(frames, "--checkpoint", tiny_checkpoint, "--out", out, "--format", "npy,kitti") == 0
    first = _listing(out)
    assert "a_depth.png" in first and "depth_scale.json" in first
    (out / "notes.txt").write_text("mine")
    rc = _infer(frames, "--checkpoint", tiny_checkpoint, "--out", out, "--format", "npy", "--depth-scale", 2)
    err = capsys.readouterr().err
    assert rc == cli.EXIT_ERROR and "not empty" in err and "--overwrite" in err
    assert _listing(out) == sorted([*first, "notes.txt"])
    scale = json.loads((out / "depth_scale.json").read_text())
    assert scale["scale"] == "relative"  # untouched
    args = ("--format", "npy", "--depth-scale", 2, "--overwrite")
    assert _infer(frames, "--checkpoint", tiny_checkpoint, "--out", out, *args) == 0
    # Every file infer writes is of this run: the kitti PNGs of the first run are gone; notes stay.
    assert _listing(out) == ["a_depth.npy", "b_depth.npy", "depth_scale.json", "notes.txt"]
    assert json.loads((out / "depth_scale.json").read_text())["scale"] == "factor"


def test_predict_into_a_used_folder_is_refused_unless_overwrite(tmp_path, tiny_checkpoint, kitti_sample):
    # The same policy for predict: an earlier, longer split's files would be scored with this one.
    out = tmp_path / "pred"
    out.mkdir()
    for i in range(5):
        np.save(out / f"{i:06d}.npy", np.ones((4, 4), np.float32))
    split = tmp_path / "split.txt"
    split.write_text("2011_09_26/2011_09_26_drive_0013_sync 0000000005 l\n")
    with pytest.raises(FileExistsError, match="not empty"):
        predict.predict_split(tiny_checkpoint, kitti_sample, split, out, device="cpu")
    predict.predict_split(tiny_checkpoint, kitti_sample, split, out, device="cpu", overwrite=True)
    assert _listing(out) == ["000000.npy"]


def test_two_inputs_with_one_stem_are_refused_before_any_write(tmp_path, tiny_checkpoint, capsys):
    # BAD 5: a.png and a.jpg overwrote each other's outputs; "wrote 2 files".
    frames = _frames(tmp_path / "frames", ["a.png", "b.png"])
    Image.fromarray(np.zeros((32, 64, 3), np.uint8)).save(frames / "a.jpg")
    out = tmp_path / "out"
    assert _infer(frames, "--checkpoint", tiny_checkpoint, "--out", out) == cli.EXIT_ERROR
    err = capsys.readouterr().err
    assert "a.jpg" in err and "a.png" in err and "share the name 'a'" in err
    assert _listing(out) == []


@pytest.mark.parametrize("batch", ["0", "-1"])
def test_infer_batch_size_must_be_positive(tmp_path, tiny_checkpoint, capsys, batch):
    # BAD 9: --batch-size 0 buffered the whole video (1.87 GB for 320 frames); predict and poses refuse it.
    frames = _frames(tmp_path / "frames", ["a.png"])
    out = tmp_path / "out"
    assert _infer(frames, "--checkpoint", tiny_checkpoint, "--out", out, "--batch-size", batch) == cli.EXIT_ERROR
    assert "--batch-size must be >= 1" in capsys.readouterr().err
    assert _listing(out) == []


# ------------------------------------------------------------------------------ BAD 6: natural order
def test_poses_reads_a_folder_in_natural_order(tmp_path, tiny_checkpoint):
    # BAD 6: f0, f1, f10, f11, f2 … — the trajectory was silently wrong.
    names = [f"f{k}.png" for k in range(12)]
    frames = _frames(tmp_path / "frames", names)
    out = tmp_path / "traj.txt"
    argv = ["poses", str(frames), "--checkpoint", str(tiny_checkpoint), "--out", str(out), "--device", "cpu"]
    assert cli.main(argv) == 0
    assert json.loads((tmp_path / "traj.txt.json").read_text())["frames"] == [f"f{k}" for k in range(12)]


def test_natural_key_orders_digits_as_numbers_and_never_compares_int_with_str():
    names = ["f10.png", "f2.png", "1a.png", "a1.png", "f02.png", "f1.png"]
    assert sorted(names, key=files.natural_key) == ["1a.png", "a1.png", "f1.png", "f02.png", "f2.png", "f10.png"]


# ------------------------------------------------------------------------------ BAD 7, 8, 13 + WEAK: intrinsics
@pytest.mark.parametrize(
    "doc, needle",
    [
        ({"fx": 0.5, "fy": 0.5, "cx": 0.5, "cy": 0.5, "normalized": "false"}, "normalized must be true or false"),
        ({"fx": True, "fy": 700, "cx": 600, "cy": 180}, "fx must be a number"),
        ({"fx": 700, "fy": 700, "cx": 600, "cy": 180, "width": 0, "height": 375}, "width must be a positive integer"),
        ({"fx": 700, "fy": 700, "cx": 600, "cy": 180, "width": 1242.5, "height": 375}, "width must be a positive"),
        ({"fx": 700, "fy": 700, "cx": 600, "cy": 180, "fx_typo": 1}, "unknown keys ['fx_typo']"),
        ({"fx": 700, "fy": 700, "cx": -1, "cy": 180}, "cx must be a finite number > 0"),
        ([[700, 0, 600], [0, 700, 180], [9, 9, 9]], "bottom row [0, 0, 1]"),
        ([[700, 0, 600], [0, 700, 180], [0, 0, True]], "must be a number"),
        ({"fx": 1e308, "fy": 0.5, "cx": 0.5, "cy": 0.5, "normalized": True}, "not finite"),
    ],
)
def test_intrinsics_json_is_parsed_with_types(tmp_path, doc, needle):
    # BAD 7 ("normalized": "false" counted as true: fx -> fx x W), BAD 13 (fx = 1e308 normalised
    # overflowed to an all-NaN cloud), WEAK (width 0: ZeroDivisionError; {"fx": true} -> 1.0;
    # a bottom row [9, 9, 9] accepted).
    path = _json(tmp_path, doc)
    with pytest.raises(DataError) as exc:
        intrinsics_from_json(path, (1242, 375))
    assert needle in str(exc.value) and str(path) in str(exc.value)


def test_valid_intrinsics_forms_give_the_same_pixel_K(tmp_path):
    # The four documented forms of one camera: pixels of the frames, pixels of a double-size
    # frame (scaled by 1/2), fractions of W and H, a 3x3 matrix.
    W, H = 1242, 375
    fx, fy, cx, cy = 721.5, 721.5, 609.6, 172.9
    want = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
    forms = [
        {"fx": fx, "fy": fy, "cx": cx, "cy": cy},
        {"fx": 2 * fx, "fy": 2 * fy, "cx": 2 * cx, "cy": 2 * cy, "width": 2 * W, "height": 2 * H},
        {"fx": fx / W, "fy": fy / H, "cx": cx / W, "cy": cy / H, "normalized": True},
        want.tolist(),
    ]
    for k, doc in enumerate(forms):
        np.testing.assert_allclose(intrinsics_from_json(_json(tmp_path, doc, f"{k}.json"), (W, H)), want, rtol=1e-12)


def test_train_video_refuses_a_string_boolean(tmp_path):
    # BAD 8: the same JSON trained --dataset video with fx = 896103.
    frames = _frames(tmp_path / "frames", [f"f{k}.png" for k in range(3)], size=(1242 // 8, 375 // 8))
    intr = _json(tmp_path, {"fx": 721.5, "fy": 721.5, "cx": 609.6, "cy": 172.9, "normalized": "false"})
    with pytest.raises(DataError, match="normalized must be true or false"):
        VideoFolderDataset(frames, intr, 32, 64)


def test_overflowing_intrinsics_write_no_point_cloud(tmp_path, tiny_checkpoint, capsys):
    # BAD 13 through infer: exit 2, nothing written.
    frames = _frames(tmp_path / "frames", ["a.png"])
    intr = _json(tmp_path, {"fx": 1e308, "fy": 0.5, "cx": 0.5, "cy": 0.5, "normalized": True})
    out = tmp_path / "out"
    rc = _infer(frames, "--checkpoint", tiny_checkpoint, "--out", out, "--format", "npy,ply", "--intrinsics", intr)
    assert rc == cli.EXIT_ERROR and "not finite" in capsys.readouterr().err
    assert _listing(out) == []


def test_a_malformed_intrinsics_file_is_read_even_without_ply(tmp_path, tiny_checkpoint, capsys):
    # WEAK: --format npy with a malformed --intrinsics was ignored.
    frames = _frames(tmp_path / "frames", ["a.png"])
    intr = tmp_path / "cam.json"
    intr.write_text("{fx: 1")
    out = tmp_path / "out"
    assert _infer(frames, "--checkpoint", tiny_checkpoint, "--out", out, "--format", "npy", "--intrinsics", intr) == 2
    assert "not valid JSON" in capsys.readouterr().err and _listing(out) == []


def test_points_from_depth_refuses_a_nan_focal_length():
    # WEAK: a zero K was refused, fx = NaN gave NaN points silently.
    import warpcore

    K = np.array([[np.nan, 0, 2], [0, 5, 2], [0, 0, 1]], np.float32)
    with pytest.raises(ValueError, match="invertible and finite"):
        warpcore.points_from_depth(np.ones((4, 4), np.float32), K)


# ------------------------------------------------------------------------------ WEAK: inputs before the first write
def test_bad_intrinsics_with_npy_and_ply_write_nothing(tmp_path, tiny_checkpoint):
    # WEAK: the intrinsics were read only when the first ply was due: the npy was left.
    frames = _frames(tmp_path / "frames", ["a.png", "b.png"])
    intr = _json(tmp_path, {"fx": 700, "fy": 700, "cx": 600})
    out = tmp_path / "out"
    rc = _infer(frames, "--checkpoint", tiny_checkpoint, "--out", out, "--format", "npy,ply", "--intrinsics", intr)
    assert rc == cli.EXIT_ERROR and _listing(out) == []


def test_a_missing_ground_truth_png_fails_before_any_frame_is_written(tmp_path, tiny_checkpoint, capsys):
    # WEAK: --scale-from-gt with a missing PNG failed after frames were written.
    import warpcore.kitti  # noqa: F401 (the reader of the PNGs)

    from sfmdepth.depth_formats import save_kitti_depth_png

    frames = _frames(tmp_path / "frames", ["a.png", "b.png"])
    gt = tmp_path / "gt"
    gt.mkdir()
    save_kitti_depth_png(gt / "a.png", np.full((32, 64), 10.0, np.float32))
    out = tmp_path / "out"
    rc = _infer(frames, "--checkpoint", tiny_checkpoint, "--out", out, "--batch-size", 1, "--scale-from-gt", gt)
    assert rc == cli.EXIT_ERROR and "b.png" in capsys.readouterr().err
    assert _listing(out) == []


def test_an_image_name_with_a_newline_gets_its_point_cloud(tmp_path, tiny_checkpoint):
    # WEAK: a newline in a name failed in the PLY header after the npy was written.
    frames = _frames(tmp_path / "frames", ["a\nb.png"])
    intr = _json(tmp_path, {"fx": 50.0, "fy": 50.0, "cx": 32.0, "cy": 16.0})
    out = tmp_path / "out"
    rc = _infer(frames, "--checkpoint", tiny_checkpoint, "--out", out, "--format", "npy,ply", "--intrinsics", intr)
    assert rc == 0
    header = (out / "a\nb.ply").read_bytes().split(b"end_header")[0].decode("ascii")
    assert 'comment sfmdepth infer of "a\\nb"' in header


def test_a_sub_folder_named_like_an_image_is_skipped_with_a_note(tmp_path, tiny_checkpoint, capsys):
    # WEAK: a sub-folder named x.png failed the whole run.
    frames = _frames(tmp_path / "frames", ["a.png"])
    (frames / "x.png").mkdir()
    out = tmp_path / "out"
    assert _infer(frames, "--checkpoint", tiny_checkpoint, "--out", out, "--format", "npy") == 0
    assert "skipped 1 entries" in capsys.readouterr().err and "x.png" not in " ".join(_listing(out))


def test_poses_refuses_a_frame_of_another_size(tmp_path, tiny_checkpoint, capsys):
    # WEAK: one 1x1 frame among 1242x375 ones was resized and chained into the trajectory.
    frames = _frames(tmp_path / "frames", [f"f{k}.png" for k in range(4)], size=(124, 37))
    Image.fromarray(np.zeros((1, 1, 3), np.uint8)).save(frames / "f2.png")
    out = tmp_path / "traj.txt"
    argv = ["poses", str(frames), "--checkpoint", str(tiny_checkpoint), "--out", str(out), "--device", "cpu"]
    assert cli.main(argv) == cli.EXIT_ERROR
    err = capsys.readouterr().err
    assert "frame f2 is 1x1" in err and "124x37" in err and not out.exists()


# ------------------------------------------------------------------------------ WEAK: the size cap
def _png_header_only(path: Path, width: int, height: int) -> Path:
    """A PNG whose header claims width x height (grey, 1 bit) with almost no pixel data."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", width, height, 1, 0, 0, 0, 0)
    path.write_bytes(
        b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b"")
    )
    return path


@pytest.mark.parametrize("size", [(14000, 13000), (9000, 9000)])
def test_an_image_beyond_the_size_cap_is_a_named_error(tmp_path, size):
    # WEAK: a 14000x13000 PNG raised Pillow's DecompressionBombError (a traceback); 9000x9000 is
    # under Pillow's own limit but over the cap: refused from the header, before decoding.
    path = _png_header_only(tmp_path / "big.png", *size)
    with pytest.raises(DataError, match="size cap") as exc:
        read_rgb_uint8(path)
    assert str(path) in str(exc.value)


def test_export_and_train_sizes_beyond_the_cap_are_named(tmp_path, tiny_checkpoint, capsys):
    # WEAK: export --height 32768 --width 32768 and train --height 32000 ended in MemoryError.
    out = tmp_path / "m.pt"
    argv = ["export", "--checkpoint", str(tiny_checkpoint), "--format", "torchscript", "--out", str(out)]
    assert cli.main([*argv, "--height", "32768", "--width", "32768"]) == cli.EXIT_ERROR
    assert "size cap" in capsys.readouterr().err and not out.exists()
    rc = cli.main(["train", "--preset", "cpu-tiny", "--run-dir", str(tmp_path / "r"), "--height", "32000"])
    assert rc == cli.EXIT_ERROR and "size cap" in capsys.readouterr().err and not (tmp_path / "r").exists()


def _edited_checkpoint(src: Path, dst: Path, **config_changes) -> Path:
    ckpt = torch.load(src, map_location="cpu", weights_only=True)
    ckpt["config"] = {**ckpt["config"], **config_changes}
    checkpoint.save_checkpoint_file(ckpt, dst)
    return dst


def test_a_checkpoint_whose_config_is_beyond_the_cap_is_refused(tmp_path, tiny_checkpoint):
    # WEAK: a config saying 131072^2 reached a MemoryError.
    bad = _edited_checkpoint(tiny_checkpoint, tmp_path / "big.pt", height=131072, width=131072)
    with pytest.raises(checkpoint.CheckpointError, match="size cap") as exc:
        predict.load_depth_model(bad)
    assert str(bad) in str(exc.value)


def test_weights_that_do_not_fit_the_config_are_one_named_error(tmp_path, tiny_checkpoint):
    # WEAK: a config saying resnet50 beside resnet18 weights gave a 67-line RuntimeError.
    bad = _edited_checkpoint(tiny_checkpoint, tmp_path / "r50.pt", encoder="resnet50")
    with pytest.raises(checkpoint.CheckpointError) as exc:
        predict.load_depth_model(bad)
    msg = str(exc.value)
    assert "\n" not in msg and "do not fit" in msg and "'resnet50'" in msg and str(bad) in msg


# ------------------------------------------------------------------------------ BAD 10 + WEAK: the typed config
def test_num_workers_has_an_upper_bound(tmp_path, capsys):
    # BAD 10: --num-workers had no upper bound (the --threads bug's twin).
    rc = cli.main(["train", "--preset", "cpu-tiny", "--run-dir", str(tmp_path / "r"), "--num-workers", "100000"])
    assert rc == cli.EXIT_ERROR and f"between 0 and {config.MAX_NUM_WORKERS}" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_a_variant_value_of_the_wrong_type_is_named(tmp_path):
    # WEAK: 'v:lr=fast' gave "'>' not supported between 'str' and 'int'".
    with pytest.raises(ValueError, match="lr must be a number; got 'fast'"):
        study.run_study(tmp_path / "s", ["v:lr=fast"], [0], steps=1, preset="cpu-tiny", progress=False)
    assert not (tmp_path / "s").exists()


def test_a_variant_key_given_twice_is_refused():
    # WEAK: 'v:lr=0.001;lr=0.002' kept the last.
    with pytest.raises(ValueError, match="'lr' is given twice"):
        study.parse_variant("v:lr=0.001;lr=0.002")


def test_a_negative_seed_is_refused_before_the_study_starts(tmp_path):
    # WEAK: --seeds -1 failed after the run started, leaving seed-1/config.json and a checkpoint.
    with pytest.raises(ValueError, match="seed must be between 0"):
        study.run_study(tmp_path / "s", ["full"], [-1], steps=1, preset="cpu-tiny", progress=False)
    assert not (tmp_path / "s").exists()


def test_a_hand_edited_config_is_type_checked():
    with pytest.raises(ValueError, match="batch_size must be an integer; got '2'"):
        config.TrainConfig.from_dict({**tiny_config().to_dict(), "batch_size": "2"}).validate()


# ------------------------------------------------------------------------------ WEAK: resume
@pytest.fixture()
def run_at_step_3(tmp_path, monkeypatch) -> Path:
    monkeypatch.setattr(train, "build_dataset", lambda cfg: TinyDataset(2))
    run = tmp_path / "run"
    argv = ["train", "--preset", "cpu-tiny", "--run-dir", str(run), "--height", "32", "--width", "64"]
    assert cli.main([*argv, "--steps", "3", "--no-progress"]) == 0
    return run


def test_resume_with_fewer_steps_than_done_is_refused(run_at_step_3, capsys):
    # WEAK: --resume --steps 2 on a run at step 3 exited 0 and rewrote config.json.
    before = (run_at_step_3 / "config.json").read_text()
    rc = cli.main(["train", "--run-dir", str(run_at_step_3), "--resume", "--steps", "2", "--no-progress"])
    assert rc == cli.EXIT_ERROR and "below the step" in capsys.readouterr().err
    assert (run_at_step_3 / "config.json").read_text() == before


def test_resume_compares_config_json_with_the_checkpoint(run_at_step_3, capsys):
    # WEAK: a hand-edited config.json was resumed without comparing it to the checkpoint's config.
    saved = run_at_step_3 / "config.json"
    doc = json.loads(saved.read_text())
    saved.write_text(json.dumps({**doc, "lr": 0.5}))
    rc = cli.main(["train", "--run-dir", str(run_at_step_3), "--resume", "--steps", "4", "--no-progress"])
    err = capsys.readouterr().err
    assert rc == cli.EXIT_ERROR and "lr: 0.5 vs" in err and "config.json" in err
    # The same change given as an option is what --resume is for.
    saved.write_text(json.dumps(doc))
    args = ["--resume", "--steps", "4", "--lr", "0.0002", "--no-progress"]
    assert cli.main(["train", "--run-dir", str(run_at_step_3), *args]) == 0
    assert json.loads(saved.read_text())["lr"] == 0.0002


# ------------------------------------------------------------------------------ BAD 1, Python side
def test_a_deeply_nested_npz_is_a_named_error_in_python(tmp_path):
    # BAD 1: warpcore.kitti.convert_gt died with SIGSEGV (run in a child: a crash must not take
    # pytest down).
    import io
    import zipfile

    header = b"{'descr': '|O', 'fortran_order': False, 'shape': (1,), }"
    header += b" " * (63 - (10 + len(header)) % 64) + b"\n"
    npy = b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header
    npy += b"\x80\x02N" + b"\x85" * 10**6 + b"."
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("data.npy", npy)
    deep = tmp_path / "deep.npz"
    deep.write_bytes(buf.getvalue())
    assert deep.stat().st_size < 5000
    code = (
        "import sys, warpcore.kitti\n"
        "try:\n"
        f"    warpcore.kitti.convert_gt({str(deep)!r}, {str(tmp_path / 'gt')!r})\n"
        "except ValueError as exc:\n"
        "    print(exc); sys.exit(3)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(PYTHON_SRC)}
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert res.returncode == 3, (res.returncode, res.stderr)
    assert "nested deeper than 32 levels" in res.stdout and "deep.npz" in res.stdout
