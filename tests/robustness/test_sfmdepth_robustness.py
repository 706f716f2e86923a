"""Issue 13, sfmdepth side: every case of the hostile probe → a named error, a non-zero exit, and
nothing left that a later run could mistake for a result. Each test reproduces the probe's case."""

from __future__ import annotations

import os
import stat
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from sfmdepth import checkpoint, cli, files, predict, train
from sfmdepth.data.image_io import read_rgb_uint8

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "train"))
from tinydata import TinyDataset, tiny_config  # noqa: E402


@pytest.fixture(autouse=True)
def _one_thread(one_torch_thread):
    yield


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> Path:
    torch.set_num_threads(1)
    run = tmp_path_factory.mktemp("run") / "run"
    train.Trainer(tiny_config(steps=1), run, dataset=TinyDataset(2), progress=False).train()
    return run


# ------------------------------------------------------------------------------ checkpoints
def _flip_bytes_in_a_tensor(path: Path, out: Path) -> None:
    import zipfile

    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as z:
        info = max((i for i in z.infolist() if "/data/" in i.filename), key=lambda i: i.file_size)
    # The local header is 30 bytes + name + extra; the payload follows (stored, not compressed).
    start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra) + 64
    for k in range(3):
        data[start + 8 * k] ^= 0x5A
    out.write_bytes(bytes(data))


def test_corrupt_checkpoint_is_refused_by_name(tiny_run, tmp_path):
    # The probe: three flipped bytes in last.pt resumed silently (a pose weight became 84.1).
    bad = tmp_path / "last.pt"
    _flip_bytes_in_a_tensor(tiny_run / "checkpoints" / "last.pt", bad)
    with pytest.raises(checkpoint.CheckpointError, match="CRC") as exc:
        checkpoint.load_checkpoint_file(bad)
    assert str(bad) in str(exc.value) and "weights_only" not in str(exc.value)


def test_empty_checkpoint_says_so(tmp_path):
    empty = tmp_path / "last.pt"
    empty.write_bytes(b"")
    with pytest.raises(checkpoint.CheckpointError, match=r"empty \(0 bytes\)"):
        checkpoint.load_checkpoint_file(empty)


def test_full_disk_while_saving_a_checkpoint_names_the_file_and_leaves_nothing(tmp_path, monkeypatch):
    # A full disk reaches torch.save as a failed write on its file object; torch reports it only as
    # "iostream error" / "unexpected pos" (seen in CI), which names neither the file nor the cause.
    class FullDisk:
        def __init__(self, f):
            self.f, self.left = f, 4096

        def write(self, data):
            if len(data) > self.left:
                raise OSError(28, "No space left on device")
            self.left -= len(data)
            return self.f.write(data)

        def flush(self):
            self.f.flush()

    real = checkpoint.write_atomic
    monkeypatch.setattr(checkpoint, "write_atomic", lambda path, write: real(path, lambda f: write(FullDisk(f))))
    path = tmp_path / "last.pt"
    with pytest.raises(OSError, match=r"cannot write checkpoint .*last\.pt.*MiB free"):
        checkpoint.save_checkpoint_file({"w": torch.zeros(100_000)}, path)
    assert list(tmp_path.iterdir()) == []  # no torn file, no temp file


def test_foreign_pickle_gets_no_weights_only_hint(tmp_path):
    import argparse

    path = tmp_path / "foreign.pt"
    torch.save({"format": 1, "x": argparse.Namespace(a=1)}, path)  # not a tensor: weights_only refuses it
    with pytest.raises(checkpoint.CheckpointError) as exc:
        checkpoint.load_checkpoint_file(path)
    assert "weights_only" not in str(exc.value) and str(path) in str(exc.value)


def test_resume_from_a_corrupt_checkpoint_exits_with_its_name(tiny_run, tmp_path, capsys, monkeypatch):
    import shutil

    monkeypatch.setattr(train, "build_dataset", lambda cfg: TinyDataset(2))
    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    _flip_bytes_in_a_tensor(tiny_run / "checkpoints" / "last.pt", run / "checkpoints" / "last.pt")
    rc = cli.main(["train", "--run-dir", str(run), "--resume", "--steps", "2"])
    err = capsys.readouterr().err
    assert rc == cli.EXIT_ERROR and "last.pt" in err and "CRC" in err


