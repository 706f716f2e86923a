"""The time budget of ``sfmdepth fit --minutes``: a probe of the step time, the first plan, and
the :class:`Planner` that re-plans the run's length from its own steps (docs/design.md "Fitting a
clip")."""

from __future__ import annotations

import dataclasses
import math
import shutil
import time
from pathlib import Path
from typing import Any

from .config import TrainConfig
from .train import Trainer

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
#: And for the confidence pass (fit_confidence: both nets and two warps a frame at the training
#: size). Measured with one thread: the depth and the confidence of 72 KITTI frames took 15 s
#: (0.21 s a frame), of 80 synthetic frames 9 s.
CONFIDENCE_SECONDS_PER_FRAME = 0.05


def probe_step_seconds(cfg: TrainConfig, dataset: Any, probe_dir: Path) -> float:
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


def depth_reserve_s(frames: int, formats: tuple[str, ...]) -> float:
    per_frame = (
        DEPTH_SECONDS_PER_FRAME + CONFIDENCE_SECONDS_PER_FRAME + (PLY_SECONDS_PER_FRAME if "ply" in formats else 0.0)
    )
    return frames * per_frame + 5.0
