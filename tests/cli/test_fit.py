"""``sfmdepth fit``: one clip in, depth for every frame out (python/sfmdepth/fit.py).

The fits here are ``cpu-tiny`` runs of a few steps on small noise frames: they check the job
(inputs, budget, files, resume, refusals), not what it learns — bench/fit_kitti.py measures that
on the real KITTI clip.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from PIL import Image

from sfmdepth import cli, fit, fit_budget, train
from sfmdepth.checkpoint import CheckpointError, load_checkpoint_file
from sfmdepth.config import config_from_preset
from sfmdepth.geometry import ground
from sfmdepth.geometry.ground import Travel
from sfmdepth.predict import infer
from sfmdepth.synthetic_start import RECORD_FILE, START_FILE, WORLD, start_config, start_key, synthetic_start

INTRINSICS = {"fx": 50.0, "fy": 48.0, "cx": 35.0, "cy": 20.0}


@pytest.fixture
def clip(tmp_path):
    """A folder of 8 frames (40x70) and its intrinsics JSON."""
    rng = np.random.default_rng(0)
    folder = tmp_path / "clip"
    folder.mkdir()
    base = (rng.random((40, 90, 3)) * 255).astype(np.uint8)
    for i in range(8):  # a texture sliding sideways: consecutive frames are related
        Image.fromarray(np.ascontiguousarray(base[:, i : i + 70])).save(folder / f"f{i}.png")
    intr = tmp_path / "intr.json"
    intr.write_text(json.dumps(INTRINSICS))
    return folder, intr


def _fit(folder, intr, out, *extra):
    """``sfmdepth fit`` of cpu-tiny, from random weights unless ``extra`` has an ``--init`` (the
    default synthetic start would render and train a whole world first; tested below)."""
    args = ["fit", str(folder), "--intrinsics", str(intr), "--out", str(out), "--preset", "cpu-tiny"]
    init = [] if "--init" in extra or "--resume" in extra else ["--init", fit.SCRATCH]
    return cli.main([*args, "--threads", "1", "--no-progress", *init, *extra])


def _depths(out):
    return {p.name: np.load(p) for p in sorted((out / "depth").glob("*_depth.npy"))}


def test_fit_folder_writes_every_frame_in_every_format(clip, tmp_path, one_torch_thread, monkeypatch):
    folder, intr = clip
    out = tmp_path / "fit"
    assert _fit(folder, intr, out, "--steps", "3", "--format", "npy,kitti,disp,ply") == 0
    record = json.loads((out / fit.FIT_FILE).read_text())
    assert record["status"] == "done" and record["steps"] == 3 and record["frames"] == 8 and record["samples"] == 6
    assert json.loads((out / fit.INTRINSICS_FILE).read_text()) == INTRINSICS
    ckpt = load_checkpoint_file(out / "run" / "checkpoints" / "last.pt")
    assert ckpt["step"] == 3 and ckpt["config"]["dataset"] == "video"
    for i in range(8):
        for suffix in ("_depth.npy", "_depth.png", "_disp.png", ".ply"):
            assert (out / "depth" / f"f{i}{suffix}").is_file(), f"f{i}{suffix}"
    assert np.load(out / "depth" / "f0_depth.npy").shape == (40, 70)
    # The depth files are the fitted checkpoint's prediction bounded by the road plane and by the
    # contact bound (the defaults). The contact bound only ever lowers a pixel (a min, and the
    # bilinear resize to full size keeps the order), so against infer of last.pt with --ground-bound
    # and the fit's intrinsics every pixel is the same or nearer.
    assert record["ground_bound"] is True and record["contact_bound"] is True
    bound = record["ground_bound_result"]
    assert bound["frames_bounded"] + len(bound["frames_not_bounded"]) == 8
    # The road planes hold the pose net's direction of travel where it is usable: recorded with
    # why not otherwise, and in depth_scale.json as the planes' record.
    travel = record["travel"]
    assert record["travel_in_plane"] is True and travel["used"] == (travel["reason"] == "")
    assert (travel["direction_cam"] is not None) == travel["used"]
    assert json.loads((out / "depth" / "depth_scale.json").read_text())["travel"] == travel
    again = tmp_path / "infer"
    direction = None if travel["direction_cam"] is None else np.array(travel["direction_cam"])
    infer(out / "run/checkpoints/last.pt", folder, again, intrinsics=out / fit.INTRINSICS_FILE, ground_bound=True,
          travel=Travel(direction, travel["reason"], travel["frames_moving"], math.nan, math.nan))  # fmt: skip
    lowered = json.loads((out / "depth" / "depth_scale.json").read_text())["ground_bound"]["contact"]["lowered_share"]
    assert set(lowered) == {f"f{i}" for i in range(8)}  # every frame trained on, the first and last too
    for name, depth in _depths(out).items():
        assert (depth <= np.load(again / name)).all(), name
    # A usable direction reaches every frame's plane (this 3-step pose net's is not usable, so
    # one is given): the frames' fits and depth_scale.json carry it.
    level = Travel(np.array([0.0, 0.0, 1.0]), "", 6, 0.0, 0.0)
    held, seen = tmp_path / "held", []
    finder = ground.camera_height

    def spy(*args, **kwargs):
        seen.append(kwargs.get("travel_cam"))
        return finder(*args, **kwargs)

    monkeypatch.setattr(ground, "camera_height", spy)
    infer(out / "run/checkpoints/last.pt", folder, held, intrinsics=out / fit.INTRINSICS_FILE, ground_bound=True,
          travel=level)  # fmt: skip
    assert len(seen) == 8 and all(t is level.direction_cam for t in seen)
    assert json.loads((held / "depth_scale.json").read_text())["travel"]["direction_cam"] == [0.0, 0.0, 1.0]


def test_the_contact_bound_acts_on_the_pixels_the_fit_cannot_explain(clip, tmp_path, one_torch_thread, monkeypatch):
    # The wiring from fit_confidence's masks to the files: with a margin of -1 every pixel in view
    # counts as unexplained, so each frame (the first and last too) has runs from the image's bottom
    # up, bounded by the road at their foot: nearer files than the ground bound alone, in exactly
    # the frames whose record says so, and never farther.
    from sfmdepth.geometry import contact

    monkeypatch.setattr(contact, "UNEXPLAINED_MARGIN", -1.0)
    folder, intr = clip
    out = tmp_path / "fit"
    assert _fit(folder, intr, out, "--steps", "2", "--format", "npy") == 0
    again = tmp_path / "infer"
    argv = ["infer", str(folder), "--checkpoint", str(out / "run/checkpoints/last.pt"), "--out", str(again)]
    assert cli.main([*argv, "--format", "npy", "--ground-bound", "--intrinsics", str(out / fit.INTRINSICS_FILE)]) == 0
    lowered = json.loads((out / "depth" / "depth_scale.json").read_text())["ground_bound"]["contact"]["lowered_share"]
    for i in range(8):
        depth, plain = np.load(out / "depth" / f"f{i}_depth.npy"), np.load(again / f"f{i}_depth.npy")
        assert (depth <= plain).all(), i
        assert (depth < plain).any() == (lowered.get(f"f{i}", 0.0) > 0), (i, lowered)
    assert sum(v > 0 for v in lowered.values()) >= 3, lowered


def test_no_ground_bound_writes_the_nets_depth_and_cannot_be_changed_on_resume(
    clip, tmp_path, one_torch_thread, capsys
):
    folder, intr = clip
    out = tmp_path / "fit"
    assert _fit(folder, intr, out, "--steps", "2", "--format", "npy", "--no-ground-bound") == 0
    record = json.loads((out / fit.FIT_FILE).read_text())
    assert record["ground_bound"] is False and "ground_bound_result" not in record
    # Without the bound the files are infer's plain output of last.pt.
    again = tmp_path / "infer"
    ckpt_path = str(out / "run/checkpoints/last.pt")
    assert cli.main(["infer", str(folder), "--checkpoint", ckpt_path, "--out", str(again), "--format", "npy"]) == 0
    for name, depth in _depths(out).items():
        np.testing.assert_array_equal(np.load(again / name), depth)
    # The bound belongs to the recorded fit: --resume with --no-ground-bound is refused by name.
    assert cli.main(["fit", "--resume", "--out", str(out), "--no-ground-bound"]) == cli.EXIT_ERROR
    assert "--no-ground-bound would change it" in capsys.readouterr().err
    assert cli.main(["fit", "--resume", "--out", str(out), "--no-contact-bound"]) == cli.EXIT_ERROR
    assert "--no-contact-bound would change it" in capsys.readouterr().err


def test_no_contact_bound_writes_the_ground_bound_alone(clip, tmp_path, one_torch_thread):
    folder, intr = clip
    out = tmp_path / "fit"
    assert _fit(folder, intr, out, "--steps", "2", "--format", "npy", "--no-contact-bound") == 0
    record = json.loads((out / fit.FIT_FILE).read_text())
    assert record["ground_bound"] is True and record["contact_bound"] is False
    again = tmp_path / "infer"
    argv = ["infer", str(folder), "--checkpoint", str(out / "run/checkpoints/last.pt"), "--out", str(again)]
    assert cli.main([*argv, "--format", "npy", "--ground-bound", "--intrinsics", str(out / fit.INTRINSICS_FILE)]) == 0
    for name, depth in _depths(out).items():
        np.testing.assert_array_equal(np.load(again / name), depth)
    assert "contact" not in json.loads((out / "depth" / "depth_scale.json").read_text())["ground_bound"]


def test_fit_video(clip, tmp_path, one_torch_thread):
    import imageio.v3 as iio

    folder, intr = clip
    video = tmp_path / "clip.gif"
    iio.imwrite(video, np.stack([np.asarray(Image.open(p)) for p in sorted(folder.glob("*.png"))]), duration=100)
    out = tmp_path / "fit"
    assert _fit(video, intr, out, "--steps", "2") == 0
    assert sorted(_depths(out)) == [f"frame_{i:06d}_depth.npy" for i in range(8)]


def test_minutes_budget_ends_in_time_and_records_the_steps_it_ran(clip, tmp_path, one_torch_thread, monkeypatch):
    # The first plan is ten times too long (a -90 % margin): the run re-plans from its own step time,
    # ends within the budget, and records the steps it ran; the depth is written for every frame.
    monkeypatch.setattr(fit_budget, "STEP_MARGIN", -0.9)
    folder, intr = clip
    out = tmp_path / "fit"
    assert _fit(folder, intr, out, "--minutes", "0.3") == 0
    record = json.loads((out / fit.FIT_FILE).read_text())
    assert record["status"] == "done" and record["budget"] == {"minutes": 0.3}
    assert record["step_seconds_probe"] > 0 and record["steps"] < record["steps_planned_first"]
    assert record["seconds_total"] <= 0.3 * 60 + 10  # the budget, plus at most one step and the reserve's slack
    assert load_checkpoint_file(out / "run/checkpoints/last.pt")["step"] == record["steps"]
    assert not (out / ".probe").exists() and len(_depths(out)) == 8


def test_planner_follows_the_step_time(monkeypatch):
    # 0.5 s a step for 100 steps, then 1.0 s: the plan is the steps left to the deadline at the
    # recent rate, with the 5 % margin (floor((deadline - now) / (rate * 1.05)) more steps).
    clock = {"t": 0.0}
    monkeypatch.setattr(fit.time, "monotonic", lambda: clock["t"])
    planner = fit_budget.Planner(deadline=200.0, first_plan=400)  # re-plans every 10 steps
    plans = {}
    for step in range(1, 201):
        clock["t"] += 0.5 if step <= 100 else 1.0
        plans[step] = planner(step)
    # step 10: marks at steps 1 and 10, 0.5 s a step, 195 s left -> 10 + floor(195 / 0.525) = 381
    assert plans[10] == 10 + int(195.0 / 0.525)
    assert plans[9] == 400  # between re-plans the plan stands
    # step 200: the window holds steps 150..200 at 1.0 s; 50 s left -> 200 + floor(50 / 1.05) = 247
    assert plans[200] == 200 + int(50.0 / 1.05)


def test_killed_fit_resumes_to_the_uninterrupted_result(clip, tmp_path, one_torch_thread, monkeypatch):
    # A kill leaves fit.json at "training" and the run's last.pt (written here every step); --resume
    # continues from the newest checkpoint and ends with exactly the depth of an uninterrupted fit.
    folder, intr = clip
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    extra = ("--steps", "6", "--set", "autosave_minutes=1e-6")
    assert _fit(folder, intr, whole, *extra) == 0

    real_step = train.Trainer.train_step

    def dying_step(self, batch):
        if self.step == 4:
            raise SystemExit(137)  # as abrupt as a kill: no handler, no final checkpoint
        return real_step(self, batch)

    monkeypatch.setattr(train.Trainer, "train_step", dying_step)
    with pytest.raises(SystemExit):
        _fit(folder, intr, killed, *extra)
    monkeypatch.setattr(train.Trainer, "train_step", real_step)
    assert json.loads((killed / fit.FIT_FILE).read_text())["status"] == "training"
    assert load_checkpoint_file(killed / "run/checkpoints/last.pt")["step"] == 4
    # Without --resume the folder is refused, naming the way on.
    assert _fit(folder, intr, killed, *extra) == cli.EXIT_ERROR
    assert cli.main(["fit", "--resume", "--out", str(killed), "--no-progress", "--threads", "1"]) == 0
    a, b = _depths(whole), _depths(killed)
    assert sorted(a) == sorted(b) and len(a) == 8
    for name in a:
        np.testing.assert_array_equal(a[name], b[name])


def test_fit_folder_policy_and_bad_inputs(clip, tmp_path, one_torch_thread, capsys):
    folder, intr = clip
    out = tmp_path / "fit"
    assert _fit(folder, intr, out, "--steps", "1") == 0
    capsys.readouterr()
    assert _fit(folder, intr, out, "--steps", "1") == cli.EXIT_ERROR
    assert "already holds a finished fit" in capsys.readouterr().err
    (out / "depth" / "f0_depth.npy").unlink()
    assert _fit(folder, intr, out, "--steps", "2", "--force") == 0
    assert json.loads((out / fit.FIT_FILE).read_text())["steps"] == 2 and (out / "depth" / "f0_depth.npy").is_file()
    # --resume of a finished fit does nothing and says so.
    assert cli.main(["fit", "--resume", "--out", str(out), "--no-progress"]) == 0
    assert "already finished" in capsys.readouterr().err

    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    for flags in ((), ("--force",)):
        assert _fit(folder, intr, foreign, "--steps", "1", *flags) == cli.EXIT_ERROR
        assert "notes.txt" in capsys.readouterr().err
    assert (foreign / "notes.txt").read_text() == "mine"

    assert cli.main(["fit", str(folder), "--out", str(tmp_path / "a"), "--steps", "1"]) == cli.EXIT_ERROR
    assert "--intrinsics" in capsys.readouterr().err
    assert cli.main(["fit", "--resume", "--out", str(tmp_path / "nothing")]) == cli.EXIT_ERROR
    assert "fit.json" in capsys.readouterr().err
    assert _fit(folder, intr, tmp_path / "b", "--steps", "1", "--set", "steps=5") == cli.EXIT_ERROR
    assert "'steps'" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # argparse: the two budgets exclude each other
        _fit(folder, intr, tmp_path / "c", "--steps", "1", "--minutes", "1")
    assert _fit(folder, intr, tmp_path / "d", "--minutes", "0.001") == cli.EXIT_ERROR
    assert "no step fits" in capsys.readouterr().err


def test_init_starts_from_the_checkpoint_and_refuses_another_architecture(clip, tmp_path, tiny_checkpoint, capsys):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "train"))
    from tinydata import TinyDataset, tiny_config

    ckpt = load_checkpoint_file(tiny_checkpoint)
    trainer = train.Trainer(tiny_config(steps=1, seed=11), tmp_path / "run", dataset=TinyDataset(2), progress=False)
    trainer.init_from(tiny_checkpoint)
    # Live and EMA weights both start as the checkpoint's EMA (the exported model); step 0.
    for name, value in ckpt["ema_depth"].items():
        assert torch_equal(trainer.depth_net.state_dict()[name], value), name
        assert torch_equal(trainer.ema_depth.state_dict()[name], value), name
    assert trainer.step == 0

    folder, intr = clip
    # cpu-real's decoder is twice as wide as the cpu-tiny checkpoint's: refused by name, nothing trained.
    out = tmp_path / "fit"
    args = ["fit", str(folder), "--intrinsics", str(intr), "--out", str(out), "--preset", "cpu-real", "--steps", "1"]
    assert cli.main([*args, "--init", str(tiny_checkpoint), "--no-progress"]) == cli.EXIT_ERROR
    err = capsys.readouterr().err
    assert "--init" in err and "width_mult is 0.125" in err and "0.25" in err
    assert not (out / "depth").exists()


def torch_equal(a, b) -> bool:
    import torch

    return bool(torch.equal(a, b))


def test_kitti_drive_folder_reads_its_own_calibration(kitti_sample):
    from sfmdepth.data.kitti import intrinsics_from_calib

    drive = kitti_sample / "2011_09_26" / "2011_09_26_drive_0013_sync"
    frames, intr = fit.resolve_input(drive, None, camera=2)
    assert frames == drive / "image_02" / "data" and intr == kitti_sample / "2011_09_26" / "calib_cam_to_cam.txt"
    doc = fit.intrinsics_json(intr, camera=2)
    K, size = intrinsics_from_calib(intr, cam=2)
    assert (doc["width"], doc["height"]) == size
    np.testing.assert_array_equal([doc["fx"], doc["fy"], doc["cx"], doc["cy"]], [K[0, 0], K[1, 1], K[0, 2], K[1, 2]])


def test_frame_cache_gives_the_decoded_frames(clip, monkeypatch):
    # The in-memory cache of a frame folder returns the pixels a fresh decode gives, read-only.
    from sfmdepth.data import folder as folder_mod

    frames_dir, intr = clip
    cached = folder_mod.VideoFolderDataset(frames_dir, intr, 32, 64)
    first = [cached[i]["img_tgt"] for i in range(len(cached))]
    again = [cached[i]["img_tgt"] for i in range(len(cached))]
    monkeypatch.setattr(folder_mod, "FRAME_CACHE_BYTES", 0)
    fresh = folder_mod.VideoFolderDataset(frames_dir, intr, 32, 64)
    assert len(cached._cache) == 8
    for a, b, c in zip(first, again, (fresh[i]["img_tgt"] for i in range(len(fresh)))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(c))
        np.testing.assert_array_equal(np.asarray(b), np.asarray(c))
    assert fresh._cache == {}
    monkeypatch.setattr(folder_mod, "FRAME_CACHE_BYTES", 1 << 30)
    preloaded = folder_mod.VideoFolderDataset(frames_dir, intr, 32, 64)
    preloaded.preload()
    assert sorted(preloaded._cache) == list(range(8))
    assert not cached._frame(0).flags.writeable


def test_training_size_keeps_the_aspect_ratio():
    # KITTI's frames keep the measured presets' 64x224 (aspect 3.5 for 3.31: the nearest multiple of
    # 32 at that pixel count); other footage keeps its own aspect instead of being squeezed to 3.5:1.
    assert fit.training_size((1242, 375), (64, 224)) == (64, 224)
    assert fit.training_size((1920, 1080), (64, 224)) == (96, 160)
    assert fit.training_size((640, 480), (64, 224)) == (96, 128)
    assert fit.training_size((1080, 1920), (64, 224)) == (160, 96)
    for wh in ((1242, 375), (1920, 1080), (500, 500), (4000, 300)):
        h, w = fit.training_size(wh, (64, 224))
        assert h % 32 == 0 and w % 32 == 0 and h * w <= 1.1 * 64 * 224


# --------------------------------------------------------------------------------- --init synthetic
# The start (python/sfmdepth/synthetic_start.py) on a tiny world (2 drives of 4 frames at 64x32)
# with cpu-tiny's architecture and a few steps: the mechanics, not what the start is worth.

TINY = {
    "steps": 3,
    "world": {"num_drives": 2, "frames_per_drive": 4, "width": 64, "height": 32},
    "overrides": {"height": 32, "width": 64, "batch_size": 2, "num_workers": 0, "autosave_minutes": 1e-6},
}


def _fit_synthetic(folder, intr, out, cache):
    return fit.fit(
        str(folder), str(out), intrinsics=str(intr), preset="cpu-tiny", steps=2, init=fit.SYNTHETIC,
        cache=cache, progress=False, synthetic=TINY,
    )  # fmt: skip


def test_the_start_is_built_once_and_a_cached_start_fits_alike(clip, tmp_path, one_torch_thread):
    folder, intr = clip
    cache = tmp_path / "cache"
    assert _fit_synthetic(folder, intr, tmp_path / "a", cache) == 0
    first = json.loads((tmp_path / "a" / fit.FIT_FILE).read_text())
    start = first["synthetic_start"]
    assert start["built_now"] is True and start["steps"] == 3 and first["init"] == start["path"]
    built = sorted(p.name for p in (cache / "synthetic-start").iterdir())
    assert len(built) == 1 and not built[0].endswith(".partial"), built  # the world and the run are gone
    assert sorted(p.name for p in (cache / "synthetic-start" / built[0]).iterdir()) == [RECORD_FILE, START_FILE]
    # Its weights are the start run's EMA nets at step 3, in the checkpoint format --init reads.
    ckpt = load_checkpoint_file(start["path"])
    assert ckpt["step"] == 3 and ckpt["config"]["preset"] == "cpu-synth" and ckpt["config"]["width_mult"] == 0.125

    # A second fit finds it: nothing is built, and (same start, same seed, one thread) the depth of
    # every frame is the same bit for bit as the first fit's.
    assert _fit_synthetic(folder, intr, tmp_path / "b", cache) == 0
    second = json.loads((tmp_path / "b" / fit.FIT_FILE).read_text())["synthetic_start"]
    assert second["built_now"] is False and second["path"] == start["path"]
    a, b = _depths(tmp_path / "a"), _depths(tmp_path / "b")
    assert sorted(a) == sorted(b) and len(a) == 8
    for name in a:
        np.testing.assert_array_equal(a[name], b[name])
    # ... and it differs from a fit from scratch (the start did reach the nets).
    assert fit.fit(str(folder), str(tmp_path / "c"), intrinsics=str(intr), preset="cpu-tiny", steps=2,
                   init=fit.SCRATCH, progress=False) == 0  # fmt: skip
    c = _depths(tmp_path / "c")
    assert any(not np.array_equal(a[n], c[n]) for n in a)


def test_the_start_is_cpu_synth_at_batch_2_without_the_forward_warp_on_the_demos_training_drives():
    # synthetic_start.START_OVERRIDES and WORLD (docs/studies.md "The synthetic start in two
    # minutes"): everything else is cpu-synth's, and the drives are the demo world's first two.
    from sfmdepth.demo import DEMO_WORLD
    from sfmdepth.synthetic_start import START_OVERRIDES

    cfg = start_config(config_from_preset("cpu-real"), 300)
    synth = config_from_preset("cpu-synth")
    assert (cfg.batch_size, cfg.forward) == (2, False)
    assert START_OVERRIDES == {"batch_size": 2, "forward": False}
    for name in ("lr", "lr_schedule", "height", "width", "automask", "reduction", "disp_head_init", "translation"):
        assert getattr(cfg, name) == getattr(synth, name), name
    assert start_config(config_from_preset("cpu-real"), 300, {"batch_size": 3}).batch_size == 3  # tests' overrides win
    assert WORLD == {**DEMO_WORLD, "num_drives": DEMO_WORLD["num_drives"] - 1, "num_test_drives": 0}


def test_the_key_follows_what_makes_the_start(one_torch_thread):
    # Architecture, world and thread count each make another start; the fit's own recipe
    # (learning rate, auto-masking) does not — the start is trained with cpu-synth's recipe.
    real, tiny = config_from_preset("cpu-real"), config_from_preset("cpu-tiny")
    key = start_key(start_config(real, 300), WORLD)
    assert key == start_key(start_config(config_from_preset("cpu-real", lr=1e-3, automask=False), 300), WORLD)
    assert key == start_key(start_config(config_from_preset("cpu-synth"), 300), WORLD)
    assert key != start_key(start_config(tiny, 300), WORLD)
    assert key != start_key(start_config(real, 301), WORLD)
    assert key != start_key(start_config(real, 300), {**WORLD, "seed": 1})
    torch.set_num_threads(2)
    try:
        assert key != start_key(start_config(real, 300), WORLD)
    finally:
        torch.set_num_threads(1)


def test_an_interrupted_build_continues_to_the_uninterrupted_start(tmp_path, one_torch_thread, monkeypatch):
    cfg = config_from_preset("cpu-tiny")
    whole, _ = synthetic_start(cfg, tmp_path / "whole", progress=False, **TINY)

    real_step = train.Trainer.train_step

    def dying_step(self, batch):
        if self.step == 2:
            raise SystemExit(137)  # a kill: no handler runs; last.pt of step 2 is on disk
        return real_step(self, batch)

    monkeypatch.setattr(train.Trainer, "train_step", dying_step)
    with pytest.raises(SystemExit):
        synthetic_start(cfg, tmp_path / "killed", progress=False, **TINY)
    monkeypatch.setattr(train.Trainer, "train_step", real_step)
    partial = next((tmp_path / "killed" / "synthetic-start").glob("*.partial"))
    assert load_checkpoint_file(partial / "run/checkpoints/last.pt")["step"] == 2
    resumed, record = synthetic_start(cfg, tmp_path / "killed", progress=False, **TINY)
    assert record["built_now"] is True and not partial.exists()
    a, b = load_checkpoint_file(whole), load_checkpoint_file(resumed)
    for key in ("ema_depth", "ema_pose"):
        for name, value in a[key].items():
            assert torch.equal(value, b[key][name]), (key, name)


def test_a_damaged_cached_start_is_refused_by_name(tmp_path, one_torch_thread):
    cfg = config_from_preset("cpu-tiny")
    path, _ = synthetic_start(cfg, tmp_path, progress=False, **TINY)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match=str(path)):
        synthetic_start(cfg, tmp_path, progress=False, **TINY)


def test_the_cli_starts_from_the_synthetic_world_by_default(clip, tmp_path, one_torch_thread, monkeypatch):
    # `sfmdepth fit` without --init builds (here: a tiny) synthetic start in --cache and starts from it.
    real = fit.synthetic_start
    monkeypatch.setattr(
        fit, "synthetic_start", lambda cfg, cache, progress: real(cfg, cache, progress=progress, **TINY)
    )
    folder, intr = clip
    out, cache = tmp_path / "fit", tmp_path / "cache"
    args = ["fit", str(folder), "--intrinsics", str(intr), "--out", str(out), "--preset", "cpu-tiny", "--steps", "1"]
    assert cli.main([*args, "--cache", str(cache), "--threads", "1", "--no-progress"]) == 0
    record = json.loads((out / fit.FIT_FILE).read_text())
    assert record["synthetic_start"]["built_now"] is True
    assert record["init"] == record["synthetic_start"]["path"] and record["init"].startswith(str(cache))
