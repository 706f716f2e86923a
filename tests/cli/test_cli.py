"""``sfmdepth`` CLI: train/predict/infer/eval end to end, on real KITTI frames, and bad input."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from sfmdepth import cli, config, predict, train


DRIVE = "2011_09_26/2011_09_26_drive_0013_sync"


@pytest.fixture(autouse=True)
def _one_thread(one_torch_thread):
    yield


def _split(path: Path, frames: list[int]) -> Path:
    path.write_text("".join(f"{DRIVE} {f:010d} l\n" for f in frames))
    return path


def test_real_kitti_chain_train_predict_eval(tmp_path, kitti_sample, capsys):
    # The whole chain on real data: train 2 steps through the KITTI loader on drive-0013 frames
    # 1..10 (each has both neighbours among frames 0..11), predict the Eigen test frames 5 and 10,
    # evaluate them with kitti-eval against their LiDAR ground truth.
    pytest.importorskip("warpcore.kitti", reason="kitti-eval Python module not built")
    train_split = _split(tmp_path / "train.txt", list(range(1, 11)))
    test_split = _split(tmp_path / "test.txt", [5, 10])
    run = tmp_path / "run"
    rc = cli.main(
        [
            "train",
            "--preset",
            "cpu-tiny",
            "--run-dir",
            str(run),
            "--dataset",
            "kitti",
            "--data",
            str(kitti_sample),
            "--split",
            str(train_split),
            "--steps",
            "2",
            "--batch-size",
            "2",
            "--no-progress",
        ]
    )
    assert rc == 0
    saved = json.loads((run / "config.json").read_text())
    assert saved["steps"] == 2 and saved["split"] == str(train_split) and saved["height"] == 32
    pred = tmp_path / "pred"
    assert (
        cli.main(
            [
                "predict",
                "--checkpoint",
                str(run / "checkpoints" / "last.pt"),
                "--data",
                str(kitti_sample),
                "--split",
                str(test_split),
                "--out",
                str(pred),
                "--device",
                "cpu",
            ]
        )
        == 0
    )
    files = sorted(p.name for p in pred.iterdir())
    assert files == ["000000.npy", "000001.npy"]  # split order, named by split index
    depths = [np.load(pred / f) for f in files]
    for d in depths:
        assert d.dtype == np.float32 and d.shape == (32, 64) and np.all(d > 0) and np.all(np.isfinite(d))
    # Prediction = the EMA net's fused depth of the resized image: recompute it independently.
    from sfmdepth.data.image_io import load_rgb
    from sfmdepth.models import DepthNet, depth_from_disps

    ckpt = train.load_checkpoint_file(run / "checkpoints" / "last.pt")
    net = DepthNet("resnet18", 0.125)
    net.load_state_dict(ckpt["ema_depth"])
    net.eval()
    img = torch.from_numpy(load_rgb(kitti_sample / DRIVE / "image_02/data/0000000010.png", 32, 64))[None]
    with torch.no_grad():
        ref = depth_from_disps(net(img), 32, 64)[0, 0].numpy()
    np.testing.assert_allclose(depths[1], ref, rtol=1e-5, atol=1e-6)

    report = tmp_path / "metrics.json"
    rc = cli.main(
        [
            "eval",
            "--split",
            str(test_split),
            "--gt",
            str(kitti_sample),
            "--pred",
            str(pred),
            "--pred-kind",
            "depth",
            "--json",
            str(report),
        ]
    )
    assert rc == 0
    metrics = json.loads(report.read_text())
    assert metrics["n_frames"] == 2
    for key in ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"):
        assert math.isfinite(metrics[key]), key
    assert 0 < metrics["abs_rel"] and 0 <= metrics["a1"] <= 1


def test_predict_missing_checkpoint(tmp_path, kitti_sample, capsys):
    split = _split(tmp_path / "s.txt", [5])
    rc = cli.main(
        [
            "predict",
            "--checkpoint",
            str(tmp_path / "nope.pt"),
            "--data",
            str(kitti_sample),
            "--split",
            str(split),
            "--out",
            str(tmp_path / "p"),
        ]
    )
    err = capsys.readouterr().err
    assert rc == cli.EXIT_ERROR and "checkpoint not found" in err and "nope.pt" in err


def test_predict_bad_split_names_line_and_file(tmp_path, kitti_sample, tiny_checkpoint, capsys):
    # Frame 99 is not in the sample: the error must name the split line (2) and the missing image,
    # and nothing is written.
    split = tmp_path / "s.txt"
    split.write_text(f"{DRIVE} 0000000005 l\n{DRIVE} 0000000099 l\n")
    out = tmp_path / "p"
    rc = cli.main(
        [
            "predict",
            "--checkpoint",
            str(tiny_checkpoint),
            "--data",
            str(kitti_sample),
            "--split",
            str(split),
            "--out",
            str(out),
        ]
    )
    err = capsys.readouterr().err
    assert rc == cli.EXIT_ERROR
    assert "s.txt:2" in err and "0000000099.png" in err
    assert not out.exists()


def test_predict_malformed_split(tmp_path, tiny_checkpoint, capsys):
    split = tmp_path / "bad.txt"
    split.write_text("this is not a split line\n")
    rc = cli.main(
        [
            "predict",
            "--checkpoint",
            str(tiny_checkpoint),
            "--data",
            str(tmp_path),
            "--split",
            str(split),
            "--out",
            str(tmp_path / "p"),
        ]
    )
    err = capsys.readouterr().err
    assert rc == cli.EXIT_ERROR and "bad.txt" in err


def test_train_wrong_size(tmp_path, capsys):
    rc = cli.main(["train", "--preset", "cpu-tiny", "--run-dir", str(tmp_path / "r"), "--height", "100"])
    err = capsys.readouterr().err
    assert rc == cli.EXIT_ERROR and "multiples of 32" in err and "100x" in err


def test_train_missing_data(tmp_path, capsys):
    rc = cli.main(["train", "--preset", "cpu-tiny", "--run-dir", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert rc == cli.EXIT_ERROR and "--data" in err and "--split" in err


def test_resume_without_run(tmp_path, capsys):
    rc = cli.main(["train", "--run-dir", str(tmp_path / "nothing"), "--resume"])
    err = capsys.readouterr().err
    assert rc == cli.EXIT_ERROR and "config.json not found" in err


def test_paper_switches_reach_the_config():
    # The four switches of the paper (Table 3 rows, ablations) map to the config fields.
    import argparse

    p = argparse.ArgumentParser()
    config.add_arguments(p)
    args = p.parse_args(
        ["--run-dir", "x", "--reduction", "avg", "--no-forward", "--no-translation", "--z-temperature", "4"]
    )
    cfg = config.config_from_args(args)
    assert (cfg.reduction, cfg.forward, cfg.translation, cfg.z_temperature) == ("avg", False, False, 4.0)
    default = config.config_from_args(p.parse_args(["--run-dir", "x"]))
    assert (default.reduction, default.forward, default.translation, default.z_temperature) == ("min", True, True, None)


def test_paper_preset_is_design_md():
    # docs/design.md "Training": ResNet-50, 128×416, batch 8, NAdam 1e-4 (0.9, 0.999) 1e-8, EMA 0.9997,
    # checkpoints every 5100 steps; Luo (2019) trained from scratch.
    cfg = config.config_from_preset("paper")
    assert (cfg.encoder, cfg.height, cfg.width, cfg.batch_size) == ("resnet50", 128, 416, 8)
    assert (cfg.lr, cfg.betas, cfg.eps, cfg.ema_decay, cfg.checkpoint_every) == (1e-4, (0.9, 0.999), 1e-8, 0.9997, 5100)
    assert cfg.width_mult == 1.0 and not cfg.weights_path
    assert config.TrainConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    with pytest.raises(ValueError, match="unknown config keys"):
        config.TrainConfig.from_dict({**cfg.to_dict(), "lr_typo": 1})


def test_infer_image_folder_and_video(tmp_path, tiny_checkpoint):
    # Three ways in: one image, a folder, a video. Outputs at the input's size; the PNG is exactly
    # the colour map of 1/depth from the .npy written beside it.
    rng = np.random.default_rng(0)
    frames = [(rng.random((40, 70, 3)) * 255).astype(np.uint8) for _ in range(3)]
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, f in enumerate(frames):
        Image.fromarray(f).save(folder / f"f{i}.png")
    out = tmp_path / "out_img"
    assert (
        cli.main(
            [
                "infer",
                str(folder / "f0.png"),
                "--checkpoint",
                str(tiny_checkpoint),
                "--out",
                str(out),
                "--device",
                "cpu",
            ]
        )
        == 0
    )
    png, npy = np.asarray(Image.open(out / "f0_disp.png")), np.load(out / "f0_depth.npy")
    assert png.shape == (40, 70, 3) and npy.shape == (40, 70) and npy.dtype == np.float32
    np.testing.assert_array_equal(png, predict.rgb_from_disp(1.0 / npy))

    out = tmp_path / "out_dir"
    assert cli.main(["infer", str(folder), "--checkpoint", str(tiny_checkpoint), "--out", str(out)]) == 0
    assert sorted(p.name for p in out.glob("*_disp.png")) == ["f0_disp.png", "f1_disp.png", "f2_disp.png"]
    # The same image gives the same depth alone or in a batch of three.
    np.testing.assert_allclose(np.load(out / "f0_depth.npy"), npy, rtol=1e-5)

    import imageio.v3 as iio

    video = tmp_path / "clip.gif"
    iio.imwrite(video, np.stack(frames), duration=100, loop=0)
    out = tmp_path / "out_vid"
    assert cli.main(["infer", str(video), "--checkpoint", str(tiny_checkpoint), "--out", str(out)]) == 0
    assert sorted(p.name for p in out.glob("*_depth.npy")) == [f"frame_{i:06d}_depth.npy" for i in range(3)]


def test_infer_bad_inputs(tmp_path, tiny_checkpoint, capsys):
    assert (
        cli.main(
            ["infer", str(tmp_path / "none.png"), "--checkpoint", str(tiny_checkpoint), "--out", str(tmp_path / "o")]
        )
        == cli.EXIT_ERROR
    )
    assert "none.png" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert (
        cli.main(["infer", str(tmp_path / "empty"), "--checkpoint", str(tiny_checkpoint), "--out", str(tmp_path / "o")])
        == cli.EXIT_ERROR
    )
    assert "contains no images" in capsys.readouterr().err
    (tmp_path / "notes.txt").write_text("x")
    assert (
        cli.main(
            ["infer", str(tmp_path / "notes.txt"), "--checkpoint", str(tiny_checkpoint), "--out", str(tmp_path / "o")]
        )
        == cli.EXIT_ERROR
    )
    assert "not an image" in capsys.readouterr().err


def test_colour_map_anchors():
    # 0 -> the darkest anchor, >= the 95th percentile -> the brightest; brightness grows with
    # disparity (near = bright).
    disp = np.linspace(0, 1, 101, dtype=np.float32).reshape(1, 101)
    rgb = predict.rgb_from_disp(disp)
    assert tuple(rgb[0, 0]) == (0, 0, 4) and tuple(rgb[0, -1]) == (252, 253, 191)
    assert tuple(rgb[0, 95]) == (252, 253, 191)
    lum = rgb[0].astype(float) @ np.array([0.299, 0.587, 0.114])
    assert np.all(np.diff(lum[:96]) >= -1e-9)


@pytest.mark.parametrize("value", ["-1", "100000"])
def test_threads_out_of_range_is_refused(tmp_path, value, capsys):
    # --threads bounds torch's intra-op pool: a negative or absurd count is a named error, not a
    # machine full of threads.
    rc = cli.main(["train", "--preset", "cpu-tiny", "--run-dir", str(tmp_path / "r"), "--threads", value])
    err = capsys.readouterr().err
    assert rc == cli.EXIT_ERROR and "--threads" in err and value in err


def test_threads_sets_torchs_pool(tmp_path, tiny_checkpoint, kitti_sample, monkeypatch):
    seen = []
    monkeypatch.setattr(torch, "set_num_threads", lambda n: seen.append(n))
    split = _split(tmp_path / "s.txt", [5])
    rc = cli.main(
        [
            "predict",
            "--checkpoint",
            str(tiny_checkpoint),
            "--data",
            str(kitti_sample),
            "--split",
            str(split),
            "--out",
            str(tmp_path / "p"),
            "--threads",
            "1",
            "--device",
            "cpu",
        ]
    )
    assert rc == 0 and seen == [1]


def test_recipe_options_reach_the_config():
    import argparse

    p = argparse.ArgumentParser()
    config.add_arguments(p)
    args = p.parse_args(
        [
            "--run-dir",
            "x",
            "--preset",
            "cpu-small",
            "--pose-scale",
            "0.1",
            "--translation-warmup",
            "50",
            "--tau-weight",
            "2",
            "--automask",
            "--lr-schedule",
            "cosine",
            "--pose-width",
            "1",
        ]
    )
    cfg = config.config_from_args(args)
    assert (cfg.pose_scale, cfg.translation_warmup, cfg.tau_weight, cfg.automask, cfg.lr_schedule, cfg.pose_width) == (
        0.1,
        50,
        2.0,
        True,
        "cosine",
        1.0,
    )
