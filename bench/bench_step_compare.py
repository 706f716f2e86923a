"""The training step of an earlier commit and of this checkout, side by side in one run (issue 22).

    python bench/bench_step_compare.py [--base 2e941a7 | --no-base] [--presets cpu-synth,cpu-real,paper]
                                       [--threads 1,2] [--rounds 7] [--set KEY=VALUE ...]
                                       [--variant LABEL:KEY=VALUE,...] [--device cpu|cuda]

The earlier commit's Python code is checked out with ``git worktree`` into a temporary folder (and
removed afterwards); it runs with the native module installed here (``warpcore._native``, copied
next to its Python package — the binding's API has not changed since ``2e941a7``). For every
(preset, thread count) two worker processes build the same :class:`sfmdepth.train.Trainer` on the
same synthetic KITTI-format set, each from its own code, and after two warm-up steps the parent
asks them for one ``Trainer.train_step`` at a time, alternating base, head, base, head…, so that a
change of the machine's speed during the run hits both sides alike. Each side times its own step
(``time.perf_counter`` around ``train_step`` on one loaded batch: data loading excluded) and the
table prints the medians and the ratio base/head (> 1: this checkout is faster).

``paper`` runs at batch 2 (128×416, ResNet-50) with 3 rounds; the CPU presets at their own batch.
``--set`` applies config overrides to the head side only (e.g. ``--set channels_last=true`` or
``--set amp=bf16``: what a speed option buys against the base). ``--variant`` adds further head
sides, each with its own overrides (``--variant bf16:amp=bf16``), interleaved with the others;
ratios are against the first side (the base, or the first variant with ``--no-base``).
``--device cuda`` times on the GPU (``torch.cuda.synchronize`` around each step; ``paper`` at its
own batch 8 there): ``bench/gpu_check.sh`` runs it with every speed option. Nothing is asserted;
tests never time anything.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAPER_BATCH = 2
PAPER_ROUNDS = 3


def worker(spec: dict) -> None:
    """Build the Trainer of ``spec`` and answer ``step`` lines on stdin with the step's ms."""
    import torch

    torch.set_num_threads(spec["threads"])
    import sfmdepth
    from benchtools import timed_step_overrides
    from sfmdepth.config import config_from_preset
    from sfmdepth.train import Trainer

    overrides = timed_step_overrides(spec["data"], spec["device"], spec["batch"])
    overrides.update(spec.get("overrides", {}))
    cfg = config_from_preset(spec["preset"], **overrides)
    with tempfile.TemporaryDirectory(prefix="sfmdepth-compare-run-") as run_dir:
        trainer = Trainer(cfg, run_dir, progress=False)
        batch = next(trainer._batches())
        print(json.dumps({"ready": str(Path(sfmdepth.__file__).parent), "batch": cfg.batch_size}), flush=True)
        sync = torch.cuda.synchronize if spec["device"] == "cuda" else (lambda: None)
        for line in sys.stdin:
            if line.strip() != "step":
                break
            sync()
            t0 = time.perf_counter()
            trainer.train_step(batch)
            sync()
            print(json.dumps({"ms": (time.perf_counter() - t0) * 1e3}), flush=True)


class Side:
    """One worker process: ``step()`` runs one training step there and returns its ms."""

    def __init__(self, label: str, python_path: Path, spec: dict) -> None:
        env = dict(os.environ, PYTHONPATH=str(python_path), OMP_NUM_THREADS=str(spec["threads"]))
        self.label = label
        self.proc = subprocess.Popen(
            [sys.executable, __file__, "--worker", json.dumps(spec)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            env=env,
            cwd=tempfile.gettempdir(),  # not the repository: its python/ must not shadow PYTHONPATH
        )
        hello = self._read()
        self.package, self.batch = hello["ready"], hello["batch"]
        if not Path(self.package).is_relative_to(python_path):
            self.close()
            raise RuntimeError(f"{label}: imported sfmdepth from {self.package}, not from {python_path}")

    def _read(self) -> dict:
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"{self.label}: the worker exited (code {self.proc.wait()})")
        return json.loads(line)

    def step(self) -> float:
        self.proc.stdin.write("step\n")
        self.proc.stdin.flush()
        return self._read()["ms"]

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.stdin.close()
            self.proc.wait()


def checkout(commit: str, into: Path) -> Path:
    """``git worktree add`` of ``commit`` with this installation's native module; its python/ path."""
    import warpcore._native as native

    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(into), commit], check=True)
    target = into / "python" / "warpcore" / Path(native.__file__).name
    shutil.copyfile(native.__file__, target)
    return into / "python"