# ------------------------------------------------------------------------------ work lost
def test_last_checkpoint_is_written_on_a_time_basis(tmp_path):
    # With numbered checkpoints far apart, last.pt still appears once autosave_minutes have
    # passed (here: any time at all), so a SIGKILL loses at most that much work.
    cfg = tiny_config(steps=3, checkpoint_every=1000, autosave_minutes=1e-9)
    trainer = train.Trainer(cfg, tmp_path / "run", dataset=TinyDataset(2), progress=False)
    saved = []
    original = trainer.save_checkpoint
    trainer.save_checkpoint = lambda name=None: saved.append((trainer.step, name)) or original(name)
    trainer.train()
    assert [s for s, n in saved if n == train.LAST_CHECKPOINT][:3] == [1, 2, 3]
    off = train.Trainer(
        tiny_config(steps=2, checkpoint_every=1000, autosave_minutes=0),
        tmp_path / "off",
        dataset=TinyDataset(2),
        progress=False,
    )
    calls = []
    off_save = off.save_checkpoint
    off.save_checkpoint = lambda name=None: calls.append(off.step) or off_save(name)
    off.train()
    assert calls == [2]  # only the final last.pt


def test_stale_temp_files_are_removed_at_start(tmp_path):
    run = tmp_path / "run"
    stale = run / "checkpoints" / ".last.pt.abc123.tmp"
    stale.parent.mkdir(parents=True)
    stale.write_bytes(b"x" * 100)
    train.Trainer(tiny_config(steps=1), run, dataset=TinyDataset(2), progress=False).train()
    assert not stale.exists()


# ------------------------------------------------------------------------------ validation
@pytest.mark.parametrize(
    "flag, value, field",
    [
        ("--lr", "inf", "lr"),
        ("--lr", "nan", "lr"),
        ("--lr", "0", "lr"),
        ("--ema-decay", "nan", "ema_decay"),
        ("--z-temperature", "inf", "z_temperature"),
        ("--autosave-minutes", "-1", "autosave_minutes"),
    ],
)
def test_numeric_options_must_be_finite(tmp_path, flag, value, field, capsys):
    rc = cli.main(["train", "--preset", "cpu-tiny", "--run-dir", str(tmp_path / "r"), flag, value])
    err = capsys.readouterr().err
    assert rc == cli.EXIT_ERROR and field in err
    assert not (tmp_path / "r").exists()  # nothing written that a later run would trip over


def test_weights_path_that_is_not_weights_is_a_named_error(tmp_path, capsys, monkeypatch):
    # The probe: a bare traceback. Now exit 2 and the file's name.
    bogus = tmp_path / "weights.pth"
    bogus.write_text("not a state dict")
    monkeypatch.setattr(train, "build_dataset", lambda cfg: TinyDataset(2))
    rc = cli.main(
        [
            "train",
            "--preset",
            "cpu-tiny",
            "--run-dir",
            str(tmp_path / "r"),
            "--weights-path",
            str(bogus),
            "--height",
            "32",
            "--width",
            "64",
        ]
    )
    err = capsys.readouterr().err
    assert rc == cli.EXIT_ERROR and str(bogus) in err and "not a torch state dict" in err


def test_weights_loader_names_the_file(tmp_path):
    from sfmdepth.models.depth import DepthNet

    bogus = tmp_path / "weights.pth"
    bogus.write_text("not a state dict")
    with pytest.raises(ValueError, match="not a torch state dict") as exc:
        DepthNet("resnet18", 0.125, weights_path=bogus)
    assert str(bogus) in str(exc.value)
    empty = tmp_path / "empty.pth"
    empty.write_bytes(b"")
    with pytest.raises(ValueError, match="empty"):
        DepthNet("resnet18", 0.125, weights_path=empty)


def test_non_finite_loss_names_only_existing_checkpoints(tmp_path, capsys, monkeypatch):
    def boom(self, *a, **k):
        raise train.NonFiniteLossError(1, "inverse/0", float("nan"))

    monkeypatch.setattr(train.Trainer, "train", boom)
    monkeypatch.setattr(train, "build_dataset", lambda cfg: TinyDataset(2))
    rc = cli.main(
        ["train", "--preset", "cpu-tiny", "--run-dir", str(tmp_path / "r"), "--height", "32", "--width", "64"]
    )
    err = capsys.readouterr().err
    assert rc == 3 and "no checkpoint had been written yet" in err


# ------------------------------------------------------------------------------ images
def test_16_bit_png_is_scaled_not_clipped(tmp_path):
    # The probe: a 16-bit PNG became 99.6 % white. 16-bit grey 0..65535 maps to 0..255.
    grey16 = (np.arange(64 * 32, dtype=np.uint32).reshape(32, 64) * 32).astype(np.uint16)
    path = tmp_path / "grey16.png"
    Image.fromarray(grey16).save(path)
    img, size = read_rgb_uint8(path)
    assert size == (64, 32) and img.shape == (3, 32, 64)
    expected = np.round(grey16.astype(np.float64) * 255.0 / 65535.0).astype(np.uint8)
    np.testing.assert_array_equal(img[0], expected)
    assert (img == 255).mean() < 0.01


def test_float_image_is_refused_by_name(tmp_path):
    path = tmp_path / "float.tif"
    Image.fromarray(np.random.default_rng(0).random((8, 8)).astype(np.float32), mode="F").save(path)
    from sfmdepth.data.errors import DataError

    with pytest.raises(DataError, match="floating-point"):
        read_rgb_uint8(path)


