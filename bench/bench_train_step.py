"""One training step of the real :class:`sfmdepth.train.Trainer`, part by part (prints ms; asserts nothing).

For the presets ``cpu-small`` and ``paper`` the Trainer is built on a tiny synthetic KITTI-format
set (``sfmdepth.data.synth.synthesize``, rendered once into a temp folder) and one step is timed
in the Trainer's own stages, in the order of ``Trainer.train_step``:

* data      — ``next()`` on ``trainer._batches()`` (DataLoader, ``num_workers=0``) plus the copy to
  the device;
* forward   — ``predict_depth`` + ``predict_poses`` + ``compute_losses`` (the objective);
* backward  — ``zero_grad`` + learning-rate update + ``losses["total"].backward()``;
* optimiser — ``optimizer.step()`` (NAdam);
* EMA       — ``update_ema()``;
* step      — the whole instrumented step, data included (samples/s = batch / step).

``train_step ms`` is a check that the parts add up: ``Trainer.train_step`` itself on an already
loaded batch (so data excluded; median of up to 3 calls), measured where it is cheap (not for ``paper`` on CPU, and not
under autocast, which ``train_step`` does not use). ``Trainer.log`` is left out of the
instrumented step: with ``log_every`` huge and ``image_every=0`` it writes nothing.

Each row runs in a fresh interpreter, so one row's threads and memory do not leak into the next.
Peak memory: CPU rows report the process's resident-set high-water mark
(``resource.getrusage(RUSAGE_SELF).ru_maxrss``: imports, model, optimiser state and the step all
included); CUDA rows report ``torch.cuda.max_memory_allocated`` (GPU tensors only).

The KittiRawDataset keeps decoded, resized frames in memory, so after the warm-up step the data
figure is sampling + augmentation + collation, not PNG decoding.

Rows: CPU ``cpu-small`` at 1 and 2 torch threads (side by side, with the ratio), CPU ``paper``
(1–2 steps: ResNet-50 at 128×416 is slow on CPU; when the batch-8 warm-up step runs past
``SFMDEPTH_BENCH_STEP_LIMIT_S`` it is stopped and the row is measured at batch 2 instead), and,
when CUDA is available, both presets on CUDA in float32 and under bf16 autocast (around the
forward only, as ``torch.autocast`` recommends).

Environment: ``SFMDEPTH_BENCH_REPEATS`` (default 5) timed steps for ``cpu-small`` and CUDA rows,
median reported, after one warm-up step; ``SFMDEPTH_BENCH_PAPER_BATCH`` (default: the preset's 8;
when set, no batch-2 fallback); ``SFMDEPTH_BENCH_THREADS`` (default 1) torch threads of the CPU
``paper`` row; ``SFMDEPTH_BENCH_STEP_LIMIT_S`` (default 60).
"""

from __future__ import annotations

import json
import os
import queue
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPEATS = int(os.environ.get("SFMDEPTH_BENCH_REPEATS", "5"))
PAPER_BATCH_ENV = os.environ.get("SFMDEPTH_BENCH_PAPER_BATCH")
PAPER_THREADS = int(os.environ.get("SFMDEPTH_BENCH_THREADS", "1"))
STEP_LIMIT_S = float(os.environ.get("SFMDEPTH_BENCH_STEP_LIMIT_S", "60"))
PAPER_FALLBACK_BATCH = 2
CPU_SMALL_THREADS = (1, 2)
RESULT = "RESULT "
WARMUP_START = "WARMUP_START"