def parse_variant(text: str) -> tuple[str, list[str]]:
    """``"bf16:amp=bf16,channels_last=true"`` -> ``("bf16", ["amp=bf16", "channels_last=true"])``."""
    label, _, items = text.partition(":")
    if not label:
        raise SystemExit(f"--variant: expected LABEL:KEY=VALUE,..., got {text!r}")
    return label, [item for item in items.split(",") if item]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--base", default="2e941a7", help="the earlier commit (default: issue 22's 2e941a7)")
    parser.add_argument("--no-base", action="store_true", help="time only this checkout's variants")
    parser.add_argument("--presets", default="cpu-synth,cpu-real,paper")
    parser.add_argument("--threads", default="1,2", help="torch CPU threads (one row each)")
    parser.add_argument("--rounds", type=int, default=7, help="timed steps per side (paper on CPU: 3)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="head-side override")
    parser.add_argument("--variant", action="append", default=[], metavar="LABEL:KEY=VALUE,...")
    parser.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    args = parser.parse_args()
    presets = args.presets.split(",")
    threads = [int(t) for t in args.threads.split(",")]

    import torch

    from sfmdepth.config import parse_overrides
    from sfmdepth.data.synth import synthesize

    def overrides(items: list[str]) -> dict:
        return parse_overrides(items, "--set/--variant", ("data", "split", "device"), "bench_step_compare")

    heads = [("head", overrides(args.set))] if args.set or not args.variant else []
    heads += [(label, overrides(items)) for label, items in map(parse_variant, args.variant)]
    if args.device == "cuda" and not torch.cuda.is_available():
        raise SystemExit(f"--device cuda: torch {torch.__version__} sees no CUDA device here")
    started = time.perf_counter()
    head_commit = subprocess.run(
        ["git", "-C", str(ROOT), "describe", "--always", "--dirty"], capture_output=True, text=True, check=True
    ).stdout.strip()
    rows = []
    with tempfile.TemporaryDirectory(prefix="sfmdepth-compare-") as tmp:
        base_tree = Path(tmp) / "base"
        base_python = None if args.no_base else checkout(args.base, base_tree)
        try:
            data = str(Path(tmp) / "kitti")
            synthesize(data, seed=0, num_drives=1, frames_per_drive=12, width=416, height=128, num_test_drives=0)
            where = torch.cuda.get_device_name() if args.device == "cuda" else f"{os.cpu_count()} CPU(s)"
            print(
                f"{'' if args.no_base else f'base {args.base} against '}head {head_commit}; "
                f"torch {torch.__version__}, {where}",
                flush=True,
            )
            for preset in presets:
                for n_threads in threads if args.device == "cpu" else [threads[0]]:
                    slow = preset == "paper" and args.device == "cpu"
                    spec = dict(
                        preset=preset,
                        threads=n_threads,
                        data=data,
                        device=args.device,
                        batch=PAPER_BATCH if slow else None,
                    )
                    sides = []
                    try:
                        if base_python is not None:
                            sides.append(Side("base", base_python, spec))
                        sides += [Side(label, ROOT / "python", dict(spec, overrides=o)) for label, o in heads]
                        for side in sides:  # warm-up (torch.compile compiles here)
                            side.step(), side.step()
                        times: dict[str, list[float]] = {side.label: [] for side in sides}
                        for _ in range(PAPER_ROUNDS if slow else args.rounds):
                            for side in sides:
                                times[side.label].append(side.step())
                    finally:
                        for side in sides:
                            side.close()
                    medians = {label: statistics.median(ms) for label, ms in times.items()}
                    rows.append((preset, n_threads, sides[0].batch, len(times[sides[0].label]), medians))
                    first = medians[sides[0].label]
                    print(
                        f"  {preset} t{n_threads}: "
                        + ", ".join(f"{k} {v:.0f} ms ({first / v:.2f}×)" for k, v in medians.items()),
                        flush=True,
                    )
        finally:
            if base_python is not None:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base_tree)], check=False)

    labels = list(rows[0][4])
    print(
        f"\nTrainer.train_step on {args.device}, median ms and samples/s "
        f"({'' if args.no_base else f'base {args.base}, '}head {head_commit}; interleaved, data excluded)"
    )
    for label, o in heads:
        print(f"  {label}: {', '.join(f'{k}={v}' for k, v in o.items()) or 'the preset as it is'}")
    widths = [max(12, len(k) + 5) for k in labels]
    ratio_widths = [max(10, len(labels[0]) + len(k) + 3) for k in labels[1:]]
    head = f"{'preset':<11}{'threads':>8}{'batch':>6}{'steps':>6}"
    head += "".join(f"{k + ' ms':>{w}}" for k, w in zip(labels, widths))
    head += "".join(f"{labels[0] + '/' + k:>{w}}" for k, w in zip(labels[1:], ratio_widths)) + f"{'samples/s':>11}"
    print(head)
    print("-" * len(head))
    for preset, n_threads, batch, steps, medians in rows:
        ms = [medians[k] for k in labels]
        print(
            f"{preset:<11}{n_threads if args.device == 'cpu' else '-':>8}{batch:>6}{steps:>6}"
            + "".join(f"{v:>{w}.0f}" for v, w in zip(ms, widths))
            + "".join(f"{ms[0] / v:>{w}.2f}" for v, w in zip(ms[1:], ratio_widths))
            + f"{1e3 * batch / ms[-1]:>11.2f}"
        )
    print(f"(samples/s of the last column's side; total {time.perf_counter() - started:.0f} s)")


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--worker":
        worker(json.loads(sys.argv[2]))
    else:
        main()