# ------------------------------------------------------------------------------ outputs
def test_predict_removes_older_predictions(tiny_run, tmp_path, kitti_sample, capsys):
    out = tmp_path / "pred"
    out.mkdir()
    for i in range(5):
        np.save(out / f"{i:06d}.npy", np.ones((4, 4), np.float32))
    split = tmp_path / "split.txt"
    split.write_text(
        "2011_09_26/2011_09_26_drive_0013_sync 0000000005 l\n2011_09_26/2011_09_26_drive_0013_sync 0000000010 l\n"
    )
    # A used folder is refused unless --overwrite (files.prepare_output_folder), which removes every
    # prediction file first: none of the earlier, longer split is scored with this one.
    with pytest.raises(FileExistsError, match="not empty"):
        predict.predict_split(tiny_run / "checkpoints" / "last.pt", kitti_sample, split, out, device="cpu")
    predict.predict_split(tiny_run / "checkpoints" / "last.pt", kitti_sample, split, out, device="cpu", overwrite=True)
    assert sorted(p.name for p in out.iterdir()) == ["000000.npy", "000001.npy"]
    assert "--overwrite removed 5 files" in capsys.readouterr().err


def test_atomic_write_follows_symlinks_and_spares_devices(tmp_path):
    target = tmp_path / "real.json"
    target.write_text("old")
    link = tmp_path / "link.json"
    link.symlink_to(target)
    files.write_text_atomic(link, "new")
    assert link.is_symlink() and target.read_text() == "new"
    files.write_text_atomic("/dev/null", "x")  # written through, the device node stays
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)
    with pytest.raises(IsADirectoryError):
        files.write_text_atomic(tmp_path, "x")
    assert not list(tmp_path.glob(".*.tmp"))


def test_atomic_write_uses_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        path = files.write_text_atomic(tmp_path / "a.txt", "x")
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644


# ------------------------------------------------------------------------------ parsers
def test_duplicate_calibration_key_is_an_error(tmp_path):
    from sfmdepth.data.errors import DataError
    from sfmdepth.data.kitti import intrinsics_from_calib

    path = tmp_path / "calib_cam_to_cam.txt"
    p = "P_rect_02: 721.5 0 609.5 44.8 0 721.5 172.8 0.2 0 0 1 0.003\n"
    path.write_text("S_rect_02: 1242 375\n" + p + p.replace("721.5", "700.0"))
    with pytest.raises(DataError, match=r"line 3: key `P_rect_02` appears twice \(first on line 2\)"):
        intrinsics_from_calib(path, 2)


def test_calibration_value_that_is_not_a_number_is_named(tmp_path):
    from sfmdepth.data.errors import DataError
    from sfmdepth.data.kitti import intrinsics_from_calib

    path = tmp_path / "calib_cam_to_cam.txt"
    path.write_text("S_rect_02: 1242 375\nP_rect_02: 721.5 0 609.5 44.8 0 721.5 17x2.8 0.2 0 0 1 0.003\n")
    with pytest.raises(DataError, match=r"line 2: `P_rect_02` has \"17x2.8\", which is not a number"):
        intrinsics_from_calib(path, 2)


def test_split_with_byte_order_mark_reads_the_first_path_cleanly(tmp_path):
    from sfmdepth.data.kitti import read_split

    path = tmp_path / "split.txt"
    path.write_bytes("\ufeff2011_09_26/2011_09_26_drive_0013_sync 0000000005 l\n".encode("utf-8"))
    (entry,) = read_split(path)
    assert entry.drive == "2011_09_26/2011_09_26_drive_0013_sync"


def test_split_with_an_invisible_character_is_refused(tmp_path):
    from sfmdepth.data.errors import DataError
    from sfmdepth.data.kitti import read_split

    path = tmp_path / "split.txt"
    path.write_text("2011_09_26/2011_09_26_drive_0013_sync 5 l\n2011_09_26/2011\u200b_drive 5 l\n")
    with pytest.raises(DataError, match="line 2.*invisible"):
        read_split(path)


def test_failed_run_does_not_block_the_next_one(tmp_path, capsys, monkeypatch):
    # A run that stops on its data (NaN images at step 1) leaves no checkpoint; the same command
    # again must start afresh, not ask for --resume.
    monkeypatch.setattr(train, "build_dataset", lambda cfg: TinyDataset(2, nan_index=0))
    args = [
        "train",
        "--preset",
        "cpu-tiny",
        "--run-dir",
        str(tmp_path / "r"),
        "--height",
        "32",
        "--width",
        "64",
        "--steps",
        "1",
        "--batch-size",
        "2",
    ]
    assert cli.main(args) == 3
    monkeypatch.setattr(train, "build_dataset", lambda cfg: TinyDataset(2))
    assert cli.main(args) == 0, capsys.readouterr().err
