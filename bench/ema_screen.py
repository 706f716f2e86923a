"""How the exported weights are averaged, at the demo's budget: several EMAs of one training.

The EMA of the weights never feeds back into training, so one run can keep several side by side
and each is scored on the same trajectory (a paired screen: no seed noise between the variants).
The trainer's EMA is ``d = min(ema_decay, (1 + n) / (10 + n))`` (TensorFlow's warm-up); the screen
adds ``d = min(ema_decay, (1 + n) / (c + n))`` for each ``--c`` (``1 − d = (c − 1) / (c + n)``: an
average over roughly the last ``n / (c − 1)`` steps, ``c = 2`` the plain mean of every step), and
the live weights (``raw``). Each run is a ``sfmdepth study`` of ``cpu-synth`` on the demo's world
(one chunk: ``--eval-every`` = ``--steps``, so the extra EMAs are never interrupted by a resume),
its final checkpoint scored once per weight set by the study's own scoring::

    python bench/ema_screen.py --out /tmp/ema --steps 375 --seeds 0 1 2 --threads 2 --json rows.json

``c = 10`` is the trainer's own EMA and must score exactly as the checkpoint's ``ema_depth``
(printed side by side: a check of the screen itself).
"""

from __future__ import annotations

import argparse
import copy
import json
import statistics
import sys
import tempfile
from pathlib import Path

import torch

METRICS = ("abs_rel", "a1", "rmse", "moving/abs_rel", "static/abs_rel")


def patch_trainer(cs: list[int]) -> None:
    """Keep an EMA of the depth net per ``c`` beside the trainer's, saved in its checkpoints."""
    from sfmdepth import train
    from sfmdepth.train_state import TrainerState

    update = train.Trainer.update_ema
    state_dict = TrainerState.state_dict

    @torch.no_grad()
    def update_ema(self) -> None:
        if not hasattr(self, "_screen_emas"):  # before the first update: the initial weights
            self._screen_emas = {c: copy.deepcopy(self.ema_depth) for c in cs}
        update(self)
        live = train._unwrap(self.depth_net)
        for c, ema in self._screen_emas.items():
            d = min(self.cfg.ema_decay, (1.0 + self.step) / (c + self.step))
            params = list(ema.parameters())
            torch._foreach_mul_(params, d)
            torch._foreach_add_(params, [p.detach() for p in live.parameters()], alpha=1.0 - d)
            torch._foreach_copy_(list(ema.buffers()), list(live.buffers()))

    def with_emas(self) -> dict:
        doc = state_dict(self)
        for c, ema in getattr(self, "_screen_emas", {}).items():
            doc[f"ema_depth_c{c}"] = ema.state_dict()
        return doc

    train.Trainer.update_ema = update_ema
    TrainerState.state_dict = with_emas


def score_run(out: Path, seed: int) -> dict[str, dict[str, float]]:
    """Every weight set of the run's final checkpoint, scored as the study scores a run."""
    from sfmdepth.checkpoint import load_checkpoint_file, save_checkpoint_file
    from sfmdepth.evaluation import flat_metrics
    from sfmdepth.study.scoring import _eval_checkpoint

    run = out / "runs" / "base" / f"seed{seed}" / "checkpoints"
    ckpt = load_checkpoint_file(sorted(run.glob("step_*.pt"))[-1])
    data = out / "data"
    rows = {}
    with tempfile.TemporaryDirectory(dir=out) as tmp:
        for key in ["depth_net", *sorted(k for k in ckpt if k.startswith("ema_depth"))]:
            path = Path(tmp) / f"{key}.pt"
            save_checkpoint_file({**ckpt, "ema_depth": ckpt[key]}, path)
            flat = flat_metrics(_eval_checkpoint(path, data, data / "test_files.txt", Path(tmp)))
            rows["raw" if key == "depth_net" else key.removeprefix("ema_depth_") or "ema"] = {
                m: flat[m] for m in METRICS if m in flat
            }
            print(f"seed {seed} {key:14s} " + "  ".join(f"{m} {flat[m]:.4f}" for m in METRICS if m in flat), flush=True)
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="the study folder (one per screen)")
    ap.add_argument("--steps", type=int, default=375, help="training steps per run (this VM's demo trains 335-419)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--c", type=int, nargs="+", default=[2, 4, 10, 30], help="the warm-up constants")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", type=Path, help="write the rows here too")
    args = ap.parse_args()
    from sfmdepth.cli import main as cli_main

    patch_trainer(args.c)
    rows: dict[str, dict[str, dict[str, float]]] = {}
    for seed in args.seeds:
        rc = cli_main(["study", "--out", str(args.out), "--preset", "cpu-synth", "--steps", str(args.steps),
                       "--eval-every", str(args.steps), "--threads", str(args.threads), "--seeds", str(seed),
                       "--variants", "base:lr=0.0005", "--no-progress"])  # fmt: skip
        if rc:
            return rc
        rows[str(seed)] = score_run(args.out, seed)
    for key in rows[str(args.seeds[0])]:
        values = [rows[str(s)][key]["abs_rel"] for s in args.seeds]
        spread = f" ± {statistics.stdev(values):.4f}" if len(values) > 1 else ""
        print(
            f"{key:6s} AbsRel " + " / ".join(f"{v:.4f}" for v in values) + f" = {statistics.mean(values):.4f}{spread}"
        )
    if args.json:
        args.json.write_text(json.dumps({"steps": args.steps, "rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
