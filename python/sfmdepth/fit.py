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
2. It trains self-supervised (``sfmdepth train --dataset video``: every triplet of consecutive
   frames, every frame but the first and last a target) in ``<out>/run/`` — for ``--steps N``
   (reproducible bit for bit at the same thread count), or for as many steps as fit in
   ``--minutes M``: a probe on a throwaway copy of the nets gives the first plan, and the run
   re-plans its length from its own recent step time (:class:`Planner`; on the 2-core VM the
   step time moved by 1.5x between runs and within one), so that the schedule (``--lr-schedule
   cosine`` by default: the rate falls to a tenth) ends with the budget; no step starts after
   the deadline. ``fit.json`` records the steps run; a ``--minutes`` fit is not bit-reproducible
   (its length follows the clock).
   The training size keeps the frames' aspect ratio at about the preset's pixel count
   (:func:`training_size`) unless ``--set height=… --set width=…`` is given. ``--init CKPT``
   starts from a checkpoint's weights; ``--init synthetic`` from nets trained on the synthetic
   world, made on this machine the first time (inside the budget) and cached
   (:mod:`sfmdepth.synthetic_start`).
3. It writes depth for every frame into ``<out>/depth/`` in ``sfmdepth infer``'s formats
   (``<name>_depth.npy``, ``_depth.png``, ``_disp.png``, ``.ply``, and ``depth_scale.json``).

``<out>/fit.json`` says what was done (input, frames, preset, steps, seconds, commit) and how far
(``status``: ``training``, ``writing depth``, ``done``). An interrupted fit (Ctrl-C, a kill) is
continued by ``fit --resume --out DIR`` from its newest checkpoint (``last.pt`` is written at
least once a minute); a folder that holds a finished fit is refused unless ``--force``, which
replaces what ``fit`` wrote there and nothing else.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import shutil
import sys
import time
from pathlib import Path
from typing import Any, Optional

from tqdm import tqdm

from .checkpoint import CHECKPOINT_DIR, LAST_CHECKPOINT, config_of, existing_checkpoints, load_checkpoint_file
from .config import PRESETS, SIZE_MULTIPLE, TrainConfig, config_from_preset, parse_overrides
from .data.folder import VideoFolderDataset
from .data.intrinsics import read_intrinsics_json
from .data.footage import image_size, video_size
from .data.image_io import image_files
from .data.kitti import intrinsics_from_calib
from .files import lock_folder, write_text_atomic
from .predict import INFER_FORMATS, infer
from .synthetic_start import CACHE_ENV, StartInterrupted, synthetic_start
from .train import Trainer, run_lock
from .version import git_commit

FIT_FILE = "fit.json"
#: ``--init synthetic``: start from the synthetic world's model (sfmdepth.synthetic_start); the
#: default (docs/studies.md "Fitting a clip": lower AbsRel than random weights on every seed in the
#: same 15 minutes, the start's own minutes included). ``--init none``: random weights.
SYNTHETIC = "synthetic"
SCRATCH = "none"
DEFAULT_INIT = SYNTHETIC
INTRINSICS_FILE = "intrinsics.json"
RUN_DIR = "run"
DEPTH_DIR = "depth"
#: What ``--force`` may replace: the entries ``fit`` writes into its folder.
OWNED = (FIT_FILE, INTRINSICS_FILE, RUN_DIR, DEPTH_DIR, ".probe")
#: The real-video recipe (docs/studies.md) with the budget-aware learning-rate schedule.
DEFAULT_PRESET = "cpu-real"
DEFAULT_OVERRIDES: dict[str, Any] = {"lr_schedule": "cosine"}
DEFAULT_MINUTES = 15.0
DEFAULT_FORMATS = ("npy", "disp")
#: Steps of the throwaway probe that measures the step time for --minutes (the first is
#: warm-up and not timed).
PROBE_STEPS = 10
#: Fraction of the measured step time budgeted on top of it. Measured on the KITTI clip (cpu-real,
#: two threads, the 2-core VM): the probe's 0.55 s/step became 0.73 s/step over a 15-minute run
#: (checkpoints, logs, steps that cost more once the depth is no longer flat), +33 %.
STEP_MARGIN = 0.40
#: A --minutes fit re-plans its length 40 times over its first plan, from the step time of the
#: last 5 intervals, keeping 5 % in hand (the deadline stops it in any case).
REPLAN_EVERY = 40
REPLAN_WINDOW = 5
REPLAN_MARGIN = 0.05
#: checkpoint_every of a --minutes fit: its length moves, so only last.pt is written.
NO_NUMBERED_CHECKPOINTS = 10**9
#: Seconds budgeted per frame for writing the depth (decode, forward, resize, files) and per ply.
DEPTH_SECONDS_PER_FRAME = 0.25
PLY_SECONDS_PER_FRAME = 0.5
#: Config fields ``fit`` sets itself (from the input and its own options).
RESERVED = ("dataset", "data", "split", "intrinsics", "steps", "seed", "init", "preset", "checkpoint_every")


