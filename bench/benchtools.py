"""Helpers shared by the benchmark scripts (imported from the script's own folder)."""

from __future__ import annotations

import statistics
import time
from pathlib import Path
from typing import Callable


def _times_ms(fn: Callable[[], object], repeats: int, warmup: int) -> list[float]:
    for _ in range(warmup):
        fn()  # allocations, thread pools, oneDNN's kernel choice
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return times


def median_ms(fn: Callable[[], object], repeats: int, warmup: int = 1) -> float:
    """Median wall time of ``fn`` in ms over ``repeats`` calls after ``warmup`` untimed ones."""
    return statistics.median(_times_ms(fn, repeats, warmup))


def min_ms(fn: Callable[[], object], repeats: int, warmup: int = 1) -> float:
    """Shortest wall time of ``fn`` in ms over ``repeats`` calls after ``warmup`` untimed ones."""
    return min(_times_ms(fn, repeats, warmup))


def timed_step_overrides(data: str, device: str, batch: int | None) -> dict:
    """``TrainConfig`` overrides for timing ``Trainer.train_step`` on a rendered set: no logging,
    no checkpoints, no loader workers; ``batch`` None keeps the preset's."""
    overrides = dict(
        data=data,
        split=str(Path(data) / "train_files.txt"),
        device=device,
        num_workers=0,
        image_every=0,
        log_every=10**9,
        checkpoint_every=10**9,
    )
    if batch:
        overrides["batch_size"] = batch
    return overrides
