"""The synthetic start of ``sfmdepth fit --init synthetic`` (docs/design.md "Fitting a clip").

A fit that starts from nets trained for a few hundred steps on the synthetic world (the demo's
world, :mod:`sfmdepth.data.synth`; the ``cpu-synth`` recipe) reaches a better depth of a real clip
in the same minutes than one that starts from random weights (docs/studies.md "Fitting a clip").
The start is made here, on this machine — the world is rendered and the nets trained locally,
nothing is downloaded — and only once: the weights are kept in a cache folder (``--cache``,
default ``$SFMDEPTH_CACHE``, else ``~/.cache/sfmdepth``) under a key of everything that makes them,
so the next fit on this machine starts at once.

The key (:func:`start_key`) covers the start's training config (without its paths), the world's
parameters, a layout version and the torch thread count (training is bit-identical only at one
thread count, so a ``--steps`` fit stays reproducible). Layout::

    <cache>/synthetic-start/<key>/start.pt     the EMA depth and pose weights and their config
    <cache>/synthetic-start/<key>/start.json   what they are: steps, seconds, world, commit
    <cache>/synthetic-start/<key>.partial/     while building: the world and the run

A build that is interrupted (Ctrl-C, a kill) continues from the run's ``last.pt`` the next time;
the finished weights appear in one ``rename``, so a reader never sees half a start. Two fits that
need the same start at once: the second is refused by name (the build folder's lock).

The start has the fit's architecture (encoder, decoder and pose widths, the pose scale) and
``cpu-synth``'s recipe and size with a batch of 2 and no forward warp (:data:`START_OVERRIDES`):
a ``cpu-real`` fit (the default) starts from a cheaper cousin of the demo's model (its preset,
training drives and budget).
"""

from __future__ import annotations

import dataclasses
import errno
import hashlib
import json
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any, Optional

import torch

from .checkpoint import CHECKPOINT_DIR, LAST_CHECKPOINT, CheckpointError, load_checkpoint_file, save_checkpoint_file
from .config import TrainConfig, config_from_preset
from .demo import DEMO_WORLD
from .files import lock_folder, write_text_atomic
from .version import git_commit

#: The recipe the start is trained with.
START_PRESET = "cpu-synth"
#: Its training steps: the demo's budget.
START_STEPS = 300
#: What the start changes in that recipe (docs/studies.md "The synthetic start in two minutes"):
#: batch 2 and no forward warp, a step 0.65x as long (0.33 against 0.51 s at two threads on the
#: 2-core VM), so the start's 300 steps and its world take about 2 minutes instead of 3.5. Fits of
#: 300 steps from it against the demo's recipe (3 seeds each): kitti_clips 0.138 against 0.142, the
#: stop-and-go world 0.253 against 0.291, drive 0013 0.191 against 0.188.
START_OVERRIDES: dict[str, Any] = {"batch_size": 2, "forward": False}
#: The world: the demo's two training drives of 50 frames (the texture grain that brings the image
#: gradients close to KITTI's; sfmdepth.demo), seed 0, without its test drive (nobody scores it).
WORLD: dict[str, Any] = {**DEMO_WORLD, "num_drives": DEMO_WORLD["num_drives"] - 1, "num_test_drives": 0}
#: The fields of a fit's config that the start takes over: the ones that fix the weights' shapes
#: (``Trainer.init_from`` checks them) and the pose net's output scale.
ARCHITECTURE = ("encoder", "width_mult", "pose_width", "pose_scale")
#: Version of the cache layout and of what goes into the key.
LAYOUT = 1
START_FILE = "start.pt"
RECORD_FILE = "start.json"
CACHE_ENV = "SFMDEPTH_CACHE"
#: Errors of a cache folder that cannot take the build (full, over quota, read-only, not ours):
#: the message then names the cache and where else to put it.
_CACHE_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM)


class StartInterrupted(Exception):
    """The build was stopped by a signal; ``code`` is the exit code (128 + signal). Running the
    same command again continues it."""

    def __init__(self, code: int) -> None:
        super().__init__(f"the synthetic start was interrupted (exit code {code})")
        self.code = code


def default_cache() -> Path:
    """``$SFMDEPTH_CACHE``, else ``~/.cache/sfmdepth``."""
    return Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "sfmdepth")


def start_config(fit_cfg: TrainConfig, steps: int, overrides: Optional[dict[str, Any]] = None) -> TrainConfig:
    """The training config of the start for a fit of ``fit_cfg`` (module docstring), without its
    data paths; ``overrides`` on top (tests: a smaller size)."""

    fields = {
        **{name: getattr(fit_cfg, name) for name in ARCHITECTURE},
        "steps": steps,
        "seed": WORLD["seed"],
        "device": fit_cfg.device,
        "image_every": 0,
        "checkpoint_every": steps,
        "autosave_minutes": 1.0,  # a kill loses at most a minute of the build
    }
    return config_from_preset(START_PRESET, **{**fields, **START_OVERRIDES, **(overrides or {})})