# --------------------------------------------------------------------------------- the input
def resolve_input(source: Path, intrinsics: Optional[Path], camera: int) -> tuple[Path, Path]:
    """``(frames, intrinsics file)`` of a fit input: a video file or a frame folder with
    ``--intrinsics``, or a KITTI drive folder (its ``image_0<camera>/data`` and, without
    ``--intrinsics``, the date folder's ``calib_cam_to_cam.txt``).

    Raises:
        FileNotFoundError: the input or the intrinsics do not exist.
        ValueError: no intrinsics for a plain folder or video (named).
    """
    if not source.exists():
        raise FileNotFoundError(f"input {source} not found")
    kitti_frames = source / f"image_{camera:02d}" / "data"
    if source.is_dir() and kitti_frames.is_dir():
        frames = kitti_frames
        if intrinsics is None:
            intrinsics = source.parent / "calib_cam_to_cam.txt"
            if not intrinsics.is_file():
                raise FileNotFoundError(
                    f"input {source} is a KITTI drive folder, but {intrinsics} (its calibration) is missing; "
                    "give --intrinsics"
                )
    else:
        frames = source
        if intrinsics is None:
            raise ValueError(
                f"input {source}: fitting needs the camera's intrinsics: --intrinsics FILE (a JSON with fx, fy, cx, "
                "cy, or a KITTI calib_cam_to_cam.txt); a made-up focal length would make the geometry wrong"
            )
    if not intrinsics.is_file():
        raise FileNotFoundError(f"--intrinsics: {intrinsics} not found")
    return frames, intrinsics


def intrinsics_json(path: Path, camera: int) -> dict[str, Any]:
    """The intrinsics of ``path`` (JSON or KITTI calibration) as the JSON object that
    ``--dataset video`` reads, checked: a JSON is kept as it is, a calibration becomes
    ``fx fy cx cy`` in pixels of its ``S_rect`` size."""

    if path.suffix.lower() == ".txt":
        K, (width, height) = intrinsics_from_calib(path, cam=camera)
        if K[0, 1] != 0.0:
            raise ValueError(f"--intrinsics {path}: camera {camera} has a skew of {K[0, 1]}, which fit does not model")
        return {"fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2]),
                "width": int(width), "height": int(height)}  # fmt: skip
    read_intrinsics_json(path)  # every check of --dataset video, before anything is written
    return json.loads(path.read_text())


def frame_size(frames: Path) -> tuple[int, int]:
    """``(W, H)`` of the clip's frames: the first image of a folder, or a video's stream."""

    if frames.is_dir():
        files = image_files(frames, "sfmdepth fit")
        if len(files) < 3:
            raise ValueError(f"frame folder {frames} has {len(files)} images; fitting needs at least 3 (one triplet)")
        return image_size(files[0])
    return video_size(frames)


def training_size(frame_wh: tuple[int, int], preset_hw: tuple[int, int]) -> tuple[int, int]:
    """The training ``(H, W)`` for frames of ``frame_wh``: multiples of 32 with about the preset's
    pixel count (at most 10 % more) and the frames' aspect ratio — the score is the aspect error
    plus half the pixel-count change, both as |log| ratios. KITTI's 1242x375 keeps the presets'
    64x224; 16:9 footage trains at 96x160, 4:3 at 96x128 (instead of being squeezed to 3.5:1)."""

    aspect = frame_wh[0] / frame_wh[1]
    pixels = preset_hw[0] * preset_hw[1]
    best: tuple[float, int, int] | None = None
    for h in range(SIZE_MULTIPLE, 8 * SIZE_MULTIPLE + 1, SIZE_MULTIPLE):
        for w in range(SIZE_MULTIPLE, 32 * SIZE_MULTIPLE + 1, SIZE_MULTIPLE):
            if h * w > 1.1 * pixels:
                continue
            score = abs(math.log((w / h) / aspect)) + 0.5 * abs(math.log(h * w / pixels))
            if best is None or score < best[0]:
                best = (score, h, w)
    assert best is not None  # 32x32 always qualifies
    return best[1], best[2]


