"""``sfmdepth fit``: depth for every frame of one clip, by training on the clip itself.

A clip of a few hundred frames cannot teach depth that transfers to other footage (README "Depth
for your video", docs/studies.md: trained on 70 frames of a real drive, the net is no better than a
constant on frames it has not seen, even when supervised with LiDAR), but it can fit depth to
itself — test-time training, as in consistent video depth estimation. ``fit`` is that job in one
command (docs/design.md "Fitting a clip"):

1. The input is a video file, a folder of frames, or a KITTI drive folder
   (``…/<date>_drive_<n>_sync``: its ``image_0X/data`` frames, and ``../calib_cam_to_cam.txt``
   unless ``--intrinsics`` is given). The intrinsics (a JSON as ``--dataset video`` takes it, or a
   KITTI calibration) are checked and written to ``<out>/intrinsics.json``.
2. It chooses the frames that can teach depth (:mod:`sfmdepth.frame_selection`: a standing or
   creeping camera's frames are left out and named; a clip whose camera stands still is refused)
   and trains self-supervised (``sfmdepth train --dataset video``: the triplets of consecutive used
   frames) in ``<out>/run/`` — for ``--steps N``
   (reproducible bit for bit at the same thread count), or for as many steps as fit in
   ``--minutes M``: a probe gives the first plan and the run re-plans its length from its own
   step time (:mod:`sfmdepth.fit_budget`), so that the cosine schedule ends with the budget; no
   step starts after the deadline (a ``--minutes`` fit is not bit-reproducible).
   The training size keeps the frames' aspect ratio at about the preset's pixel count
   (:func:`training_size`) unless ``--set height=… --set width=…`` is given. ``--init CKPT``
   starts from a checkpoint's weights; ``--init synthetic`` from nets trained on the synthetic
   world, made on this machine the first time (inside the budget) and cached
   (:mod:`sfmdepth.synthetic_start`).
3. It writes depth for every frame into ``<out>/depth/`` in ``sfmdepth infer``'s formats
   (``<name>_depth.npy``, ``_depth.png``, ``_disp.png``, ``.ply``, and ``depth_scale.json``; in
   metres with ``--camera-height`` or a speed, ``--speed-from``), bounded by each frame's road plane
   (``infer --ground-bound``; ``--no-ground-bound`` off), and checks every frame against its
   neighbours (:mod:`sfmdepth.fit_confidence`; ``--format conf`` for the per-pixel maps).

``<out>/fit.json`` says what was done (input, frames, the frame selection, preset, steps, seconds,
the confidence, commit) and how far (``status``: ``starting``, ``training``, ``writing depth``,
``done``). An interrupted fit (Ctrl-C, a kill) is continued by ``fit --resume --out DIR`` from its
newest checkpoint (``last.pt`` is written at least once a minute); a folder that holds a finished
fit is refused unless ``--force``, which removes what ``fit`` wrote there and nothing else
(:mod:`sfmdepth.fit_folder`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from pathlib import Path
from typing import Any, Optional

from tqdm import tqdm

from .checkpoint import CHECKPOINT_DIR, LAST_CHECKPOINT, config_of, existing_checkpoints
from .config import TrainConfig, config_from_preset
from .data.folder import VideoFolderDataset
from .files import lock_folder, write_text_atomic
from .fit_budget import NO_NUMBERED_CHECKPOINTS, Planner, depth_reserve_s, probe_step_seconds, steps_for_budget
from .fit_confidence import contact_masks_of, frame_confidence
from .fit_confidence import summary as confidence_summary
from .fit_folder import (
    CONF_SUFFIX,
    DEPTH_DIR,
    FIT_FILE,
    INTRINSICS_FILE,
    RUN_DIR,
    STARTING,
    check_folder,
    newest_checkpoint,
    remove_owned,
    write_record,
)
from .fit_input import frame_size, intrinsics_json, resolve_input, training_size
from .fit_output import (
    check_speed,
    frame_names,
    ground_bound_record,
    report_confidence,
    report_ground_bound,
    speed_record,
    speed_scale_of_fit,
    trajectory_of_fit,
    write_confidence_maps,
    write_speed_scale,
)
from .frame_selection import MIN_USABLE_FRAMES, FrameSelection, describe_unused, select_frames
from .geometry import ground
from .predict import INFER_FORMATS, infer
from .synthetic_start import StartInterrupted, synthetic_start
from .train import Trainer, run_lock
from .version import git_commit

#: ``--init synthetic``: start from the synthetic world's model (sfmdepth.synthetic_start); the
#: default (docs/studies.md "Fitting a clip": lower AbsRel than random weights on every seed in the
#: same 15 minutes, the start's own minutes included). ``--init none``: random weights.
SYNTHETIC = "synthetic"
SCRATCH = "none"
DEFAULT_INIT = SYNTHETIC
#: The real-video recipe (docs/studies.md) with the budget-aware learning-rate schedule.
DEFAULT_PRESET = "cpu-real"
DEFAULT_OVERRIDES: dict[str, Any] = {"lr_schedule": "cosine"}
#: The exit code of a fit stopped by Ctrl-C while it writes the depth (the shell's 128 + SIGINT).
EXIT_INTERRUPTED = 130
DEFAULT_MINUTES = 15.0
#: The depth files are bounded by each frame's road plane (``infer --ground-bound``): lower AbsRel on
#: every fit of every clip measured (docs/studies.md "The ground bound"); ``--no-ground-bound`` off.
DEFAULT_GROUND_BOUND = True
#: With the ground bound, each column's run of pixels that the fitted motion cannot explain is no
#: farther than the road at its foot (``geometry.contact``; docs/studies.md "The contact bound");
#: ``--no-contact-bound`` off.
DEFAULT_CONTACT_BOUND = True
MAX_MINUTES = 7 * 24 * 60.0
DEFAULT_FORMATS = ("npy", "disp")
#: ``--format conf``: fit's own output besides infer's, the per-pixel confidence (fit_confidence).
CONF_FORMAT = "conf"
FIT_FORMATS = {**INFER_FORMATS, CONF_FORMAT: f"<name>{CONF_SUFFIX}, the per-pixel confidence (8-bit, 255 = 1)"}
#: Config fields ``fit`` sets itself (from the input and its own options).
RESERVED = ("dataset", "data", "split", "intrinsics", "steps", "seed", "init", "preset", "checkpoint_every")


# --------------------------------------------------------------------------------- the job
def fit(
    source: Optional[str],
    out_dir: str,
    intrinsics: Optional[str] = None,
    camera: Optional[int] = None,
    preset: Optional[str] = None,
    overrides: Optional[dict[str, Any]] = None,
    steps: Optional[int] = None,
    minutes: Optional[float] = None,
    seed: Optional[int] = None,
    init: Optional[str] = None,
    formats: Optional[tuple[str, ...]] = None,
    resume: bool = False,
    force: bool = False,
    progress: bool = True,
    cache: Optional[Path] = None,
    synthetic: Optional[dict[str, Any]] = None,
    min_motion: Optional[float] = None,
    camera_height: Optional[float] = None,
    scale_per_clip: bool = False,
    speed_from: Optional[str] = None,
    speed: Optional[float] = None,
    fps: Optional[float] = None,
    ground_bound: Optional[bool] = None,
    contact_bound: Optional[bool] = None,
) -> int:
    """The body of ``sfmdepth fit`` (module docstring); returns the exit code (0 done, 128 +
    signal when interrupted, after which ``resume=True`` continues).

    Args:
        source: Video file, frame folder or KITTI drive folder (None with ``resume``: the recorded one).
        out_dir: The fit folder.
        intrinsics: Intrinsics JSON or KITTI ``calib_cam_to_cam.txt``.
        camera: KITTI camera of a drive folder and of a calibration file.
        preset: Training preset; ``overrides`` are config fields on top of it (defaults:
            :data:`DEFAULT_OVERRIDES` where ``preset`` is the default).
        steps: Training steps, or None for ``minutes``.
        minutes: Budget of the whole job in minutes (default :data:`DEFAULT_MINUTES`).
        seed: Seed of weights, data order and augmentation.
        init: Checkpoint whose weights the nets start from (``--init``), :data:`SCRATCH` for
            random weights, or :data:`SYNTHETIC` (None: :data:`DEFAULT_INIT`): the synthetic
            start (:mod:`sfmdepth.synthetic_start`), built into ``cache`` if it is not there yet
            (its time counts against ``minutes``); ``synthetic``: keyword arguments of
            :func:`~sfmdepth.synthetic_start.synthetic_start` (``steps``, ``world``, ``overrides``).
        formats: ``sfmdepth infer`` formats of the depth files.
        resume: Continue the fit recorded in ``out_dir``.
        force: Replace a fit already in ``out_dir``.
        progress: One progress bar over training and depth writing.
        min_motion: The frame selection's threshold in grey levels (None: the clip's own,
            :func:`~sfmdepth.frame_selection.clip_threshold`; 0 trains on every frame).
        camera_height: The camera's height above the road in metres: the depth files in metres
            (``infer --camera-height``: each frame's scale from its own road plane; the net's depth is
            normalised per frame).
        scale_per_clip: With ``camera_height``, one scale for the clip (the median of the frames')
            instead of one per frame.
        speed_from, speed, fps: A KITTI OXTS folder or a ``time_s,speed_mps`` CSV, or a constant
            speed (m/s), and the frame rate: the depth files in metres from the pose net's
            translations between the used frames (:mod:`sfmdepth.speed_scale`).
        ground_bound: No depth beyond the road plane along a pixel's ray (``infer --ground-bound``;
            None: :data:`DEFAULT_GROUND_BOUND`).
        contact_bound: With the ground bound, the contact bound too (None:
            :data:`DEFAULT_CONTACT_BOUND`); without the ground bound there is none.
    """

    started = time.monotonic()
    out = Path(out_dir)
    if resume:
        # Options that change the result belong to the recorded fit: refused, never ignored.
        given_opts = {"--force": force, "--steps": steps, "--minutes": minutes, "--init": init, "--set": overrides,
                      "--min-motion": min_motion, "--preset": preset, "--seed": seed, "--format": formats,
                      "--intrinsics": intrinsics, "--camera": camera, "--camera-height": camera_height,
                      "--scale-per-clip": scale_per_clip,
                      "--speed-from": speed_from, "--speed": speed, "--fps": fps,
                      "--no-ground-bound": ground_bound is False,
                      "--no-contact-bound": contact_bound is False}  # fmt: skip
        named = [k for k, v in given_opts.items() if v not in (None, False, {}, ())]
        if named:
            raise ValueError(
                f"--resume continues the recorded fit as it was started; {', '.join(named)} would change it "
                "(give none of them, or start a new fit with --force)"
            )
    camera = 2 if camera is None else camera
    preset = DEFAULT_PRESET if preset is None else preset
    seed = 0 if seed is None else seed
    formats = DEFAULT_FORMATS if formats is None else formats
    if steps is not None and minutes is not None:
        raise ValueError("--steps and --minutes are two budgets; give one")
    if steps is not None and steps < 1:
        raise ValueError(f"--steps must be >= 1, got {steps}")
    if minutes is not None and not (math.isfinite(minutes) and 0 < minutes <= MAX_MINUTES):
        raise ValueError(f"--minutes must be a number > 0 and at most {MAX_MINUTES:g} (a week), got {minutes}")
    if camera_height is not None and not (math.isfinite(camera_height) and camera_height > 0):
        raise ValueError(f"--camera-height must be a height in metres > 0, got {camera_height}")
    if scale_per_clip and camera_height is None:
        raise ValueError("--scale-per-clip chooses how --camera-height scales the clip; give --camera-height")
    scales = [k for k, v in (("--camera-height", camera_height), ("--speed-from", speed_from), ("--speed", speed))
              if v is not None]  # fmt: skip
    if len(scales) > 1:
        raise ValueError(f"{' and '.join(scales)} are {len(scales)} scales; give one")
    speed_doc = speed_record(speed_from, speed, fps) if speed_from is not None or speed is not None else None
    if min_motion is not None and not (math.isfinite(min_motion) and min_motion >= 0):
        raise ValueError(f"--min-motion must be a number of grey levels >= 0, got {min_motion}")
    formats = tuple(dict.fromkeys(formats))
    unknown = [f for f in formats if f not in FIT_FORMATS]
    if unknown or not formats:
        raise ValueError(f"--format: unknown {unknown or 'empty list'}; choose from {', '.join(FIT_FORMATS)}")
    if formats == (CONF_FORMAT,):
        raise ValueError(f"--format {CONF_FORMAT} alone writes no depth; add a depth format (e.g. npy,{CONF_FORMAT})")
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    fresh = False
    try:
        with lock_folder(out, "sfmdepth fit"):
            record = check_folder(out, resume, force)
            if record is not None:
                if source is not None and Path(source).resolve() != Path(record["input"]):
                    raise ValueError(f"--resume: {out} fits {record['input']}, not {Path(source).resolve()}")
                if record["status"] == "done":
                    print(
                        f"sfmdepth fit: {out} is already finished ({record['steps']} steps); nothing to resume",
                        file=sys.stderr,
                    )
                    return 0
                return _run(out, record, progress, started, probe=None)
            fresh = True
            return _start(out, source, intrinsics, camera, preset, overrides, steps, minutes, seed, init, formats,
                          progress, cache, synthetic, min_motion, camera_height, scale_per_clip, speed_doc, started,
                          DEFAULT_GROUND_BOUND if ground_bound is None else ground_bound,
                          DEFAULT_CONTACT_BOUND if contact_bound is None else contact_bound)  # fmt: skip
    except BaseException:
        # A start that fails (or is stopped) before the first checkpoint leaves the folder as it was
        # before the command; a folder this command made is removed again.
        if fresh and not existing_checkpoints(out / RUN_DIR):
            remove_owned(out)
            if created and out.is_dir() and not any(out.iterdir()):
                out.rmdir()
        raise


def _start(
    out: Path,
    source: Optional[str],
    intrinsics: Optional[str],
    camera: int,
    preset: str,
    overrides: Optional[dict[str, Any]],
    steps: Optional[int],
    minutes: Optional[float],
    seed: int,
    init: Optional[str],
    formats: tuple[str, ...],
    progress: bool,
    cache: Optional[Path],
    synthetic: Optional[dict[str, Any]],
    min_motion: Optional[float],
    camera_height: Optional[float],
    scale_per_clip: bool,
    speed_doc: Optional[dict[str, Any]],
    started: float,
    ground_bound: bool,
    contact_bound: bool,
) -> int:
    """A new fit in the (checked, locked) folder ``out``: the inputs checked, the record started,
    the synthetic start, then :func:`_run`."""
    if source is None:
        raise ValueError("fit needs an INPUT (a video file, a folder of frames or a KITTI drive folder)")
    src = Path(source)
    frames, intr = resolve_input(src, Path(intrinsics) if intrinsics else None, camera)
    if out.resolve() == frames.resolve() or frames.resolve() in out.resolve().parents:
        raise ValueError(f"--out {out} is inside the input {frames}; write the fit elsewhere")
    given = dict(overrides or {})
    bad = [k for k in given if k in RESERVED]
    if bad:
        raise ValueError(f"--set {bad[0]}: set by fit itself (one of {list(RESERVED)}); use fit's own option")
    # last.pt at least once a minute: a kill loses at most that much of the budget.
    base = {"autosave_minutes": 1.0, **(DEFAULT_OVERRIDES if preset == DEFAULT_PRESET else {})}
    if "height" not in given and "width" not in given:
        preset_cfg = config_from_preset(preset)
        size_wh = frame_size(frames)
        base["height"], base["width"] = training_size(size_wh, (preset_cfg.height, preset_cfg.width))
    intrinsics_doc = intrinsics_json(intr, camera)  # checked before anything is written
    # From here on the folder is fit's: a record, so that a kill before training is known as fit's own.
    write_record(out, {"status": STARTING, "input": str(src.resolve()), "commit": git_commit()})
    write_text_atomic(out / INTRINSICS_FILE, json.dumps(intrinsics_doc, indent=1) + "\n")
    start: Optional[dict[str, Any]] = None
    init = DEFAULT_INIT if init is None else init
    if init == SYNTHETIC:
        # Inside the budget: its minutes (when it is built now) are the fit's.
        arch = config_from_preset(preset, **{**base, **given})
        try:
            start_path, start = synthetic_start(arch, cache, progress=progress, **(synthetic or {}))
        except StartInterrupted as exc:
            print(
                "sfmdepth fit: stopped while building the synthetic start; the same command continues it",
                file=sys.stderr,
            )
            return exc.code
        init = str(start_path)
        start = {**{k: v for k, v in start.items() if k != "config"}, "path": init}
    cfg = config_from_preset(
        preset,
        **{**base, **given},
        dataset="video",
        data=str(frames.resolve()),
        intrinsics=str((out / INTRINSICS_FILE).resolve()),
        seed=seed,
        init="" if init == SCRATCH else str(Path(init).resolve()),
        steps=steps or 1,
    )
    record = {
        "status": "training",
        "input": str(src.resolve()),
        "frames_path": str(frames.resolve()),
        "intrinsics_source": str(intr.resolve()),
        "camera": camera,
        "preset": preset,
        "overrides": {**base, **given},
        "seed": seed,
        "init": cfg.init or None,
        **({"synthetic_start": start} if start is not None else {}),
        "formats": list(formats),
        "min_motion": None if min_motion is None else float(min_motion),  # None: the clip's own threshold
        **({"camera_height_m": float(camera_height)} if camera_height is not None else {}),
        # The metres' scale per frame (the net's depth is normalised per frame) or one for the clip.
        **({"camera_height_per": "clip" if scale_per_clip else "frame"} if camera_height is not None else {}),
        **({"speed": speed_doc} if speed_doc is not None else {}),
        "ground_bound": ground_bound,
        "contact_bound": ground_bound and contact_bound,
        # The road planes (the bound's, the camera height's) hold the pose net's direction of travel.
        "travel_in_plane": True,
        "budget": {"steps": steps} if steps is not None else {"minutes": minutes or DEFAULT_MINUTES},
        "commit": git_commit(),
    }
    return _run(out, record, progress, started, probe=cfg)


def _check_usable(selection: FrameSelection, cfg: TrainConfig, frames_path: Path) -> None:
    """Refuse a clip whose camera moves in too few frames to fit (named, with the way out)."""
    used = selection.used_frames
    if len(used) < MIN_USABLE_FRAMES:
        moves = [m for m in selection.motion_prev if m is not None]
        raise ValueError(
            f"{frames_path}: the camera barely moves: only {len(used)} of {len(selection.used)} frames differ by "
            f">= {selection.threshold:g} grey levels from the frame used before them (largest change between two "
            f"frames: {max(moves, default=0.0):.1f}), and fitting needs {MIN_USABLE_FRAMES}: a standing camera sees "
            "no parallax, so the clip cannot teach depth. Give a clip in which the camera moves, or --min-motion 0 "
            "to train on every frame anyway"
        )
    if len(used) - 2 < cfg.batch_size:
        raise ValueError(
            f"{frames_path}: {len(used)} frames to train on give {len(used) - 2} triplets, fewer than one batch of "
            f"{cfg.batch_size} (the training set has fewer than one batch); give a longer clip or --set batch_size=N"
        )


def _run(out: Path, record: dict[str, Any], progress: bool, started: float, probe: Optional[TrainConfig]) -> int:
    """Train (fresh when ``probe`` is the config to start, else from the newest checkpoint), then
    write the depth files; keeps ``fit.json`` up to date at each stage."""

    run_dir = out / RUN_DIR
    formats = tuple(record["formats"])
    ckpt_path, ckpt = newest_checkpoint(run_dir) if probe is None else (None, None)
    if probe is not None:
        cfg = probe
    elif ckpt is not None:
        cfg = config_of(ckpt, ckpt_path)
    elif "config" in record:  # stopped before the first checkpoint: the recorded config starts again
        cfg = TrainConfig.from_dict(record["config"])
        cfg.validate()
    else:
        raise ValueError(
            f"--resume: the fit in {out} was stopped before its training began (while measuring the step time); "
            "start it again with --force"
        )
    dataset = VideoFolderDataset(
        cfg.data, cfg.intrinsics, cfg.height, cfg.width, augment=cfg.augment, seed=cfg.seed, flip=cfg.flip
    )
    frames = dataset.num_frames
    dataset.preload()  # every frame decoded once: the probe times steady steps, training skips the decoding
    if probe is not None:
        selection = select_frames([dataset.frame_uint8(i) for i in range(frames)], record.get("min_motion"))
        _check_usable(selection, cfg, Path(cfg.data))
        record["frame_selection"] = selection.record()
        if "speed" in record:  # the speed covers the frames, and moves in enough pairs: before training
            check_speed(record["speed"], dataset, selection.used_frames)
    else:
        selection = FrameSelection.from_record(record["frame_selection"]) if "frame_selection" in record else None
    if selection is not None:
        if len(selection.used) != frames:
            raise ValueError(
                f"--resume: {cfg.data} now has {frames} frames, the fit in {out} was started on {len(selection.used)}; "
                "start it again with --force"
            )
        dataset.use_frames(selection.used_frames)
        for line in describe_unused(selection, frame_names(dataset)):
            print(f"sfmdepth fit: warning: {line}", file=sys.stderr)
    deadline, planner = None, None
    if probe is not None:
        if "minutes" in record["budget"]:
            budget_s = 60.0 * record["budget"]["minutes"]
            print("sfmdepth fit: measuring the step time …", file=sys.stderr)
            step_s = probe_step_seconds(cfg, dataset, out / ".probe")
            left = budget_s - (time.monotonic() - started)
            reserve_s = depth_reserve_s(frames, formats)
            n = steps_for_budget(left, step_s, reserve_s)
            # The step time drifts (on the 2-core VM by 1.5x between runs and within one): the run
            # re-plans its length from its own recent steps, and no step starts after the deadline.
            deadline = started + budget_s - reserve_s
            planner = Planner(deadline, n)
            record["step_seconds_probe"] = round(step_s, 4)
            record["steps_planned_first"] = n
        else:
            n = record["budget"]["steps"]
        # --steps: a numbered checkpoint at the end; --minutes: the length moves, last.pt only.
        cfg = dataclasses.replace(cfg, steps=n, checkpoint_every=n if planner is None else NO_NUMBERED_CHECKPOINTS)
        cfg.validate()
        record.update(steps=n, frames=frames, samples=len(dataset), config=cfg.to_dict())
        write_record(out, record)
    bar = tqdm(
        total=cfg.steps + frames,
        desc="fit",
        unit="it",
        disable=not progress,
        dynamic_ncols=True,
        mininterval=1.0,
        file=sys.stderr,
    )
    try:
        if record["status"] == "training":
            t0 = time.monotonic()
            with run_lock(run_dir):
                trainer = Trainer(cfg, run_dir, dataset=dataset, progress=False)
                if ckpt is not None:
                    trainer.load_state_dict(ckpt)
                elif cfg.init:
                    trainer.init_from(cfg.init)
                bar.update(trainer.step)
                rc = trainer.train(bar=bar, deadline=deadline, replan=planner)
            if planner is not None:
                record["steps"] = trainer.step if rc == 0 else trainer.cfg.steps
                record["config"] = trainer.cfg.to_dict()
            if rc == 0 and trainer.step < trainer.cfg.steps:
                record["stopped_at_deadline"] = trainer.step
                print(
                    f"sfmdepth fit: the budget ran out after {trainer.step} of {trainer.cfg.steps} planned steps; the "
                    "depth is written from there",
                    file=sys.stderr,
                )
            record["seconds_train"] = round(record.get("seconds_train", 0.0) + time.monotonic() - t0, 1)
            if rc != 0:
                write_record(out, record)
                print(f"sfmdepth fit: stopped; continue with: sfmdepth fit --resume --out {out}", file=sys.stderr)
                return rc
            record["status"] = "writing depth"
            write_record(out, record)
        else:
            bar.update(cfg.steps)
        bar.total = bar.n + 2 * frames  # a run stopped at its deadline has fewer steps to show
        t0 = time.monotonic()
        depth_formats = tuple(f for f in formats if f != CONF_FORMAT)
        rows = _write_depth(out, cfg, depth_formats, formats, dataset, selection, bar, record)
    except KeyboardInterrupt:
        where = " while writing the depth" if record["status"] == "writing depth" else ""
        print(f"sfmdepth fit: stopped{where}; continue with: sfmdepth fit --resume --out {out}", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        bar.close()
    record["confidence"] = {"method": "share of pixels the fitted geometry explains better than no motion",
                            **confidence_summary(rows), "per_frame": rows}  # fmt: skip
    record["seconds_depth"] = round(time.monotonic() - t0, 1)
    if probe is not None:  # one uninterrupted job: its whole time (a resumed one has seconds_train)
        record["seconds_total"] = round(time.monotonic() - started, 1)
    record["status"] = "done"
    write_record(out, record)
    print(
        f"sfmdepth fit: {record['steps']} steps on {frames} frames; depth of every frame in {out / DEPTH_DIR} "
        f"({', '.join(formats)}); record in {out / FIT_FILE}",
        file=sys.stderr,
    )
    if "ground_bound_result" in record:
        report_ground_bound(record["ground_bound_result"])
    report_confidence(record, frame_names(dataset))
    return 0


def _write_depth(
    out: Path,
    cfg: TrainConfig,
    depth_formats: tuple[str, ...],
    formats: tuple[str, ...],
    dataset: VideoFolderDataset,
    selection: Optional[FrameSelection],
    bar: Any,
    record: dict[str, Any],
) -> list[dict[str, Any]]:
    """The depth of every frame (``infer`` of the fit's checkpoint; in metres with the camera's
    height or a speed) and the per-frame confidence (``fit_confidence``; its maps with ``--format
    conf``); returns the confidence rows."""
    last = out / RUN_DIR / CHECKPOINT_DIR / LAST_CHECKPOINT
    frames = dataset.num_frames
    used = selection.used if selection is not None else [True] * frames
    used_frames = [i for i in range(frames) if used[i]]
    travel_wanted = record.get("travel_in_plane") and (record.get("ground_bound") or "camera_height_m" in record)
    # The pose net's trajectory over the used frames, once, for the speed and the direction of travel.
    traj = trajectory_of_fit(last, dataset, used_frames, cfg.device) if "speed" in record or travel_wanted else None
    speed = None
    if "speed" in record:  # the clip scale of the pose net between the used frames
        speed = speed_scale_of_fit(traj, dataset, used_frames, record["speed"])
        record["metric_scale"] = {k: speed[k] for k in ("scale", "clip_scale", "spread", "pairs_used", "speed_source")}
    # The check first: its unexplained pixels are the contact bound's.
    rows, maps, unexplained = frame_confidence(
        last, [dataset.frame_uint8(i) for i in range(frames)], dataset.K, used, device=cfg.device, bar=bar
    )
    names = frame_names(dataset)
    travel = None
    if travel_wanted:
        travel = ground.travel_direction(traj)
        record["travel"] = travel.to_dict()
    contact = None
    if record.get("contact_bound"):  # a fit recorded before the contact bound: without it
        contact = contact_masks_of(names, unexplained, used)  # a standing frame: the used one's before it
    infer(
        last,
        cfg.data,
        out / DEPTH_DIR,
        device=cfg.device,
        formats=depth_formats,
        intrinsics=out / INTRINSICS_FILE,
        overwrite=True,
        bar=bar,
        camera_height=record.get("camera_height_m"),
        # A fit recorded before the per-frame scale: one scale for the clip, as it was started.
        scale_per_clip="camera_height_m" in record and record.get("camera_height_per", "clip") == "clip",
        depth_scale=None if speed is None else speed["clip_scale"],
        ground_bound=record.get("ground_bound", False),  # a fit started before the bound: without it
        contact_masks=contact,
        travel=travel,
    )
    if speed is not None:
        write_speed_scale(out / DEPTH_DIR, speed)
    if record.get("ground_bound"):
        record["ground_bound_result"] = ground_bound_record(out / DEPTH_DIR)
    if CONF_FORMAT in formats:
        write_confidence_maps(out / DEPTH_DIR, names, maps, dataset)
    return rows
