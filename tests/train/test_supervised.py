"""The supervised ceiling (``supervision="depth"``, docs/recipes.md): its option, the true depth
the KITTI loader returns for it, and a tiny training run.

Data: one synthetic KITTI-format drive of 6 frames at 128×64 (``sfmdepth synth``: dense true
depth in ``depth_02/`` and a LiDAR scan per frame), made once for the module; train lines are
frames 1–4. Training runs at the ``cpu-tiny`` size 32×64, so the true depth is halved in height
and width.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

import warpcore.kitti as wk
from sfmdepth import cli, train
from sfmdepth.config import PRESETS, config_from_preset
from sfmdepth.data import DataError, KittiRawDataset
from sfmdepth.data.augment import draw_params, rng_for
from sfmdepth.data.kitti import read_split, resize_depth_nearest
from sfmdepth.data.synth import synthesize
from sfmdepth.losses import supervised_objective

from tinydata import HEIGHT, WIDTH, TinyDataset, tiny_config

DRIVE = "2000_01_01/2000_01_01_drive_0001_sync"


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory) -> Path:
    return synthesize(
        tmp_path_factory.mktemp("synth") / "kitti",
        seed=1,
        num_drives=1,
        frames_per_drive=6,
        width=128,
        height=64,
        num_test_drives=0,
    )


@pytest.fixture
def synth_copy(synth_root, tmp_path) -> Path:
    """A copy the test may delete files from."""
    return Path(shutil.copytree(synth_root, tmp_path / "kitti"))


def _npy_depth(root: Path, frame: int) -> np.ndarray:
    return np.load(root / DRIVE / "depth_02" / "data" / f"{frame:010d}.npy")


# ----------------------------------------------------------------------------- the option


def test_every_preset_is_photometric_and_depth_needs_the_kitti_layout(tmp_path, capsys):
    # The ceiling is never on by default: every preset keeps the paper's self-supervision.
    assert all(config_from_preset(name).supervision == "photometric" for name in PRESETS)
    assert config_from_preset("cpu-tiny", supervision="depth").supervision == "depth"
    # The true depth is read from the KITTI layout only (depth_0x/ or velodyne_points/): any other
    # dataset is refused by the config, before data or nets are touched.
    for dataset in ("video", "cityscapes", "cityscapes+kitti"):
        with pytest.raises(
            ValueError, match="supervision='depth' needs dataset 'kitti'.*" + dataset.replace("+", r"\+")
        ):
            config_from_preset("cpu-tiny", dataset=dataset, supervision="depth")
    argv = ["train", "--preset", "cpu-tiny", "--run-dir", str(tmp_path / "run"), "--dataset", "video"]
    assert cli.main([*argv, "--supervision", "depth"]) == cli.EXIT_ERROR
    assert "supervision='depth' needs dataset 'kitti'" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()
    with pytest.raises(ValueError, match="supervision must be one of"):
        config_from_preset("cpu-tiny", supervision="lidar")


# ----------------------------------------------------------------------------- the true depth


def test_nearest_resize_takes_the_centre_pixel_and_never_blends():
    # Output pixel i takes input pixel ⌊(i + 0.5)·n_in/n_out⌋: for a 3× reduction that is 3i + 1,
    # the centre of its 3×3 cell; for a 2× enlargement, i // 2 (each value fills a 2×2 block).
    x = np.arange(9 * 12, dtype=np.float32).reshape(9, 12)
    np.testing.assert_array_equal(resize_depth_nearest(x, 3, 4), x[1::3, 1::3])
    np.testing.assert_array_equal(resize_depth_nearest(x, 18, 24), np.repeat(np.repeat(x, 2, 0), 2, 1))
    np.testing.assert_array_equal(resize_depth_nearest(x, 9, 12), x)
    # A LiDAR-like map (5 % of the pixels hold a depth, the rest 0) reduced 2.5× (120×390 ->
    # 48×156): every output is one input value or 0 (no depth between a point and "no data"), and
    # the output is a plain sample of the input pixels, so its valid fraction is a binomial
    # estimate of 5 % over 7488 pixels (std 0.25 %): within 1 % of it.
    rng = np.random.default_rng(0)
    sparse = np.where(rng.uniform(size=(120, 390)) < 0.05, rng.uniform(2, 80, (120, 390)), 0).astype(np.float32)
    small = resize_depth_nearest(sparse, 48, 156)
    assert small.dtype == np.float32 and small.shape == (48, 156)
    assert set(np.unique(small)) <= set(np.unique(sparse))
    assert abs((small > 0).mean() - 0.05) < 0.01
    # Bilinear resizing, for contrast, invents depths where points meet "no data".
    blended = torch.nn.functional.interpolate(torch.from_numpy(sparse)[None, None], size=(48, 156), mode="bilinear")
    assert not set(np.unique(blended.numpy())) <= set(np.unique(sparse))


def test_samples_carry_the_true_depth_flipped_with_the_image(synth_root):
    # Each sample's depth_gt is the generator's dense map of its target frame brought to 32×64 by
    # resize_depth_nearest, mirrored exactly when that sample's augmentation draw flips, which is
    # also when its K is mirrored (cx -> W − 1 − cx): depth and image flip together.
    split = synth_root / "train_files.txt"
    plain = KittiRawDataset(synth_root, split, HEIGHT, WIDTH, augment=False, depth_gt=True)
    aug = KittiRawDataset(synth_root, split, HEIGHT, WIDTH, augment=True, seed=5, depth_gt=True)
    flips = set()
    for epoch in range(3):
        aug.set_epoch(epoch)
        for i, entry in enumerate(plain.entries):
            want = resize_depth_nearest(_npy_depth(synth_root, entry.frame), HEIGHT, WIDTH)
            s0, s1 = plain[i], aug[i]
            assert s0["depth_gt"].shape == (1, HEIGHT, WIDTH) and s0["depth_gt"].dtype == torch.float32
            np.testing.assert_array_equal(s0["depth_gt"][0].numpy(), want)
            flip = draw_params(rng_for(5, i, epoch)).flip
            flips.add(flip)
            np.testing.assert_array_equal(s1["depth_gt"][0].numpy(), want[:, ::-1] if flip else want)
            cx = float(plain.intrinsics(i)[0, 2])
            assert float(s1["K"][0, 2]) == pytest.approx(WIDTH - 1 - cx if flip else cx)
    assert flips == {True, False}  # both branches were exercised
    # Without supervision=depth the schema is unchanged.
    assert "depth_gt" not in KittiRawDataset(synth_root, split, HEIGHT, WIDTH)[0]


def test_without_dense_maps_the_velodyne_scan_is_projected(synth_copy):
    # Real KITTI has no depth_02/: the LiDAR scan, projected by kitti-eval for camera 2, then
    # brought to the training size by the same nearest rule. It stays sparse: fewer valid pixels
    # than the dense map (the scanner has 64 beams and no return from the sky).
    split = synth_copy / "train_files.txt"
    entry = read_split(split)[1]
    dense = resize_depth_nearest(_npy_depth(synth_copy, entry.frame), HEIGHT, WIDTH)
    shutil.rmtree(synth_copy / DRIVE / "depth_02")
    ds = KittiRawDataset(synth_copy, split, HEIGHT, WIDTH, depth_gt=True)
    velo = wk.gt_depth_from_velodyne(entry.velodyne_path(synth_copy), synth_copy / entry.date, 2)
    got = ds[1]["depth_gt"][0].numpy()
    np.testing.assert_array_equal(got, resize_depth_nearest(velo, HEIGHT, WIDTH))
    assert 0 < (got > 0).mean() < (dense > 0).mean()


def test_a_frame_without_true_depth_is_an_error_naming_it(synth_copy):
    # Frame 2 (split line 2) loses both sources: the error comes when the dataset is built (not
    # mid-training) and names the split line, the frame and both paths tried.
    (synth_copy / DRIVE / "depth_02" / "data" / "0000000002.npy").unlink()
    velo = synth_copy / DRIVE / "velodyne_points" / "data" / "0000000002.bin"
    velo.unlink()
    split = synth_copy / "train_files.txt"
    with pytest.raises(DataError) as err:
        KittiRawDataset(synth_copy, split, HEIGHT, WIDTH, depth_gt=True)
    msg = str(err.value)
    assert f"{split} line 2" in msg and "frame 2" in msg
    assert str(synth_copy / DRIVE / "depth_02" / "data" / "0000000002.npy") in msg and str(velo) in msg
    # The same data are fine for the photometric objective, which needs no true depth.
    assert len(KittiRawDataset(synth_copy, split, HEIGHT, WIDTH)) == len(read_split(split))
    # And through the trainer: build_dataset raises before any step.
    cfg = tiny_config(data=str(synth_copy), split=str(split), supervision="depth", steps=1)
    with pytest.raises(DataError, match="frame 2"):
        train.Trainer(cfg, synth_copy.parent / "run", progress=False)


# ----------------------------------------------------------------------------- training


def test_supervised_training_skips_the_pose_net_and_lowers_the_loss(synth_root, tmp_path, monkeypatch):
    # cpu-tiny on the synthetic drive's 4 training lines (batch 2, no augmentation, lr 1e-3):
    # 10 steps must at least halve the supervised loss on a fixed batch of all 4 frames (observed
    # 3.32 -> 0.99: the net fits 4 frames fast, and an untrained one is far off); the pose net is
    # never called and its weights stay as initialised; the photometric objective is never
    # computed (monkeypatched to fail); the checkpoint still holds a pose net.
    import sfmdepth.losses as losses

    def no_photometric(*a, **k):
        raise AssertionError("the photometric objective was computed")

    monkeypatch.setattr(losses, "objective", no_photometric)
    cfg = tiny_config(
        data=str(synth_root),
        split=str(synth_root / "train_files.txt"),
        supervision="depth",
        augment=False,
        steps=10,
        lr=1e-3,
    )
    trainer = train.Trainer(cfg, tmp_path / "run", progress=False)
    calls = []
    trainer.pose_net.register_forward_pre_hook(lambda *a: calls.append(1))
    pose_before = {k: v.clone() for k, v in trainer.pose_net.state_dict().items()}
    fixed = torch.utils.data.default_collate([trainer.dataset[i] for i in range(len(trainer.dataset))])

    def loss_on_fixed() -> float:
        net = trainer.depth_net
        with torch.no_grad():
            was = {m: m.momentum for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d)}
            for m in was:
                m.momentum = 0.0  # batch statistics, but leave the running ones alone
            net.train()
            value = float(supervised_objective(net(fixed["img_tgt"]), fixed["depth_gt"])["total"])
            for m, mom in was.items():
                m.momentum = mom
        return value

    before = loss_on_fixed()
    assert trainer.train() == 0
    after = loss_on_fixed()
    assert calls == []
    assert all(torch.equal(pose_before[k], v) for k, v in trainer.pose_net.state_dict().items())
    assert after < 0.5 * before, (before, after)
    ckpt = train.load_checkpoint_file(tmp_path / "run" / "checkpoints" / "last.pt")
    assert "pose_net" in ckpt and ckpt["config"]["supervision"] == "depth"


def test_a_batch_without_true_depth_is_refused(tmp_path):
    # An in-memory dataset that does not provide depth_gt cannot train the ceiling.
    trainer = train.Trainer(tiny_config(supervision="depth", steps=1), tmp_path / "run", dataset=TinyDataset(2))
    with pytest.raises(ValueError, match="depth_gt"):
        trainer.train()