def start_key(cfg: TrainConfig, world: dict[str, Any]) -> str:
    """The cache key of a start trained with ``cfg`` on ``world`` at this torch thread count."""

    fields = {k: v for k, v in cfg.to_dict().items() if k not in ("data", "split")}
    text = json.dumps(
        {"layout": LAYOUT, "config": fields, "world": world, "threads": torch.get_num_threads()}, sort_keys=True
    )
    return f"{START_PRESET}-{cfg.steps}-" + hashlib.sha256(text.encode()).hexdigest()[:16]


def synthetic_start(
    fit_cfg: TrainConfig,
    cache: Optional[Path] = None,
    steps: int = START_STEPS,
    world: Optional[dict[str, Any]] = None,
    overrides: Optional[dict[str, Any]] = None,
    progress: bool = True,
) -> tuple[Path, dict[str, Any]]:
    """The start's weights for a fit of ``fit_cfg``: ``(start.pt, its record)``, built first when
    the cache does not hold them (the record's ``built_now`` says which).

    Raises:
        StartInterrupted: Ctrl-C or a kill during the build (the next call continues it).
        FolderInUseError: another process is building the same start.
        CheckpointError: a cached ``start.pt`` is damaged, or its ``start.json`` missing or
            unreadable (named, with the cache entry to delete).
        OSError: the cache cannot take the build (a full disk, read-only): the cache folder is
            named, with ``--cache`` / ``$SFMDEPTH_CACHE`` as the way out.
    """
    world = {**WORLD, **(world or {})}
    cfg = start_config(fit_cfg, steps, overrides)
    root = (cache or default_cache()) / "synthetic-start"
    key = start_key(cfg, world)
    final = root / key
    if (final / START_FILE).is_file():
        return final / START_FILE, {**_cached_record(final), "built_now": False}
    try:
        return _build(cfg, world, root, key, steps, progress)
    except OSError as exc:
        if exc.errno not in _CACHE_ERRNOS:
            raise
        raise OSError(
            exc.errno,
            f"the synthetic start's cache {root} cannot take the build: {exc}. It needs a few hundred MB while "
            f"building (about 200 MB of world and run, removed at the end); free space there, or give --cache "
            f"(or ${CACHE_ENV}) a folder on a disk with room",
        ) from exc


def _cached_record(final: Path) -> dict[str, Any]:
    """The record of a cached start, its weights verified first: a damaged entry is named, with
    the way out (delete it: the next fit builds it again), never used."""
    way_out = f"delete the cache entry {final} (the next fit builds it again)"
    try:
        load_checkpoint_file(final / START_FILE)
    except CheckpointError as exc:
        raise CheckpointError(f"{exc}; {way_out}") from None
    path = final / RECORD_FILE
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CheckpointError(f"the synthetic start {final} has no {RECORD_FILE} ({path}); {way_out}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"cannot read the synthetic start's record {path}: {exc}; {way_out}") from None
    if not isinstance(record, dict):
        raise CheckpointError(f"the synthetic start's record {path} is not a JSON object; {way_out}")
    return record


def _build(
    cfg: TrainConfig, world: dict[str, Any], root: Path, key: str, steps: int, progress: bool
) -> tuple[Path, dict[str, Any]]:
    """Build the start into ``root/key`` (module docstring: the layout, the resumable build)."""
    from .data.synth import synthesize  # the renderer: only when a start is built
    from .train import Trainer, run_lock

    final = root / key
    partial = root / f"{key}.partial"
    print(
        f"sfmdepth fit: building the synthetic start ({steps} steps of {START_PRESET} on the synthetic world; once "
        f"on this machine, kept in {final})",
        file=sys.stderr,
    )
    started = time.monotonic()
    with lock_folder(partial, "sfmdepth fit (building the synthetic start)"):
        data = partial / "world"
        if not (partial / "world.done").is_file():
            synthesize(data, overwrite=True, **world)
            write_text_atomic(partial / "world.done", "complete\n")
        cfg = dataclasses.replace(cfg, dataset="kitti", data=str(data), split=str(data / "train_files.txt"))
        run_dir = partial / "run"
        with run_lock(run_dir):
            trainer = Trainer(cfg, run_dir, progress=progress)
            if (run_dir / CHECKPOINT_DIR / LAST_CHECKPOINT).is_file():
                trainer.resume()
            rc = trainer.train()
            trainer.close()
        if rc != 0:
            raise StartInterrupted(rc)
        state = trainer.state_dict()
        building = root / f".{key}.tmp{os.getpid()}"
        shutil.rmtree(building, ignore_errors=True)
        building.mkdir(parents=True)
        save_checkpoint_file(
            {k: state[k] for k in ("format", "config", "step", "ema_depth", "ema_pose")}, building / START_FILE
        )
        record = {
            "preset": START_PRESET,
            "steps": trainer.step,
            "world": world,
            "threads": torch.get_num_threads(),
            "seconds": round(time.monotonic() - started, 1),
            "commit": git_commit(),
            "config": cfg.to_dict(),
        }
        write_text_atomic(building / RECORD_FILE, json.dumps(record, indent=1, sort_keys=True) + "\n")
        if final.exists():  # built meanwhile by a process that did not see our lock (another machine)
            shutil.rmtree(building)
        else:
            os.replace(building, final)
    shutil.rmtree(partial, ignore_errors=True)  # the world and the run: 200 MB that the cache does not need
    return final / START_FILE, {**record, "built_now": True}
