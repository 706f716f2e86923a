"""Frames that cannot teach depth (issue 29): the selection, the refusal, the record, the warning,
the confidence output of ``sfmdepth fit``, and the synthetic stop-and-go world they are checked on."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from PIL import Image

from sfmdepth import cli, fit
from sfmdepth.data.synth import synthesize
from sfmdepth.data.synth.scene import STOP_AND_GO_PHASES, stop_and_go_factor, stop_and_go_travel_s
from sfmdepth.fit_confidence import contact_masks_of, edge_triplets_of, in_full_view, neighbours_of
from sfmdepth.frame_selection import MIN_MOTION_GREY, frame_motion, grey_levels, select_frames

INTRINSICS = {"fx": 50.0, "fy": 48.0, "cx": 35.0, "cy": 20.0}


def _texture(seed: int = 0) -> np.ndarray:
    return (np.random.default_rng(seed).random((40, 120, 3)) * 255).astype(np.uint8)


def _clip(tmp_path, offsets, name="clip"):
    """Frames cut from one noise texture at the given horizontal offsets (a camera sliding
    sideways; a repeated offset is a camera that stands still), and an intrinsics JSON."""
    base = _texture()
    folder = tmp_path / name
    folder.mkdir()
    for i, x in enumerate(offsets):
        Image.fromarray(np.ascontiguousarray(base[:, x : x + 70])).save(folder / f"f{i:02d}.png")
    intr = tmp_path / "intr.json"
    intr.write_text(json.dumps(INTRINSICS))
    return folder, intr


def _fit(folder, intr, out, *extra):
    args = ["fit", str(folder), "--intrinsics", str(intr), "--out", str(out), "--preset", "cpu-tiny"]
    return cli.main([*args, "--threads", "1", "--no-progress", "--init", fit.SCRATCH, *extra])


# --------------------------------------------------------------------------------- the measure
def test_a_standing_camera_is_flagged_and_a_moving_one_is_not():
    base = np.transpose(_texture(), (2, 0, 1))
    noise = np.random.default_rng(1)
    moving = [np.ascontiguousarray(base[:, :, 2 * i : 2 * i + 70]) for i in range(6)]
    # A standing camera: the same view with sensor noise of +-1 grey level.
    still = [
        np.clip(base[:, :, :70].astype(int) + noise.integers(-1, 2, base[:, :, :70].shape), 0, 255) for _ in range(6)
    ]
    still = [s.astype(np.uint8) for s in still]
    assert select_frames(moving).used == [True] * 6
    sel = select_frames(still)
    # Only the first frame is used: the others differ from it by the noise, whose median |difference|
    # of two independent draws of {-1, 0, 1} (grey = mean of 3 such channels) is far below 3.
    assert sel.used == [True] + [False] * 5 and sel.unused_ranges() == [(1, 5)]
    assert max(m for m in sel.motion_used if m is not None) < MIN_MOTION_GREY
    # Threshold 0 uses every frame; the measures are kept.
    assert select_frames(still, threshold=0.0).used == [True] * 6


def test_a_slow_camera_is_used_at_a_longer_stride():
    # Vertical stripes 12 px wide (grey levels 0 / 120): a shift of s px changes the pixels within
    # s px of an edge, s/12 of them, so the median |difference| is 0 until s = 6 (half change by
    # 120): a camera sliding one pixel a frame is used every 6th frame.
    stripes = ((np.arange(200) // 12) % 2 * 120).astype(np.uint8)
    img = np.broadcast_to(stripes, (3, 20, 200))
    frames = [np.ascontiguousarray(img[:, :, i : i + 96]) for i in range(19)]  # 4 periods wide
    assert frame_motion(grey_levels(frames[0]), grey_levels(frames[1])) == 0.0
    assert select_frames(frames).used_frames == [0, 6, 12, 18]


def test_a_camera_that_slows_down_is_used_at_the_baseline_of_half_its_cruising_motion():
    # A smooth sinusoidal texture (period 200 px): the image change grows with the shift (about
    # 2.2 grey levels a pixel). 14 steps of 8 px, then 6 of 2 px: the clip's threshold is half the
    # median change of the moving frames (the fast ones), so every fast frame is used and the slow
    # ones only every few frames, each used frame at least the threshold from the one before.
    x = np.arange(400)
    row = (128 + 100 * np.sin(2 * np.pi * x / 200)).astype(np.uint8)
    img = np.broadcast_to(row, (3, 16, 400))
    offsets = list(np.cumsum([0] + [8] * 14 + [2] * 6))
    frames = [np.ascontiguousarray(img[:, :, o : o + 100]) for o in offsets]
    sel = select_frames(frames)
    fast = [m for m in sel.motion_prev[1:15]]
    assert sel.threshold == pytest.approx(0.5 * float(np.median(fast)))
    assert all(sel.used[:15])
    slow_used = [i for i in range(15, 21) if sel.used[i]]
    assert 0 < len(slow_used) < 6
    assert all(sel.motion_used[i] >= sel.threshold for i in slow_used)
    # A fixed threshold below the slow frames' change uses every frame.
    assert select_frames(frames, threshold=MIN_MOTION_GREY).used == [True] * 21


def test_neighbours_are_the_nearest_used_frames():
    assert neighbours_of([True, True, False, False, True, True]) == [None, (0, 4), (1, 4), (1, 4), (1, 5), None]


def test_the_edge_frames_are_checked_in_the_triplet_centred_on_their_neighbour():
    # Frame 0's one used neighbour is 1, whose triplet is (0, 1, 4): frame 0 is its source 0; the
    # last used frame 6 is source 1 of 5's triplet (4, 5, 6). Unused frames (2, 3) are skipped.
    used = [True, True, False, False, True, True, True, False]
    assert edge_triplets_of(used) == {0: (1, 0, 4, 0), 6: (5, 4, 6, 1)}
    # Fewer than three used frames make no triplet: no edge check.
    assert edge_triplets_of([True, False, True]) == {}


def test_a_standing_frame_takes_the_mask_of_the_used_frame_before_it():
    a, b, c = (np.full((2, 3), v) for v in (True, False, True))
    masks = contact_masks_of(["f0", "f1", "f2", "f3", "f4"], [a, None, b, None, c], [True, False, True, False, False])
    assert masks["f0"] is a and masks["f1"] is a and masks["f2"] is b and masks["f3"] is b and masks["f4"] is b
    # A used frame without a mask (too few used frames around it) passes none on.
    assert contact_masks_of(["f0", "f1"], [None, None], [True, False]) == {}
    with pytest.raises(ValueError, match="2 names, 1 masks"):
        contact_masks_of(["f0", "f1"], [a], [True, True])


def test_in_full_view_drops_the_pixels_whose_ssim_window_leaves_the_view():
    # A warp whose right third is out of view: the column beside it is dropped (its 3x3 window
    # reaches a zero-filled pixel), the image's own borders are not (SSIM pads them itself).
    valid = torch.ones(1, 1, 6, 9, dtype=torch.bool)
    valid[..., 6:] = False
    kept = in_full_view(valid)[0, 0]
    assert kept[:, :5].all() and not kept[:, 5:].any()
    hole = torch.ones(1, 1, 7, 7, dtype=torch.bool)
    hole[..., 3, 3] = False
    assert int((~in_full_view(hole)).sum()) == 9  # the pixel and its 8 neighbours


# --------------------------------------------------------------------------------- fit
def test_fit_skips_the_standing_frames_names_them_and_writes_depth_and_confidence_for_all(tmp_path, capsys):
    # Frames 0-5 slide, 6-11 repeat frame 5 (the camera stands), 12-17 slide on.
    offsets = [0, 2, 4, 6, 8, 10, 10, 10, 10, 10, 10, 10, 12, 14, 16, 18, 20, 22]
    folder, intr = _clip(tmp_path, offsets)
    out = tmp_path / "fit"
    assert _fit(folder, intr, out, "--steps", "2", "--format", "npy,conf") == 0
    record = json.loads((out / fit.FIT_FILE).read_text())
    sel = record["frame_selection"]
    assert sel["unused_ranges"] == [[6, 11]] and sel["frames_used"] == 12
    assert [r["used"] for r in sel["per_frame"]] == [o != 10 or i == 5 for i, o in enumerate(offsets)]
    assert record["samples"] == 10  # triplets of the 12 used frames
    err = capsys.readouterr().err
    assert "frames 6–11 (f06 … f11): the camera barely moves" in err
    for i in range(18):  # depth and confidence for every frame, used or not
        assert (out / "depth" / f"f{i:02d}_depth.npy").is_file()
        conf = np.asarray(Image.open(out / "depth" / f"f{i:02d}{fit.CONF_SUFFIX}"))
        assert conf.shape == (40, 70) and conf.dtype == np.uint8
    rows = record["confidence"]["per_frame"]
    assert rows[0]["confidence"] is None and rows[-1]["confidence"] is None  # one neighbour only
    assert all(0.0 <= r["confidence"] <= 1.0 for r in rows[1:-1])
    # A standing frame between its neighbours (5 and 12, the same view as 6-11 but 12) is checked too.
    assert rows[8]["neighbours"] == [5, 12]
    assert "confidence (share of pixels" in err
    # The contact bound acts on every frame: those trained on with their own mask (the first and
    # last against their one neighbour), the standing ones with frame 5's, the used frame before
    # them (their own check would warp frames up to 7 away). Frames 6-11 are frame 5's image, so
    # the same depth, plane and mask must lower exactly the same share of their pixels.
    contact = json.loads((out / "depth" / "depth_scale.json").read_text())["ground_bound"]["contact"]
    lowered = contact["lowered_share"]
    assert set(lowered) == {f"f{i:02d}" for i in range(18)}
    assert all(lowered[f"f{i:02d}"] == lowered["f05"] for i in range(6, 12)), lowered


def test_a_clip_whose_camera_stands_still_is_refused_by_name(tmp_path, capsys):
    folder, intr = _clip(tmp_path, [0, 0, 0, 0, 0, 0, 0, 1])
    out = tmp_path / "fit"
    assert _fit(folder, intr, out, "--steps", "2") != 0
    err = capsys.readouterr().err
    assert "the camera barely moves" in err and "--min-motion 0" in err
    assert not (out / fit.FIT_FILE).exists()
    # --min-motion 0 is the way out the message names: it trains on every frame.
    assert _fit(folder, intr, tmp_path / "fit0", "--steps", "1", "--min-motion", "0") == 0


def test_min_motion_is_checked(tmp_path, capsys):
    folder, intr = _clip(tmp_path, list(range(0, 16, 2)))
    assert _fit(folder, intr, tmp_path / "o", "--steps", "1", "--min-motion", "-1") != 0
    assert "--min-motion must be" in capsys.readouterr().err


# --------------------------------------------------------------------------------- the world
def test_the_stop_and_go_profile_integrates_to_its_travel():
    # travel(t) is the closed-form integral of the speed factor: check it against a fine
    # trapezoid sum at several times, across every phase.
    duration = 6.0
    for t in (0.5, 1.6, 2.2, 3.0, 4.6, 5.2, 6.0):
        ts = np.linspace(0.0, t, 20001)
        numeric = np.trapezoid([stop_and_go_factor(x, duration) for x in ts], ts)
        assert stop_and_go_travel_s(t, duration) == pytest.approx(numeric, abs=1e-6)
    cruise, brake, stand, _ = (f * duration for f in STOP_AND_GO_PHASES)
    assert stop_and_go_factor(cruise + brake + stand / 2, duration) == 0.0


def test_synth_stop_and_go_world_stands_still_with_its_traffic_and_the_selection_sees_it(tmp_path):
    root = synthesize(tmp_path / "w", seed=3, num_drives=1, frames_per_drive=40, width=224, height=64,
                      stop_and_go=True, texture_grain=4.0)  # fmt: skip
    drive = root / "2000_01_01" / "2000_01_01_drive_0001_sync"
    objects = json.loads((drive / "moving_objects.json").read_text())
    speed = np.array(objects["camera_speed_mps_per_frame"])
    poses = np.loadtxt(drive / "poses_02.txt").reshape(-1, 3, 4)
    step_m = np.linalg.norm(np.diff(poses[:, :, 3], axis=0), axis=1)
    standing = speed == 0.0
    assert standing.sum() >= 10 and np.all(step_m[standing[1:] & standing[:-1]] == 0.0)
    followers = [o for o in objects["objects"] if o["kind"] == "with-camera"]
    assert len(followers) == 2 and not any(o["kind"] == "oncoming" for o in objects["objects"])
    for o in followers:  # they keep their gap to the camera (world z of the box centre minus the camera's)
        gap = np.array([row[3] for row in o["frames"]]) - poses[:, 2, 3]
        # Exactly constant for the rig's centre; camera 2 sits 6 cm beside it and the road's turns
        # (< 1 degree here) move that offset along z by less than a millimetre.
        assert np.ptp(gap) < 1e-3
    # The selection, which knows nothing of the truth, leaves out the frames where the camera stands.
    frames = [np.asarray(Image.open(p)).transpose(2, 0, 1) for p in sorted((drive / "image_02" / "data").glob("*.png"))]
    sel = select_frames(frames)
    unused = ~np.array(sel.used)
    assert unused[standing].mean() >= 0.9  # nearly every standing frame (the first may follow a used one)
    # And no frame near the cruise speed (the threshold is half the clip's typical motion, so frames
    # below about half the cruise speed go to a longer stride).
    assert not unused[speed >= 0.75 * speed.max()].any()


def test_the_constant_speed_world_is_unchanged_by_the_option(tmp_path):
    a = synthesize(tmp_path / "a", seed=3, num_drives=1, frames_per_drive=4, width=64, height=32)
    drive = "2000_01_01/2000_01_01_drive_0001_sync"
    objects = json.loads((a / drive / "moving_objects.json").read_text())
    assert "camera_speed_mps_per_frame" not in objects
    assert {o["kind"] for o in objects["objects"]} <= {"oncoming", "ahead"}
    b = synthesize(tmp_path / "b", seed=3, num_drives=1, frames_per_drive=4, width=64, height=32, stop_and_go=True)
    # Same street (static boxes and their textures), other traffic: the first frame's static
    # pixels (no mover in either render) are the same.
    img_a = np.asarray(Image.open(a / drive / "image_02/data/0000000000.png"))
    img_b = np.asarray(Image.open(b / drive / "image_02/data/0000000000.png"))
    mov_a = np.asarray(Image.open(a / drive / "moving_02/data/0000000000.png"))
    mov_b = np.asarray(Image.open(b / drive / "moving_02/data/0000000000.png"))
    static = (mov_a == 0) & (mov_b == 0)
    assert static.mean() > 0.3
    np.testing.assert_array_equal(img_a[static], img_b[static])
