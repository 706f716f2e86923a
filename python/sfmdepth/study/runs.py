"""One run of a study: its folder, its state (done, partly trained, new), training it in chunks of
``eval_every`` steps to its budget (:mod:`.budget`), and pruning its checkpoints once it is
evaluated."""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any

from .. import train
from ..checkpoint import CHECKPOINT_DIR, LAST_CHECKPOINT, load_checkpoint_file
from .folder import _comparable, _config_difference, _read_json
from .budget import Budget, eval_steps
from .report import _write_json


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


#: Per run: the budget it was trained under (``{"minutes": M or null}``); a study with another
#: --minutes is refused on it, as one with another --steps is by the config.
BUDGET_FILE = "budget.json"


def _budget_difference(saved: Any, minutes: float | None) -> str | None:
    if saved == minutes:
        return None
    return f"--minutes {json.dumps(saved)} there, {json.dumps(minutes)} now"


def _run_state(
    run: _Run, out: Path, steps: int, eval_every: int, with_regions: bool, minutes: float | None = None
) -> tuple[str, int]:
    """``("done" | "trained" | "partial" | "new", the step reached)``; raises when the folder holds
    another config or another budget (``steps``: the run's ``cfg.steps``; ``minutes``: its minutes
    budget, None for a steps budget).

    ``"trained"``: a run evaluated without region rows while the study's test data has
    moving-object masks (``with_regions``): trained, to be evaluated again from its checkpoints.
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

    def check_budget(saved: Any, what: str) -> None:
        differ = _budget_difference(saved, minutes)
        if differ:
            raise ValueError(
                f"{run.run_dir} holds a {what} with a different budget ({differ}); use another --out or "
                "delete that folder"
            )

    if run.metrics_path.is_file():
        m = _read_json(run.metrics_path)
        check(m.get("config", {}), "metrics.json")
        check_budget(m.get("minutes"), "metrics.json")
        final = int(m.get("final_step", steps))
        if all(str(s) in m.get("steps", {}) for s in eval_steps(final, eval_every)):
            if m.get("regions", False) or not with_regions:
                return "done", final
            # Evaluated before the data had moving-object masks (or before kitti-eval had
            # regions): trained, to be evaluated again from its checkpoints.
            return "trained", final
    saved = run.run_dir / "config.json"
    if saved.is_file():
        check(_read_json(saved), "training run (config.json)")
    budget_file = run.run_dir / BUDGET_FILE
    if budget_file.is_file():
        check_budget(_read_json(budget_file).get("minutes"), BUDGET_FILE)
    last = run.run_dir / CHECKPOINT_DIR / LAST_CHECKPOINT
    if last.is_file():
        if not budget_file.is_file():  # trained before budgets were recorded: a steps budget
            check_budget(None, "training run (last.pt)")
        step = int(load_checkpoint_file(last)["step"])
        return ("trained" if step >= steps else "partial"), step
    return "new", 0


def _train_run(run: _Run, budget: Budget, bar: Any) -> int:
    """Train (or continue) one run in chunks of ``eval_every`` steps until its budget is spent;
    returns the step it ended at, whose numbered checkpoint is written. ``bar`` advances per chunk.

    With minutes, each chunk's deadline is its start plus the budget left (``budget.seconds`` less
    the run's ``train_seconds``, resumes included): the chunk ends early when no step may start."""

    trainer = train.Trainer(run.cfg, run.run_dir, progress=False)
    last = run.run_dir / train.CHECKPOINT_DIR / train.LAST_CHECKPOINT
    if last.is_file():
        trainer.resume()
    else:
        _write_json(run.run_dir / BUDGET_FILE, {"minutes": budget.minutes})
        trainer.save_checkpoint(f"step_{0:07d}.pt")  # the untrained net is step 0
    while trainer.step < budget.cap:
        k = min(budget.eval_every - trainer.step % budget.eval_every, budget.cap - trainer.step)
        before = trainer.step
        if budget.seconds is None:
            rc = trainer.train(steps=k)
        else:
            left = budget.seconds - trainer.train_seconds
            if left <= 0:
                break
            rc = trainer.train(steps=k, deadline=time.monotonic() + left)
        if bar is not None:
            bar.update(trainer.step - before)
        if rc != 0:
            raise StudyStopped(rc, run.run_dir)
        if trainer.step < before + k:  # the deadline ended the chunk: the budget is spent
            break
    if not run.checkpoint(trainer.step).is_file():  # a minutes run ends between two checkpoints
        trainer.save_checkpoint()
    return trainer.step


def _prune_checkpoints(run: _Run, final_step: int) -> None:
    """Delete the numbered checkpoints of an evaluated run except the final one (``last.pt`` stays)."""

    final = f"step_{final_step:07d}.pt"
    for p in (run.run_dir / CHECKPOINT_DIR).glob("step_*.pt"):
        if p.name != final:
            p.unlink()