# ------------------------------------------------------------------------------------ worker
def worker(spec: dict) -> dict:
    """Build the Trainer described by ``spec``, time one warm-up + ``repeats`` steps, return the figures."""
    import contextlib
    import resource

    import torch

    from benchtools import timed_step_overrides
    from sfmdepth.config import config_from_preset
    from sfmdepth.train import Trainer, learning_rate

    if spec["threads"]:
        torch.set_num_threads(spec["threads"])
    cuda = spec["device"] == "cuda"
    overrides = timed_step_overrides(spec["data"], spec["device"], spec["batch"])
    cfg = config_from_preset(spec["preset"], **overrides)
    with tempfile.TemporaryDirectory(prefix="sfmdepth-bench-run-") as run_dir:
        trainer = Trainer(cfg, run_dir, progress=False)
        dev = trainer.device
        batches = trainer._batches()
        autocast = (
            torch.autocast("cuda", dtype=torch.bfloat16) if spec["autocast"] == "bf16" else contextlib.nullcontext()
        )

        def now() -> float:
            if cuda:
                torch.cuda.synchronize()
            return time.perf_counter()

        def step() -> dict[str, float]:
            # Trainer.train_step, stage by stage (see the module docstring).
            t0 = now()
            batch = next(batches)
            batch = {k: v.to(dev, non_blocking=True) if torch.is_tensor(v) else v for k, v in batch.items()}
            t1 = now()
            trainer.depth_net.train()
            trainer.pose_net.train()
            with autocast:
                disps = trainer.predict_depth(batch)
                poses, taus = trainer.predict_poses(batch)
                losses = trainer.compute_losses(batch, disps, poses, taus)
            t2 = now()
            trainer.optimizer.zero_grad(set_to_none=True)
            for group in trainer.optimizer.param_groups:
                group["lr"] = learning_rate(trainer.cfg, trainer.step)
            losses["total"].backward()
            t3 = now()
            trainer.optimizer.step()
            trainer.step += 1
            t4 = now()
            trainer.update_ema()
            t5 = now()
            ms = lambda a, b: (b - a) * 1e3  # noqa: E731
            return dict(
                data=ms(t0, t1),
                forward=ms(t1, t2),
                backward=ms(t2, t3),
                optimiser=ms(t3, t4),
                ema=ms(t4, t5),
                step=ms(t0, t5),
            )

        print(WARMUP_START, flush=True)
        warm = step()
        repeats = spec["repeats"]
        if spec.get("one_step_after_s") and warm["step"] > spec["one_step_after_s"] * 1e3:
            repeats = 1
        runs = [step() for _ in range(repeats)]
        figures = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
        figures["train_step"] = None
        if spec["check_train_step"]:
            batch = next(batches)
            times = []
            for _ in range(min(repeats, 3)):
                t0 = now()
                trainer.train_step(batch)
                times.append((now() - t0) * 1e3)
            figures["train_step"] = statistics.median(times)
        if cuda:
            peak_mb, peak_of = torch.cuda.max_memory_allocated() / 2**20, "cuda alloc"
        else:
            peak_mb, peak_of = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "RSS"  # KiB on Linux
        return dict(
            figures,
            warmup=warm["step"],
            repeats=repeats,
            batch=cfg.batch_size,
            size=f"{cfg.height}x{cfg.width}",
            encoder=cfg.encoder,
            threads=torch.get_num_threads(),
            peak_mb=peak_mb,
            peak_of=peak_of,
        )


# ------------------------------------------------------------------------------------ parent
def run_row(spec: dict, warmup_limit_s: float | None = None) -> dict | None:
    """Run one row in a fresh interpreter; None when its warm-up step ran past ``warmup_limit_s``."""
    proc = subprocess.Popen(
        [sys.executable, __file__, "--worker", json.dumps(spec)], stdout=subprocess.PIPE, text=True, bufsize=1
    )
    lines: queue.Queue = queue.Queue()

    def reader() -> None:
        for line in proc.stdout:
            lines.put(line)
        lines.put(None)

    threading.Thread(target=reader, daemon=True).start()
    result, deadline = None, None
    while True:
        timeout = None if deadline is None else max(0.0, deadline - time.monotonic())
        try:
            line = lines.get(timeout=timeout)
        except queue.Empty:  # the warm-up step is still running past the limit
            proc.kill()
            proc.wait()
            return None
        if line is None:
            break
        if line.startswith(WARMUP_START):
            if warmup_limit_s is not None:
                deadline = time.monotonic() + warmup_limit_s
        elif line.startswith(RESULT):
            result = json.loads(line[len(RESULT) :])
            deadline = None
        else:
            print(line, end="", flush=True)
    if proc.wait() != 0 or result is None:
        raise RuntimeError(f"benchmark row {spec['label']} failed (exit {proc.returncode})")
    print(
        f"  {spec['label']}: batch {result['batch']}, {result['step']:.0f} ms/step (warm-up {result['warmup']:.0f} ms)",
        flush=True,
    )
    return result


