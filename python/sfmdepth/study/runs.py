"""One run of a study: its folder, its state (done, partly trained, new), training it in chunks of
``eval_every`` steps, and pruning its checkpoints once it is evaluated."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

from .. import train
from ..checkpoint import CHECKPOINT_DIR, LAST_CHECKPOINT, load_checkpoint_file
from .folder import _comparable, _config_difference, _read_json
from .report import _expected_steps, _write_json


class StudyStopped(Exception):
    """A signal stopped a training run (its ``last.pt`` is written); ``rc`` is the exit code."""

    def __init__(self, rc: int, run_dir: Path) -> None:
        super().__init__(f"stopped during {run_dir} (exit code {rc}); run the same command again to resume")
        self.rc = rc
        self.run_dir = run_dir


@dataclasses.dataclass
class _Run:
    variant: str
    seed: int
    cfg: Any  # TrainConfig
    run_dir: Path

    @property
    def metrics_path(self) -> Path:
        return self.run_dir / "metrics.json"

    def checkpoint(self, step: int) -> Path:
        """The numbered checkpoint of ``step`` (step 0 is the untrained net)."""

        return self.run_dir / CHECKPOINT_DIR / f"step_{step:07d}.pt"


def _run_state(run: _Run, out: Path, steps: int, eval_every: int, with_regions: bool) -> tuple[str, int]:
    """``("done" | "partial" | "new", steps already trained)``; raises when the folder holds another config.

    A run evaluated without region rows counts as trained but not evaluated when the study's test
    data has moving-object masks (``with_regions``).
    """

    want = _comparable(run.cfg.to_dict(), out)

    def check(saved: dict[str, Any], what: str) -> None:
        try:
            have = _comparable(saved, out)
        except (ValueError, TypeError) as exc:
            raise ValueError(f"{run.run_dir}: cannot read the config of its {what}: {exc}") from exc
        if have != want:
            raise ValueError(
                f"{run.run_dir} holds a {what} with a different config (differs in "
                f"{_config_difference(have, want)}); use another --out or delete that folder"
            )

    if run.metrics_path.is_file():
        m = _read_json(run.metrics_path)
        check(m.get("config", {}), "metrics.json")
        if all(str(s) in m.get("steps", {}) for s in _expected_steps(steps, eval_every)):
            if m.get("regions", False) or not with_regions:
                return "done", steps
            # Evaluated before the data had moving-object masks (or before kitti-eval had
            # regions): trained, to be evaluated again from its checkpoints.
            return "partial", steps
    saved = run.run_dir / "config.json"
    if saved.is_file():
        check(_read_json(saved), "training run (config.json)")
    last = run.run_dir / CHECKPOINT_DIR / LAST_CHECKPOINT
    if last.is_file():
        return "partial", int(load_checkpoint_file(last)["step"])
    return "new", 0


def _train_run(run: _Run, steps: int, eval_every: int, bar: Any, done: int) -> dict[str, Any]:
    """Train (or continue from ``done`` steps) one run to ``steps``, updating ``bar`` per chunk; returns its timing."""

    timing_path = run.run_dir / "timing.json"
    timing = _read_json(timing_path) if timing_path.is_file() else {"train_seconds": 0.0, "steps_timed": 0}
    if done >= steps:  # trained, not yet evaluated
        return timing
    trainer = train.Trainer(run.cfg, run.run_dir, progress=False)
    last = run.run_dir / train.CHECKPOINT_DIR / train.LAST_CHECKPOINT
    if last.is_file():
        trainer.resume()
    else:
        trainer.save_checkpoint(f"step_{0:07d}.pt")  # the untrained net is step 0
        timing = {"train_seconds": 0.0, "steps_timed": 0}
    while trainer.step < steps:
        k = min(eval_every - trainer.step % eval_every, steps - trainer.step)
        before = trainer.step
        t0 = time.perf_counter()
        rc = trainer.train(steps=k)
        timing["train_seconds"] += time.perf_counter() - t0
        timing["steps_timed"] += trainer.step - before
        _write_json(timing_path, timing)
        if bar is not None:
            bar.update(trainer.step - before)
        if rc != 0:
            raise StudyStopped(rc, run.run_dir)
    return timing


def _prune_checkpoints(run: _Run, steps: int) -> None:
    """Delete the numbered checkpoints of an evaluated run except the final one (``last.pt`` stays)."""

    final = f"step_{steps:07d}.pt"
    for p in (run.run_dir / CHECKPOINT_DIR).glob("step_*.pt"):
        if p.name != final:
            p.unlink()