# --------------------------------------------------------------------------------- the folder
def _read_record(out: Path) -> Optional[dict[str, Any]]:
    path = out / FIT_FILE
    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path} cannot be read ({exc}); it is not a fit record") from None
    if not isinstance(record, dict) or "status" not in record:
        raise ValueError(f"{path} is not a record of sfmdepth fit (no status)")
    return record


def _write_record(out: Path, record: dict[str, Any]) -> None:
    write_text_atomic(out / FIT_FILE, json.dumps(record, indent=1, sort_keys=True) + "\n")


def _clear(out: Path) -> None:
    """``--force``: remove what fit wrote into ``out`` and nothing else."""
    for name in OWNED:
        p = out / name
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()


def _check_folder(out: Path, resume: bool, force: bool) -> Optional[dict[str, Any]]:
    """The output-folder policy (module docstring); returns the record to resume, if any."""
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"--out {out} is a file, not a folder")
    record = _read_record(out) if out.is_dir() else None
    others = (
        sorted(p.name for p in out.iterdir() if p.name not in OWNED and not p.name.startswith("."))
        if out.is_dir()
        else []
    )
    if resume:
        if record is None:
            raise FileNotFoundError(f"--resume: {out / FIT_FILE} not found: {out} holds no fit to continue")
        return record
    if record is None and others:
        raise FileExistsError(
            f"--out {out} is not empty and holds no fit ({', '.join(others[:3])} …); choose an empty or new folder"
        )
    if record is not None and not force:
        if record["status"] == "done":
            raise FileExistsError(
                f"--out {out} already holds a finished fit ({FIT_FILE}: {record.get('steps')} steps on "
                f"{record.get('input')}); pass --force to fit again (replacing it) or choose another folder"
            )
        raise FileExistsError(
            f"--out {out} holds an unfinished fit (status {record['status']!r}); continue it with --resume, or pass "
            "--force to start over"
        )
    if force:
        if others:
            raise FileExistsError(
                f"--force: {out} also holds files fit did not write ({', '.join(others[:3])} …); they are kept, "
                "so choose another folder"
            )
        _clear(out)
    return None


# --------------------------------------------------------------------------------- the budget
def _probe_step_seconds(cfg: TrainConfig, dataset: Any, probe_dir: Path) -> float:
    """Seconds per training step of ``cfg`` on this machine, measured on a throwaway trainer
    (its weights are discarded; the real run starts from the same seed as if it had not run)."""

    trainer = Trainer(dataclasses.replace(cfg, steps=PROBE_STEPS, init=""), probe_dir, dataset=dataset, progress=False)
    batches = trainer._batches()
    trainer.train_step(next(batches))  # warm-up: allocations, the first frames decoded
    start = time.perf_counter()
    for _ in range(PROBE_STEPS - 1):
        trainer.train_step(next(batches))
    seconds = (time.perf_counter() - start) / (PROBE_STEPS - 1)
    trainer.close()  # its TensorBoard thread must not write into the folder removed next
    shutil.rmtree(probe_dir, ignore_errors=True)
    return seconds


def steps_for_budget(budget_s: float, step_s: float, reserve_s: float) -> int:
    """The steps that fit in ``budget_s`` seconds after ``reserve_s`` (the depth files), with
    :data:`STEP_MARGIN` on each step's measured ``step_s``; at least 1.

    Raises:
        ValueError: the budget leaves no time for a single step (the figures are named).
    """
    steps = math.floor((budget_s - reserve_s) / (step_s * (1.0 + STEP_MARGIN)))
    if steps < 1:
        raise ValueError(
            f"--minutes leaves {budget_s:.0f} s: writing the depth needs about {reserve_s:.0f} s and one training "
            f"step {step_s:.2f} s here, so no step fits; give more minutes or --steps"
        )
    return steps