def fmt(value: float | None, digits: int = 1) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def main() -> None:
    import torch

    from sfmdepth.config import PRESETS, TrainConfig
    from sfmdepth.data.synth import synthesize

    started = time.perf_counter()
    preset_batch = lambda name: PRESETS[name].get("batch_size", TrainConfig.batch_size)  # noqa: E731
    paper_batch = int(PAPER_BATCH_ENV) if PAPER_BATCH_ENV else preset_batch("paper")
    # One drive, no test drive: every inner frame is a training sample, and there must be at
    # least one batch (8 frames of one drive hold only 6 triplets, 5 with the default test frame).
    frames = max(8, max(paper_batch, preset_batch("cpu-small")) + 2)
    with tempfile.TemporaryDirectory(prefix="sfmdepth-bench-data-") as tmp:
        data = str(Path(tmp) / "kitti")
        t0 = time.perf_counter()
        synthesize(data, seed=0, num_drives=1, frames_per_drive=frames, width=416, height=128, num_test_drives=0)
        print(
            f"synthetic KITTI set: 1 drive, {frames} frames at 416×128, {frames - 2} training triplets "
            f"(rendered in {time.perf_counter() - t0:.1f} s); torch {torch.__version__}, {os.cpu_count()} CPU(s)",
            flush=True,
        )

        base = dict(data=data, batch=None, autocast="fp32", repeats=REPEATS, check_train_step=True)
        rows: list[tuple[dict, dict]] = []
        for threads in CPU_SMALL_THREADS:
            spec = dict(base, label=f"cpu-small cpu t{threads}", preset="cpu-small", device="cpu", threads=threads)
            rows.append((spec, run_row(spec)))

        spec = dict(
            base,
            label="paper cpu",
            preset="paper",
            device="cpu",
            threads=PAPER_THREADS,
            batch=paper_batch,
            repeats=2,
            one_step_after_s=STEP_LIMIT_S / 2,
            check_train_step=False,
        )
        fallback = PAPER_BATCH_ENV is None and paper_batch > PAPER_FALLBACK_BATCH
        result = run_row(spec, warmup_limit_s=STEP_LIMIT_S if fallback else None)
        if result is None:
            print(
                f"paper on CPU: the batch-{paper_batch} warm-up step ran past {STEP_LIMIT_S:.0f} s on this machine; "
                f"stopped it and measured at batch {PAPER_FALLBACK_BATCH} instead",
                flush=True,
            )
            spec = dict(spec, batch=PAPER_FALLBACK_BATCH)
            result = run_row(spec)
        rows.append((spec, result))

        if torch.cuda.is_available():
            for preset in ("cpu-small", "paper"):
                for autocast in ("fp32", "bf16"):
                    spec = dict(
                        base,
                        label=f"{preset} cuda {autocast}",
                        preset=preset,
                        device="cuda",
                        threads=None,
                        autocast=autocast,
                        check_train_step=autocast == "fp32",
                    )
                    rows.append((spec, run_row(spec)))
            cuda_note = None
        else:
            cuda_note = (
                "CUDA rows skipped: torch.cuda.is_available() is False on this machine "
                f"(torch {torch.__version__}, CUDA build {torch.version.cuda or 'none'})"
            )

    head = (
        f"{'preset':<10}{'device':<7}{'thr/amp':<8}{'batch':>6}{'size':>8}{'steps':>6}{'data ms':>10}"
        f"{'fwd ms':>10}{'bwd ms':>10}{'optim ms':>10}{'EMA ms':>9}{'step ms':>10}{'samples/s':>10}"
        f"{'peak MB':>9} {'peak of':<11}{'train_step ms':>14}"
    )
    print("\ntraining step of sfmdepth.train.Trainer, median of the timed steps after 1 warm-up step")
    print(head)
    print("-" * len(head))
    for spec, r in rows:
        mode = f"t{r['threads']}" if spec["device"] == "cpu" else spec["autocast"]
        print(
            f"{spec['preset']:<10}{spec['device']:<7}{mode:<8}{r['batch']:>6}{r['size']:>8}{r['repeats']:>6}"
            f"{fmt(r['data']):>10}{fmt(r['forward']):>10}{fmt(r['backward']):>10}{fmt(r['optimiser']):>10}"
            f"{fmt(r['ema']):>9}{fmt(r['step']):>10}{fmt(1e3 * r['batch'] / r['step'], 2):>10}"
            f"{fmt(r['peak_mb'], 0):>9} {r['peak_of']:<11}{fmt(r['train_step']):>14}"
        )
    by_label = {spec["label"]: r for spec, r in rows}
    one, two = (by_label[f"cpu-small cpu t{t}"] for t in CPU_SMALL_THREADS)
    print("\ncpu-small on CPU, 1 vs 2 torch threads (t1 ms / t2 ms; > 1 means 2 threads are faster):")
    print(
        "  "
        + "  ".join(
            f"{part} {one[part] / two[part]:.2f}"
            for part in ("data", "forward", "backward", "optimiser", "ema", "step")
        )
    )
    for preset in ("cpu-small", "paper"):
        if f"{preset} cuda fp32" in by_label:
            a, b = by_label[f"{preset} cuda fp32"], by_label[f"{preset} cuda bf16"]
            print(
                f"{preset} on CUDA, fp32 / bf16 autocast: forward {a['forward'] / b['forward']:.2f}, "
                f"backward {a['backward'] / b['backward']:.2f}, step {a['step'] / b['step']:.2f}, "
                f"peak memory {a['peak_mb'] / b['peak_mb']:.2f}"
            )
    if cuda_note:
        print(cuda_note)
    print(f"(total {time.perf_counter() - started:.0f} s)")


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--worker":
        print(RESULT + json.dumps(worker(json.loads(sys.argv[2]))), flush=True)
    else:
        main()
