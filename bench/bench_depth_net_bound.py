"""Is the training step bound by the depth net's arithmetic? (prints GFLOP, ms, GFLOP/s; asserts nothing).

Issue 22 asked for a ≥1.8× faster ``cpu-synth``/``cpu-real`` step at the same numbers. After the
objective rewrite the depth net's forward+backward is most of the step, so this script measures
how much of it is arithmetic the model defines (which no rewrite at the same numbers can remove)
and how fast this machine does that arithmetic:

1. **FLOPs** of one depth-net forward+backward at the preset's batch and size, counted by
   ``torch.utils.flop_counter.FlopCounterMode`` (convolutions and matmuls: 2 per multiply-add),
   split into encoder and decoder with a forward-only count.
2. **Time** of that forward+backward (median), in the preset's memory layout, in float32 and
   under CPU bf16 autocast (the ``amp=bf16`` option: different numbers, faster on CPUs with
   AVX-512 BF16 or AMX).
3. **The machine's reference rates** at the same thread count: torch's float32 matmul (MKL) on a
   1024³ product, and one 3×3 convolution forward+backward at a mid-encoder shape
   (oneDNN), so "GFLOP/s" can be read as a fraction of what this CPU gives one large op.

Read: if the depth net runs at a large fraction of the reference rates, the step is bound by the
model's arithmetic; then the remaining levers change the numbers (bf16, a smaller model or
input) or need more cores.

One such lever is measured beside its baseline: ``cpu-synth`` with ``encoder=resnet18-w0.5``
(ResNet-18 at half of every width, a quarter of its encoder's arithmetic; issue 31). Its ``vs``
column is its time and GFLOP over the full-encoder ``cpu-synth`` row's, in the same process.

Environment: ``SFMDEPTH_BENCH_REPEATS`` (default 5) timed repeats after 2 warm-ups, median;
``SFMDEPTH_BENCH_THREAD_LIST`` (default ``1,2``) torch thread counts, each in a fresh process.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

from benchtools import median_ms

REPEATS = int(os.environ.get("SFMDEPTH_BENCH_REPEATS", "5"))
THREAD_LIST = [int(t) for t in os.environ.get("SFMDEPTH_BENCH_THREAD_LIST", "1,2").split(",")]
#: (preset, batch, overrides): the CPU presets share one depth net (cpu-synth = cpu-real's net);
#: the narrow encoder on it; the paper's ResNet-50 at 128×416 at batch 2, as issue 22's paper row.
NARROW = {"encoder": "resnet18-w0.5"}
CASES = (("cpu-synth", None, {}), ("cpu-synth", None, NARROW), ("paper", 2, {}))


def worker(threads: int) -> dict:
    """All figures at ``threads`` torch threads (run in a fresh interpreter)."""
    import contextlib

    import torch
    import torch.nn.functional as F
    from torch.utils.flop_counter import FlopCounterMode

    from sfmdepth.config import config_from_preset
    from sfmdepth.models.build import depth_net_for

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    out: dict = {"threads": threads, "cases": []}

    a, b = torch.randn(1024, 1024), torch.randn(1024, 1024)
    out["matmul_gflops"] = 2 * 1024**3 / median_ms(lambda: a @ b, REPEATS, warmup=2) / 1e6
    x = torch.randn(4, 128, 8, 28, requires_grad=True)
    w = torch.randn(128, 128, 3, 3, requires_grad=True)
    conv_flop = 3 * 2 * x.numel() * 128 * 9  # forward, input gradient, weight gradient

    def conv_step() -> None:
        y = F.conv2d(x, w, padding=1)
        y.backward(torch.ones_like(y))

    out["conv_gflops"] = conv_flop / median_ms(conv_step, REPEATS, warmup=2) / 1e6

    for preset, batch, overrides in CASES:
        cfg = config_from_preset(preset, **overrides)
        b_size = batch or cfg.batch_size
        net = depth_net_for(cfg).train()
        img = torch.rand(b_size, 3, cfg.height, cfg.width)
        if cfg.channels_last:
            net = net.to(memory_format=torch.channels_last)
            img = img.contiguous(memory_format=torch.channels_last)

        def step(autocast: bool) -> None:
            ctx = torch.autocast("cpu", dtype=torch.bfloat16) if autocast else contextlib.nullcontext()
            with ctx:
                disps = net(img)
            sum(d.float().mean() for d in disps).backward()

        counter = FlopCounterMode(display=False)
        with counter:
            step(False)
        total = counter.get_total_flops()
        forward = FlopCounterMode(display=False)
        with forward, torch.no_grad():
            net(img)
        by_module = forward.get_flop_counts()
        enc = sum(by_module.get("DepthNet.encoder", {}).values())
        fp32 = median_ms(lambda: step(False), REPEATS, warmup=2)
        bf16 = median_ms(lambda: step(True), REPEATS, warmup=2)
        out["cases"].append(
            {
                "preset": preset,
                "encoder": cfg.encoder,
                "baseline": not overrides,
                "batch": b_size,
                "size": f"{cfg.height}x{cfg.width}",
                "gflop": total / 1e9,
                "encoder_share": enc / max(forward.get_total_flops(), 1),
                "fp32_ms": fp32,
                "bf16_ms": bf16,
            }
        )
        net.zero_grad(set_to_none=True)
    return out


def main() -> None:
    rows = []
    for threads in THREAD_LIST:
        proc = subprocess.run(
            [sys.executable, __file__, "--worker", str(threads)], capture_output=True, text=True, check=False
        )
        if proc.returncode != 0:
            sys.exit(f"worker at {threads} threads failed:\n{proc.stderr[-3000:]}")
        rows.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    print("depth net forward+backward (the model's arithmetic) against this machine's reference rates")
    print(
        f"{'threads':>7} {'preset':<10} {'encoder':<13} {'batch':>5} {'size':>8} {'GFLOP':>7} {'enc':>5} "
        f"{'fp32 ms':>8} {'GFLOP/s':>8} {'%matmul':>8} {'%conv':>6} {'bf16 ms':>8} {'bf16 x':>7} "
        f"{'vs full: ms':>11} {'GFLOP':>6}"
    )
    for row in rows:
        baselines = {c["preset"]: c for c in row["cases"] if c["baseline"]}
        for c in row["cases"]:
            rate = c["gflop"] / c["fp32_ms"] * 1e3
            base = baselines[c["preset"]]
            versus = (
                f"{c['fp32_ms'] / base['fp32_ms']:10.2f}x {c['gflop'] / base['gflop']:5.2f}x"
                if not c["baseline"]
                else ""
            )
            print(
                f"{row['threads']:>7} {c['preset']:<10} {c['encoder']:<13} {c['batch']:>5} {c['size']:>8} "
                f"{c['gflop']:7.2f} {c['encoder_share']:5.0%} {c['fp32_ms']:8.1f} {rate:8.1f} "
                f"{rate / row['matmul_gflops']:8.0%} {rate / row['conv_gflops']:6.0%} "
                f"{c['bf16_ms']:8.1f} {c['fp32_ms'] / c['bf16_ms']:6.2f}x {versus}"
            )
        print(
            f"{'':>7} reference at {row['threads']} threads: float32 matmul 1024^3 "
            f"{row['matmul_gflops']:.1f} GFLOP/s, 3x3 conv 128ch 8x28 forward+backward {row['conv_gflops']:.1f} GFLOP/s"
        )


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--worker":
        print(json.dumps(worker(int(sys.argv[2]))))
    else:
        main()