class Planner:
    """The length of a ``--minutes`` fit, re-planned from its own steps: every :data:`REPLAN_EVERY`-th
    of the first plan, the steps left to the deadline at the mean step time of the last
    :data:`REPLAN_WINDOW` such intervals, with a :data:`REPLAN_MARGIN` margin. The cosine schedule
    follows the plan (its ``cfg.steps``), so it ends near lr/10 when the budget ends."""

    def __init__(self, deadline: float, first_plan: int) -> None:
        self.deadline = deadline
        self.steps = first_plan
        self.every = max(5, first_plan // REPLAN_EVERY)
        self.marks: list[tuple[int, float]] = []

    def __call__(self, step: int) -> int:
        if step == 1 or step % self.every == 0:  # step 1: after the warm-up step
            now = time.monotonic()
            self.marks.append((step, now))
            self.marks = self.marks[-(REPLAN_WINDOW + 1) :]
            (s0, t0), (s1, t1) = self.marks[0], self.marks[-1]
            if s1 > s0:
                step_s = (t1 - t0) / (s1 - s0)
                self.steps = step + max(0, math.floor((self.deadline - now) / (step_s * (1.0 + REPLAN_MARGIN))))
        return self.steps


def _depth_reserve_s(frames: int, formats: tuple[str, ...]) -> float:
    return frames * (DEPTH_SECONDS_PER_FRAME + (PLY_SECONDS_PER_FRAME if "ply" in formats else 0.0)) + 5.0


def _newest_checkpoint(run_dir: Path) -> tuple[Optional[Path], Optional[dict[str, Any]]]:
    """The checkpoint of ``run_dir`` with the highest step, loaded (``last.pt`` or a numbered one: a
    kill may come after a numbered checkpoint and before the next ``last.pt``); a numbered file's
    step is in its name, so each file is read at most once."""
    found = existing_checkpoints(run_dir)
    last = next((p for p in found if p.name == LAST_CHECKPOINT), None)
    numbered = [p for p in found if p is not last]
    ckpt = load_checkpoint_file(last) if last is not None else None
    if numbered and (ckpt is None or int(numbered[-1].stem.split("_")[1]) > int(ckpt["step"])):
        return numbered[-1], load_checkpoint_file(numbered[-1])
    return last, ckpt


# --------------------------------------------------------------------------------- the job
def fit(
    source: Optional[str],
    out_dir: str,
    intrinsics: Optional[str] = None,
    camera: int = 2,
    preset: str = DEFAULT_PRESET,
    overrides: Optional[dict[str, Any]] = None,
    steps: Optional[int] = None,
    minutes: Optional[float] = None,
    seed: int = 0,
    init: Optional[str] = None,
    formats: tuple[str, ...] = DEFAULT_FORMATS,
    resume: bool = False,
    force: bool = False,
    progress: bool = True,
    cache: Optional[Path] = None,
    synthetic: Optional[dict[str, Any]] = None,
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
    """

    started = time.monotonic()
    out = Path(out_dir)
    if steps is not None and minutes is not None:
        raise ValueError("--steps and --minutes are two budgets; give one")
    if steps is not None and steps < 1:
        raise ValueError(f"--steps must be >= 1, got {steps}")
    if minutes is not None and not (math.isfinite(minutes) and minutes > 0):
        raise ValueError(f"--minutes must be a number > 0, got {minutes}")
    formats = tuple(dict.fromkeys(formats))
    unknown = [f for f in formats if f not in INFER_FORMATS]
    if unknown or not formats:
        raise ValueError(f"--format: unknown {unknown or 'empty list'}; choose from {', '.join(INFER_FORMATS)}")
    if resume and (force or steps is not None or minutes is not None or init is not None or overrides):
        raise ValueError(
            "--resume continues the recorded fit as it was started; give no --force, budget, --init or --set"
        )
    out.mkdir(parents=True, exist_ok=True)
    with lock_folder(out, "sfmdepth fit"):
        record = _check_folder(out, resume, force)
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
        write_text_atomic(out / INTRINSICS_FILE, json.dumps(intrinsics_json(intr, camera), indent=1) + "\n")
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
            "budget": {"steps": steps} if steps is not None else {"minutes": minutes or DEFAULT_MINUTES},
            "commit": git_commit(),
        }
        return _run(out, record, progress, started, probe=cfg)


def _run(out: Path, record: dict[str, Any], progress: bool, started: float, probe: Optional[TrainConfig]) -> int:
    """Train (fresh when ``probe`` is the config to start, else from the newest checkpoint), then
    write the depth files; keeps ``fit.json`` up to date at each stage."""

    run_dir = out / RUN_DIR
    formats = tuple(record["formats"])
    ckpt_path, ckpt = _newest_checkpoint(run_dir) if probe is None else (None, None)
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
    dataset = VideoFolderDataset(cfg.data, cfg.intrinsics, cfg.height, cfg.width, augment=cfg.augment, seed=cfg.seed)
    frames = dataset.num_frames
    dataset.preload()  # every frame decoded once: the probe times steady steps, training skips the decoding
    deadline, planner = None, None
    if probe is not None:
        if "minutes" in record["budget"]:
            budget_s = 60.0 * record["budget"]["minutes"]
            print("sfmdepth fit: measuring the step time …", file=sys.stderr)
            step_s = _probe_step_seconds(cfg, dataset, out / ".probe")
            left = budget_s - (time.monotonic() - started)
            reserve_s = _depth_reserve_s(frames, formats)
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
        _write_record(out, record)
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
                _write_record(out, record)
                print(f"sfmdepth fit: stopped; continue with: sfmdepth fit --resume --out {out}", file=sys.stderr)
                return rc
            record["status"] = "writing depth"
            _write_record(out, record)
        else:
            bar.update(cfg.steps)
        bar.total = bar.n + frames  # a run stopped at its deadline has fewer steps to show
        t0 = time.monotonic()
        infer(
            run_dir / CHECKPOINT_DIR / LAST_CHECKPOINT,
            cfg.data,
            out / DEPTH_DIR,
            device=cfg.device,
            formats=formats,
            intrinsics=out / INTRINSICS_FILE,
            overwrite=True,
            bar=bar,
        )
    finally:
        bar.close()
    record["seconds_depth"] = round(time.monotonic() - t0, 1)
    if probe is not None:  # one uninterrupted job: its whole time (a resumed one has seconds_train)
        record["seconds_total"] = round(time.monotonic() - started, 1)
    record["status"] = "done"
    _write_record(out, record)
    print(
        f"sfmdepth fit: {record['steps']} steps on {frames} frames; depth of every frame in {out / DEPTH_DIR} "
        f"({', '.join(formats)}); record in {out / FIT_FILE}",
        file=sys.stderr,
    )
    return 0


# --------------------------------------------------------------------------------- the command
def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``sfmdepth fit``."""

    p.add_argument("input", nargs="?", help="video file, folder of frames, or KITTI drive folder (…_drive_NNNN_sync)")
    p.add_argument("--out", required=True, help="fit folder: fit.json, intrinsics.json, run/, depth/")
    p.add_argument(
        "--intrinsics",
        help="intrinsics JSON (fx fy cx cy, as --dataset video takes) or KITTI calib_cam_to_cam.txt; a KITTI "
        "drive folder's own calibration by default",
    )
    p.add_argument(
        "--camera", type=int, default=2, choices=(0, 1, 2, 3), help="KITTI camera (drive folder, calib file)"
    )
    budget = p.add_mutually_exclusive_group()
    budget.add_argument("--minutes", type=float, help=f"budget of the whole job (default {DEFAULT_MINUTES:g})")
    budget.add_argument("--steps", type=int, help="training steps instead of a time budget (reproducible)")
    p.add_argument(
        "--preset",
        default=DEFAULT_PRESET,
        choices=sorted(PRESETS),
        help=f"training preset (default {DEFAULT_PRESET} with a cosine learning rate over the budget)",
    )
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="a training option on top of the preset, e.g. lr=0.001 (repeatable)")  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="seed of weights, data order and augmentation")
    p.add_argument(
        "--init",
        help=f"'{SYNTHETIC}' (the default): start from nets trained on the synthetic world, made on this machine "
        f"the first time (5-7 minutes of the budget on 2 cores) and kept in --cache; '{SCRATCH}': random "
        "weights; or a checkpoint of the preset's architecture (its weights)",
    )
    p.add_argument(
        "--cache",
        type=Path,
        help=f"folder of the synthetic start (default ${CACHE_ENV} or ~/.cache/sfmdepth)",
    )
    p.add_argument(
        "--format",
        default=",".join(DEFAULT_FORMATS),
        help="comma-separated depth outputs: " + "; ".join(f"{k} = {v}" for k, v in INFER_FORMATS.items()),
    )
    p.add_argument("--resume", action="store_true", help="continue the interrupted fit in --out")
    p.add_argument("--force", action="store_true", help="replace a fit already in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run_from_args(args: argparse.Namespace) -> int:
    """``sfmdepth fit`` from parsed arguments."""
    return fit(
        args.input,
        args.out,
        intrinsics=args.intrinsics,
        camera=args.camera,
        preset=args.preset,
        overrides=parse_overrides(args.overrides, reserved=RESERVED, owner="fit"),
        steps=args.steps,
        minutes=args.minutes,
        seed=args.seed,
        init=args.init,
        formats=tuple(f.strip() for f in args.format.split(",") if f.strip()),
        resume=args.resume,
        force=args.force,
        progress=not args.no_progress,
        cache=args.cache,
    )
