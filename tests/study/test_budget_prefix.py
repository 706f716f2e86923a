"""Budgets that compare (issue 31): a study run of N steps, scored at step k, is the k-step run.

A study trains each run in chunks of ``--eval-every`` steps, resuming the same trainer between
chunks, and writes a checkpoint at each chunk's end. With a constant learning rate, nothing a step
computes depends on the run's total length or on where the chunks fall (the data order, the
augmentation draws and the EMA warm-up follow the step and epoch counters, docs/design.md
"Budgets"), so the weights at step k of a long run must equal, bit for bit, those of a run of k
steps at one thread count. The cosine schedule is the exception by design: its rate at step k
depends on the total, so there a long run at step k is a different run.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import pytest
import torch

from sfmdepth import study, train
from sfmdepth.checkpoint import load_checkpoint_file

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "train"))
from tinydata import TinyDataset, tiny_config  # noqa: E402 (the trainer tests' tiny set)

warpcore_kitti = pytest.importorskip("warpcore.kitti", reason="kitti-eval Python module not built")

# 2 drives x 12 frames: drive 1's 10 inner frames train (drive 2 is the test drive), 5 batches of 2
# an epoch, so 6 steps cross an epoch boundary (a new shuffle and new augmentation draws).
SYNTH = {"seed": 0, "num_drives": 2, "frames_per_drive": 12}


@pytest.fixture(autouse=True)
def _one_thread(one_torch_thread):
    yield


def _weights(path: Path) -> dict[str, torch.Tensor]:
    ckpt = load_checkpoint_file(path)
    return {f"{net}.{k}": v for net in ("depth_net", "pose_net", "ema_depth", "ema_pose") for k, v in ckpt[net].items()}


def _study(out: Path, steps: int, eval_every: int, **overrides) -> Path:
    study.run_study(
        out,
        ["full"],
        [0],
        steps,
        eval_every,
        preset="cpu-tiny",
        synth=dict(SYNTH),
        overrides=overrides or None,
        threads=1,
        progress=False,
        keep_checkpoints=True,
    )
    return out / "runs" / "full" / "seed0" / "checkpoints"


def test_a_long_run_at_step_k_is_the_k_step_run(tmp_path):
    # "900 @ 300" against "300 @ 75", scaled down: 12 steps in chunks of 6 against 6 in chunks of 2
    # (chunk boundaries at 2 and 4, an epoch boundary at 5).
    long_run = _study(tmp_path / "long", 12, 6)
    short_run = _study(tmp_path / "short", 6, 2)
    a, b = _weights(long_run / "step_0000006.pt"), _weights(short_run / "step_0000006.pt")
    assert a.keys() == b.keys()
    differ = [k for k in a if not torch.equal(a[k], b[k])]
    assert not differ, f"{len(differ)} tensors differ, e.g. {differ[:3]}"
    # The comparison can fail: training moved the weights (step 6 is not the untrained net).
    start = _weights(short_run / "step_0000000.pt")
    assert any(not torch.equal(start[k], b[k]) for k in b if k.startswith("depth_net."))
    # And the long run went on past step 6.
    end = _weights(long_run / "step_0000012.pt")
    assert any(not torch.equal(end[k], a[k]) for k in a if k.startswith("depth_net."))


def test_the_cosine_schedule_makes_a_long_run_another_run(tmp_path):
    # The rate of step s is lr_min + (lr - lr_min)(1 + cos(pi s / steps)) / 2: at s = 3 a 12-step
    # run trains at a higher rate than a 6-step one, so its weights at step 6 differ; a constant
    # rate gives the same weights (the test above). Trainer-level, on the tiny set of the trainer tests.
    def at_six(total: int, schedule: str) -> dict[str, torch.Tensor]:
        cfg = dataclasses.replace(tiny_config(steps=total), lr_schedule=schedule)
        trainer = train.Trainer(cfg, tmp_path / f"{schedule}{total}", dataset=TinyDataset(6), progress=False)
        assert trainer.train(steps=6) == 0
        return {k: v.clone() for k, v in trainer.depth_net.state_dict().items()}

    assert train.learning_rate(tiny_config(steps=12, lr_schedule="cosine"), 3) > train.learning_rate(
        tiny_config(steps=6, lr_schedule="cosine"), 3
    )
    for schedule, same in (("constant", True), ("cosine", False)):
        a, b = at_six(12, schedule), at_six(6, schedule)
        assert all(torch.equal(a[k], b[k]) for k in a) is same, schedule
