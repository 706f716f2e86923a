"""The fourth hostile probe's findings on ``sfmdepth fit`` (issue 32): what is in --out is the
user's unless fit's record says it is fit's, options are never ignored on --resume, a start that
fails leaves the folder as it was, and every refusal names the way out."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from sfmdepth import cli, fit, train

INTRINSICS = {"fx": 50.0, "fy": 48.0, "cx": 35.0, "cy": 20.0}


@pytest.fixture
def clip(tmp_path):
    """8 frames of a noise texture sliding sideways (40x70) and their intrinsics JSON."""
    base = (np.random.default_rng(0).random((40, 90, 3)) * 255).astype(np.uint8)
    folder = tmp_path / "clip"
    folder.mkdir()
    for i in range(8):
        Image.fromarray(np.ascontiguousarray(base[:, i : i + 70])).save(folder / f"f{i}.png")
    intr = tmp_path / "intr.json"
    intr.write_text(json.dumps(INTRINSICS))
    return folder, intr


def _fit(folder, intr, out, *extra):
    args = ["fit", str(folder), "--intrinsics", str(intr), "--out", str(out), "--preset", "cpu-tiny"]
    init = [] if "--init" in extra else ["--init", fit.SCRATCH]
    return cli.main([*args, "--threads", "1", "--no-progress", *init, *extra])


def _tree(folder):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def test_a_users_run_and_depth_folders_without_a_record_are_refused(clip, tmp_path, capsys, one_torch_thread):
    # BAD 1: the names fit uses (run/, depth/) do not make a folder fit's; only fit.json does.
    folder, intr = clip
    out = tmp_path / "mine"
    (out / "run" / "checkpoints").mkdir(parents=True)
    (out / "run" / "checkpoints" / "last.pt").write_bytes(b"my model")
    (out / "depth").mkdir()
    (out / "depth" / "f0_depth.npy").write_bytes(b"my depth")
    before = _tree(out)
    assert _fit(folder, intr, out, "--steps", "1") == cli.EXIT_ERROR
    assert "holds no fit" in capsys.readouterr().err
    assert _tree(out) == before and (out / "run/checkpoints/last.pt").read_bytes() == b"my model"


def test_force_removes_only_what_fit_wrote(clip, tmp_path, capsys, one_torch_thread):
    folder, intr = clip
    out = tmp_path / "fit"
    assert _fit(folder, intr, out, "--steps", "1") == 0
    (out / "depth" / "notes.txt").write_text("mine")
    (out / "run" / "my_plot.png").write_bytes(b"mine")
    assert _fit(folder, intr, out, "--steps", "1", "--force") == 0
    assert (out / "depth" / "notes.txt").read_text() == "mine" and (out / "run" / "my_plot.png").read_bytes() == b"mine"
    assert "--force kept 2 files" in capsys.readouterr().err
    assert json.loads((out / fit.FIT_FILE).read_text())["status"] == "done"


def test_an_absurd_budget_is_a_named_error(clip, tmp_path, capsys):
    folder, intr = clip
    assert _fit(folder, intr, tmp_path / "o", "--minutes", "1e308") == cli.EXIT_ERROR
    err = capsys.readouterr().err
    assert "--minutes must be" in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


def test_a_kitti_drive_without_the_camera_names_the_missing_folder(tmp_path, capsys):
    drive = tmp_path / "2011_09_26" / "2011_09_26_drive_0001_sync"
    (drive / "image_02" / "data").mkdir(parents=True)
    assert cli.main(["fit", str(drive), "--out", str(tmp_path / "o"), "--camera", "3", "--no-progress"]) != 0
    err = capsys.readouterr().err
    assert "image_03/data" in err and "--camera 2" in err


@pytest.mark.parametrize(
    "option", [["--preset", "cpu-tiny"], ["--format", "npy,kitti"], ["--seed", "3"], ["--camera", "2"]]
)
def test_resume_refuses_options_that_would_change_the_fit(tmp_path, capsys, option):
    out = tmp_path / "fit"
    out.mkdir()
    (out / fit.FIT_FILE).write_text(json.dumps({"status": "training", "input": str(tmp_path)}))
    assert cli.main(["fit", "--resume", "--out", str(out), "--no-progress", *option]) == cli.EXIT_ERROR
    assert option[0] in capsys.readouterr().err


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--init", "no_such.pt"], "no_such.pt"),  # a bad --init, found when training starts
        (["--set", "batch_size=64"], "fewer than one batch"),  # a batch larger than the clip
    ],
)
def test_a_start_that_fails_leaves_no_half_record(clip, tmp_path, capsys, one_torch_thread, extra, message):
    folder, intr = clip
    out = tmp_path / "new"
    assert _fit(folder, intr, out, "--steps", "1", *extra) == cli.EXIT_ERROR
    assert message in capsys.readouterr().err
    assert not out.exists()  # made by the command, removed again
    kept = tmp_path / "kept"
    kept.mkdir()
    assert _fit(folder, intr, kept, "--steps", "1", *extra) == cli.EXIT_ERROR
    assert kept.is_dir() and _tree(kept) == []
    # The corrected command runs without --force.
    assert _fit(folder, intr, kept, "--steps", "1") == 0


def test_frames_removed_before_a_resume_are_noticed(clip, tmp_path, capsys, monkeypatch, one_torch_thread):
    folder, intr = clip
    out = tmp_path / "fit"
    real_step = train.Trainer.train_step

    def dying_step(self, batch):
        if self.step == 2:
            raise SystemExit(137)
        return real_step(self, batch)

    monkeypatch.setattr(train.Trainer, "train_step", dying_step)
    with pytest.raises(SystemExit):
        _fit(folder, intr, out, "--steps", "4", "--set", "autosave_minutes=1e-6")
    monkeypatch.setattr(train.Trainer, "train_step", real_step)
    (folder / "f7.png").unlink()
    assert cli.main(["fit", "--resume", "--out", str(out), "--no-progress", "--threads", "1"]) == cli.EXIT_ERROR
    err = capsys.readouterr().err
    assert "now has 7 frames" in err and "started on 8" in err


def test_ctrl_c_while_the_depth_is_written_names_resume(clip, tmp_path, capsys, monkeypatch, one_torch_thread):
    folder, intr = clip
    out = tmp_path / "fit"

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(fit, "infer", interrupted)
    assert _fit(folder, intr, out, "--steps", "1") == 130
    assert f"sfmdepth fit --resume --out {out}" in capsys.readouterr().err
    assert json.loads((out / fit.FIT_FILE).read_text())["status"] == "writing depth"
    monkeypatch.undo()
    assert cli.main(["fit", "--resume", "--out", str(out), "--no-progress", "--threads", "1"]) == 0


def test_camera_height_reaches_the_depth_files_and_the_record(clip, tmp_path, monkeypatch, one_torch_thread):
    # fit passes --camera-height to infer, which owns the ground finder (tests/export/test_metric_scale.py
    # checks the metres); here the tiny net's depth has no road, so infer's refusal is the evidence
    # that the option arrived, and the record keeps it for a resume.
    folder, intr = clip
    seen = {}
    real = fit.infer

    def spy(*args, **kwargs):
        seen["camera_height"] = kwargs.get("camera_height")
        seen["scale_per_clip"] = kwargs.get("scale_per_clip")
        return real(*args, **kwargs)

    monkeypatch.setattr(fit, "infer", spy)
    out = tmp_path / "fit"
    rc = _fit(folder, intr, out, "--steps", "1", "--camera-height", "1.65")
    # A scale per frame by default (the net's depth is normalised per frame; docs/studies.md).
    assert seen == {"camera_height": 1.65, "scale_per_clip": False}
    record = json.loads((out / fit.FIT_FILE).read_text())
    assert record["camera_height_m"] == 1.65 and record["camera_height_per"] == "frame"
    assert rc in (0, cli.EXIT_ERROR)  # metres, or the named refusal when no road is found
    out2 = tmp_path / "fit-clip"
    _fit(folder, intr, out2, "--steps", "1", "--camera-height", "1.65", "--scale-per-clip")
    assert seen["scale_per_clip"] is True
    assert json.loads((out2 / fit.FIT_FILE).read_text())["camera_height_per"] == "clip"
    assert _fit(folder, intr, tmp_path / "bad", "--steps", "1", "--camera-height", "-1") == cli.EXIT_ERROR
    assert _fit(folder, intr, tmp_path / "bad2", "--steps", "1", "--scale-per-clip") == cli.EXIT_ERROR


def test_the_training_set_of_a_vfr_video_is_its_stored_frames(tmp_path):
    # train --dataset video and fit decode through VideoFolderDataset: the 9-frame VFR clip of the
    # probe must give 9 frames (7 triplets), each frame once, in order (its grey level), not 81.
    from test_fourth_probe import _vfr_video

    from sfmdepth.data.folder import VideoFolderDataset

    video, levels = _vfr_video(tmp_path / "clip")
    intr = tmp_path / "intr.json"
    intr.write_text(json.dumps({"fx": 50.0, "fy": 50.0, "cx": 31.5, "cy": 15.5}))
    ds = VideoFolderDataset(video, intr, 32, 64)
    assert ds.num_frames == len(levels) and len(ds) == len(levels) - 2
    means = [float(ds.frame_uint8(i).mean()) for i in range(ds.num_frames)]
    assert np.allclose(means, levels, atol=4), means


CLIPS = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "kitti_clips"


@pytest.mark.parametrize("command", ["infer", "predict"])
def test_a_refused_infer_or_predict_leaves_no_empty_folder(tmp_path, capsys, command):
    # The output folder is made (and locked) before the checkpoint is read: a missing checkpoint
    # must not leave an empty folder behind (inside the input, even, for a folder of frames).
    out = tmp_path / "new" / "out"
    if command == "infer":
        frames = tmp_path / "frames"
        frames.mkdir()
        Image.fromarray(np.zeros((8, 8, 3), np.uint8)).save(frames / "a.png")
        argv = ["infer", str(frames)]
    else:
        if not CLIPS.is_dir():
            pytest.skip(f"{CLIPS} is absent (the real clip of ../shared/data)")
        split = tmp_path / "split.txt"
        split.write_text("2011_09_26/2011_09_26_tracking_0001_sync 0000000002 l\n")
        argv = ["predict", "--data", str(CLIPS), "--split", str(split)]
    assert cli.main([*argv, "--checkpoint", str(tmp_path / "missing.pt"), "--out", str(out)]) != 0
    assert "missing.pt" in capsys.readouterr().err
    assert not (tmp_path / "new").exists()
