"""Augmentation invariants: flip twice = identity, K consistent with the flipped image, one draw
shared by the three frames, determinism from (seed, epoch, index)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from sfmdepth import config
from sfmdepth.data import KittiRawDataset, build_dataset, load_rgb
from sfmdepth.data.augment import (
    BRIGHTNESS_RANGE,
    CONTRAST_RANGE,
    GAIN_RANGE,
    AugmentParams,
    augment_sample,
    draw_params,
    flip_horizontal,
    flip_intrinsics,
    rng_for,
)

DRIVE = "2011_09_26/2011_09_26_drive_0013_sync"
K_TRAIN = np.array([[241.67, 0.0, 204.17], [0.0, 246.28, 59.0], [0.0, 0.0, 1.0]])


def test_flip_twice_is_identity():
    rng = np.random.default_rng(0)
    img = rng.uniform(size=(2, 3, 16, 21)).astype(np.float32)
    K = K_TRAIN.copy()
    K[0, 1] = 0.3  # a skew, to see that it is flipped back too
    img2, K2 = flip_horizontal(*flip_horizontal(img, K))
    np.testing.assert_array_equal(img2, img)
    np.testing.assert_array_equal(K2, K)
    # One flip is a mirror: column u goes to W − 1 − u.
    once, K1 = flip_horizontal(img, K)
    np.testing.assert_array_equal(once[..., 3], img[..., 21 - 1 - 3])
    assert K1[0, 2] == pytest.approx(20 - 204.17)


def test_flipped_K_projects_onto_the_mirrored_pixels(kitti_sample):
    # A point X seen at pixel (u, v) by K is, in the mirrored camera (x → −x), the point
    # (−x, y, z); projected with the flipped K it must land on W − 1 − u, where the flipped image
    # shows the very pixel that was at u. Checked on real image content at integer pixels.
    img = load_rgb(kitti_sample / DRIVE / "image_02" / "data" / "0000000005.png", 128, 416)
    img_f, K_f = flip_horizontal(img, K_TRAIN)
    rng = np.random.default_rng(1)
    for _ in range(20):
        u, v, z = int(rng.integers(0, 416)), int(rng.integers(0, 128)), float(rng.uniform(2, 60))
        X = z * np.linalg.solve(K_TRAIN, [u, v, 1.0])
        p = K_f @ (X * [-1.0, 1.0, 1.0])
        u_f, v_f = p[0] / p[2], p[1] / p[2]
        assert u_f == pytest.approx(415 - u) and v_f == pytest.approx(v)
        np.testing.assert_array_equal(img_f[:, v, round(u_f)], img[:, v, u])


def test_flip_intrinsics_formula():
    # docs/design.md: a horizontal flip maps cx → W − 1 − cx; fx, fy, cy unchanged.
    K_f = flip_intrinsics(K_TRAIN, 416)
    np.testing.assert_allclose(K_f, [[241.67, 0, 415 - 204.17], [0, 246.28, 59.0], [0, 0, 1]])


def test_one_draw_for_the_three_frames():
    # Inputs in [0.35, 0.45] stay inside [0, 1] for every draw (×1.44 at most, contrast ≤ 1.5),
    # so the output must be, for every frame alike, the affine map of the draw:
    # ((x · b · g_c) − m_c) · k + m_c with m_c the channel mean over the three frames.
    rng = np.random.default_rng(2)
    img_tgt = rng.uniform(0.35, 0.45, size=(3, 8, 10)).astype(np.float32)
    img_srcs = rng.uniform(0.35, 0.45, size=(2, 3, 8, 10)).astype(np.float32)
    params = AugmentParams(brightness=1.1, gains=(0.9, 1.0, 1.15), contrast=1.3, flip=False)
    out_tgt, out_srcs, K = augment_sample(img_tgt, img_srcs, K_TRAIN, params)
    frames = np.concatenate([img_tgt[None], img_srcs]).astype(np.float64)
    scaled = frames * 1.1 * np.array([0.9, 1.0, 1.15])[:, None, None]
    mean = scaled.mean(axis=(0, 2, 3), keepdims=True)
    expected = (scaled - mean) * 1.3 + mean
    np.testing.assert_allclose(out_tgt, expected[0], atol=1e-6)
    np.testing.assert_allclose(out_srcs, expected[1:], atol=1e-6)
    np.testing.assert_array_equal(K, K_TRAIN)
    # With the flip, the same values mirrored and cx corrected.
    f_tgt, f_srcs, K_f = augment_sample(img_tgt, img_srcs, K_TRAIN, AugmentParams(1.1, (0.9, 1.0, 1.15), 1.3, True))
    np.testing.assert_allclose(f_tgt, expected[0][..., ::-1], atol=1e-6)
    np.testing.assert_allclose(f_srcs, expected[1:][..., ::-1], atol=1e-6)
    assert K_f[0, 2] == pytest.approx(9 - 204.17)


def test_clamped_to_unit_range():
    img = np.full((3, 4, 4), 0.95, np.float32)
    img[0, 0, 0] = 0.0
    out, srcs, _ = augment_sample(img, np.stack([img, img]), K_TRAIN, AugmentParams(1.2, (1.2, 1.2, 1.2), 1.5, False))
    assert out.max() == 1.0 and out.min() == 0.0 and srcs.max() == 1.0
    assert out.dtype == np.float32


def test_draws_deterministic_and_in_range():
    assert draw_params(rng_for(7, 123, 2)) == draw_params(rng_for(7, 123, 2))
    assert draw_params(rng_for(7, 123, 2)) != draw_params(rng_for(7, 124, 2))
    assert draw_params(rng_for(7, 123, 2)) != draw_params(rng_for(7, 123, 3))
    draws = [draw_params(rng_for(0, i)) for i in range(2000)]
    b = np.array([d.brightness for d in draws])
    g = np.array([d.gains for d in draws])
    c = np.array([d.contrast for d in draws])
    flips = np.mean([d.flip for d in draws])
    # docs/design.md ranges; 2000 uniform draws come within 1 % of both ends.
    for x, (lo, hi) in [(b, BRIGHTNESS_RANGE), (g, GAIN_RANGE), (c, CONTRAST_RANGE)]:
        assert x.min() >= lo and x.max() <= hi
        assert x.min() < lo + 0.01 * (hi - lo) and x.max() > hi - 0.01 * (hi - lo)
    # p = 0.5: 2000 fair coins land within ±3.5 % of 1000 with probability > 0.998 (this seed does).
    assert 0.465 < flips < 0.535
    with pytest.raises(ValueError):
        rng_for(-1, 0)


def test_dataset_augmentation_reproducible(kitti_sample, tmp_path):
    split = tmp_path / "s.txt"
    split.write_text("".join(f"{DRIVE} {f} l\n" for f in range(1, 11)))
    ds = KittiRawDataset(kitti_sample, split, 128, 416, augment=True, seed=5)
    plain = KittiRawDataset(kitti_sample, split, 128, 416)
    flipped = 0
    for i in range(len(ds)):
        a, b = ds[i], ds[i]
        for key in ("img_tgt", "img_srcs", "K"):
            assert torch.equal(a[key], b[key])  # same (seed, epoch, index): same sample
        params = draw_params(rng_for(5, i, 0))
        K_expected = plain[i]["K"].numpy().copy()
        if params.flip:
            flipped += 1
            K_expected[0, 2] = 415 - K_expected[0, 2]
        np.testing.assert_allclose(a["K"].numpy(), K_expected, rtol=1e-6)
    assert 0 < flipped < len(ds)  # this seed flips some samples and not others
    ds.set_epoch(1)
    assert not torch.equal(ds[0]["img_tgt"], plain[0]["img_tgt"])
    ds.set_epoch(0)
    assert torch.equal(
        ds[0]["img_tgt"], KittiRawDataset(kitti_sample, split, 128, 416, augment=True, seed=5)[0]["img_tgt"]
    )


def test_no_flip_keeps_the_colour_draws_and_never_mirrors(kitti_sample, tmp_path):
    # flip=False changes one thing: a sample whose draw flips comes out as the flipped sample
    # mirrored back (same colours, same K as unflipped); a sample whose draw does not flip is
    # the same sample bit for bit. Expected values come from the flip=True dataset and the
    # exact inverse of the flip (flip twice = identity, above).
    split = tmp_path / "s.txt"
    split.write_text("".join(f"{DRIVE} {f} l\n" for f in range(1, 11)))
    with_flip = KittiRawDataset(kitti_sample, split, 128, 416, augment=True, seed=5)
    no_flip = KittiRawDataset(kitti_sample, split, 128, 416, augment=True, seed=5, flip=False)
    plain = KittiRawDataset(kitti_sample, split, 128, 416)
    flipped = 0
    for i in range(len(no_flip)):
        a, b = with_flip[i], no_flip[i]
        torch.testing.assert_close(b["K"], plain[i]["K"], atol=0, rtol=0)
        if draw_params(rng_for(5, i, 0)).flip:
            flipped += 1
            for key in ("img_tgt", "img_srcs"):
                assert torch.equal(b[key], a[key].flip(-1))
        else:
            for key in ("img_tgt", "img_srcs", "K"):
                assert torch.equal(a[key], b[key])
        assert not torch.equal(b["img_tgt"], plain[i]["img_tgt"])  # the colour draw is applied
    assert 0 < flipped < len(no_flip)
    # The config's --no-flip reaches the dataset that training builds.
    cfg = config.config_from_preset("cpu-tiny", data=str(kitti_sample), split=str(split), flip=False)
    assert build_dataset(cfg).flip is False and build_dataset(dataclasses.replace(cfg, flip=True)).flip is True


def test_workers_give_the_same_samples(synth_root):
    # Draws depend on (seed, epoch, index) only, not on the worker or the order: two worker
    # processes in shuffled order yield exactly the samples of a single-process pass.
    ds = KittiRawDataset(synth_root, synth_root / "train_files.txt", 128, 416, augment=True, seed=9)
    order = torch.randperm(len(ds), generator=torch.Generator().manual_seed(0))[:8].tolist()
    loader = torch.utils.data.DataLoader(torch.utils.data.Subset(ds, order), batch_size=4, num_workers=2)
    batches = list(loader)
    got = torch.cat([b["img_tgt"] for b in batches])
    assert torch.cat([b["index"] for b in batches]).tolist() == order
    expected = torch.stack([ds[i]["img_tgt"] for i in order])
    assert torch.equal(got, expected)
