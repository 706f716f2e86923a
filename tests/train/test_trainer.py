"""Trainer: exact resume, checkpoints, EMA, non-finite losses, signals, two-process DDP (gloo)."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from sfmdepth import train
from sfmdepth.config import TrainConfig
from tinydata import TinyDataset, ddp_worker, tiny_config

HERE = Path(__file__).resolve().parent


@pytest.fixture
def deterministic():
    old = torch.are_deterministic_algorithms_enabled()
    torch.use_deterministic_algorithms(True)
    yield
    torch.use_deterministic_algorithms(old)


def _state(trainer: train.Trainer) -> dict[str, torch.Tensor]:
    out = {}
    for prefix, module in (
        ("depth", trainer.depth_net),
        ("pose", trainer.pose_net),
        ("ema_depth", trainer.ema_depth),
        ("ema_pose", trainer.ema_pose),
    ):
        out.update({f"{prefix}.{k}": v.detach().clone() for k, v in module.state_dict().items()})
    for i, st in trainer.optimizer.state_dict()["state"].items():
        out.update({f"opt.{i}.{k}": torch.as_tensor(v).clone() for k, v in st.items()})
    return out


N_STEPS, M_STEPS = 2, 2


@pytest.fixture(scope="module")
def straight_run(tmp_path_factory):
    """N + M steps in one go, under deterministic algorithms."""
    old = torch.are_deterministic_algorithms_enabled()
    torch.use_deterministic_algorithms(True)
    torch.set_num_threads(1)
    try:
        trainer = train.Trainer(
            tiny_config(steps=N_STEPS + M_STEPS),
            tmp_path_factory.mktemp("straight"),
            dataset=TinyDataset(6),
            progress=False,
        )
        assert trainer.train() == 0
        return _state(trainer)
    finally:
        torch.use_deterministic_algorithms(old)


def _resumed(run_dir: Path, restart_epoch: bool = False) -> tuple[dict, dict]:
    cfg = tiny_config(steps=N_STEPS + M_STEPS)
    first = train.Trainer(cfg, run_dir, dataset=TinyDataset(6), progress=False)
    assert first.train(steps=N_STEPS) == 0
    after_n = _state(first)
    # Scramble the global RNGs: a resume that forgot to restore them would diverge.
    torch.manual_seed(999)
    second = train.Trainer(cfg, run_dir, dataset=TinyDataset(6), progress=False)
    second.resume()
    assert (second.step, second.epoch, second.batch_in_epoch) == (N_STEPS, 0, N_STEPS)
    if restart_epoch:
        second.batch_in_epoch = 0
    assert second.train() == 0
    return after_n, _state(second)


def test_resume_continues_exactly(tmp_path, deterministic, straight_run):
    # 6 samples, batch 2 -> 3 batches per epoch: N = 2 stops mid-epoch, M = 2 crosses the epoch
    # boundary (new shuffle, new augmentation draws). Straight N + M must give bit-identical weights,
    # EMA and NAdam moments, because everything a step depends on is restored (train.py docstring).
    after_n, resumed = _resumed(tmp_path)
    assert straight_run.keys() == resumed.keys()
    for k in straight_run:
        assert torch.equal(straight_run[k], resumed[k]), f"{k} differs after resume"
    # The comparison can fail: training did move the weights between step N and N + M.
    assert any(not torch.equal(after_n[k], straight_run[k]) for k in straight_run if k.startswith("depth."))


def test_resume_from_wrong_position_differs(tmp_path, deterministic, straight_run):
    # Control for the test above: the same resume, but restarting the epoch from its first batch,
    # must NOT reproduce the straight run, so the stored data position really matters.
    _, resumed = _resumed(tmp_path, restart_epoch=True)
    assert any(not torch.equal(straight_run[k], resumed[k]) for k in straight_run)


def test_checkpoint_contents_and_atomic_write(tmp_path):
    cfg = tiny_config(steps=2, checkpoint_every=1)
    trainer = train.Trainer(cfg, tmp_path / "run", dataset=TinyDataset(4), progress=False)
    trainer.train()
    ckdir = tmp_path / "run" / "checkpoints"
    names = sorted(p.name for p in ckdir.iterdir())
    # Numbered checkpoints every step (checkpoint_every=1) plus last.pt; no temp file left behind.
    assert names == ["last.pt", "step_0000001.pt", "step_0000002.pt"]
    ckpt = train.load_checkpoint_file(ckdir / "last.pt")  # weights_only=True: plain tensors and values
    for key in (
        "depth_net",
        "pose_net",
        "ema_depth",
        "ema_pose",
        "optimizer",
        "step",
        "epoch",
        "batch_in_epoch",
        "rng",
        "config",
    ):
        assert key in ckpt
    assert ckpt["step"] == 2 and ckpt["batch_in_epoch"] == 0 and ckpt["epoch"] == 1  # 4 samples / batch 2
    assert TrainConfig.from_dict(ckpt["config"]) == cfg
    assert json.loads((tmp_path / "run" / "config.json").read_text()) == cfg.to_dict()


def test_foreign_checkpoint_is_rejected(tmp_path):
    bad = tmp_path / "x.pt"
    torch.save({"hello": 1}, bad)
    with pytest.raises(ValueError, match="not an sfmdepth checkpoint"):
        train.load_checkpoint_file(bad)
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        train.load_checkpoint_file(tmp_path / "missing.pt")


def test_ema_follows_the_tf_formula(tmp_path):
    # After one step, ema = d·w0 + (1 − d)·w1 with d = min(0.9997, (1 + 1) / (10 + 1)) = 2/11,
    # computed here from the weights before and after the step (independent of update_ema).
    cfg = tiny_config(steps=1)
    trainer = train.Trainer(cfg, tmp_path / "run", dataset=TinyDataset(4), progress=False)
    w0 = {k: v.clone() for k, v in trainer.depth_net.named_parameters()}
    trainer.train()
    d = 2.0 / 11.0
    ema = dict(trainer.ema_depth.named_parameters())
    for k, w1 in trainer.depth_net.named_parameters():
        torch.testing.assert_close(ema[k], d * w0[k] + (1 - d) * w1.detach(), rtol=1e-6, atol=1e-7)
    assert any(not torch.equal(w0[k], w1) for k, w1 in trainer.depth_net.named_parameters())


def test_non_finite_loss_names_step_and_term(tmp_path, monkeypatch):
    # The objective returns NaN for one per-scale term at the third call: the run must stop at
    # step 3 and name exactly that term. (Patched where the trainer looks it up: train.objective.)
    real = train.objective
    calls = {"n": 0}

    def poisoned(*args, **kwargs):
        out = real(*args, **kwargs)
        calls["n"] += 1
        if calls["n"] == 3:
            out["smooth_disp/2"] = out["smooth_disp/2"] * float("nan")
        return out

    monkeypatch.setattr(train, "objective", poisoned)
    trainer = train.Trainer(tiny_config(steps=5), tmp_path / "run", dataset=TinyDataset(6), progress=False)
    with pytest.raises(train.NonFiniteLossError, match=r"step 3: term 'smooth_disp/2' = nan"):
        trainer.train()
    assert trainer.step == 2  # the poisoned step was not applied


def test_nan_images_stop_at_step_one(tmp_path):
    # Real non-finite data (no patching): with batch 1 and sample 0 all NaN, whichever step first
    # draws sample 0 must stop; the shuffle of epoch 0 decides which, so accept step 1 or 2.
    trainer = train.Trainer(
        tiny_config(steps=3, batch_size=1),
        tmp_path / "run",
        dataset=TinyDataset(2, augment=False, nan_index=0),
        progress=False,
    )
    with pytest.raises(train.NonFiniteLossError, match=r"step [12]: term '[a-z_]+/\d' = nan"):
        trainer.train()


SIGNAL_SCRIPT = r"""
import sys
sys.path.insert(0, {here!r})
import torch
from sfmdepth import train
from tinydata import TinyDataset, tiny_config
torch.set_num_threads(1)
cfg = tiny_config(steps=100000, log_every=1000)
trainer = train.Trainer(cfg, {run!r}, dataset=TinyDataset(4), progress=False)
orig = trainer.train_step
def step(batch):
    out = orig(batch)
    if trainer.step == 2:
        print("STEP2", flush=True)
    return out
trainer.train_step = step
sys.exit(trainer.train())
"""


@pytest.mark.parametrize("sig", [signal.SIGTERM, pytest.param(signal.SIGINT, marks=pytest.mark.slow)])
def test_signal_writes_last_checkpoint(tmp_path, sig):
    run = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-c", SIGNAL_SCRIPT.format(here=str(HERE), run=str(run))],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout.readline().strip() == "STEP2"
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    # 128 + signal number, the shell convention, and a last.pt at the step where it stopped.
    assert proc.returncode == 128 + int(sig), err
    assert f"{signal.Signals(sig).name} received at step" in err
    ckpt = train.load_checkpoint_file(run / "checkpoints" / "last.pt")
    assert 2 <= ckpt["step"] < 100000


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_process_ddp_replicas_agree(tmp_path):
    # Two gloo processes, batch 1 each, 3 steps. The DistributedSampler gives them disjoint samples,
    # so independent training would diverge; identical weights afterwards show that DDP averaged the
    # gradients (and broadcast the initial weights).
    steps = 3
    torch.multiprocessing.spawn(ddp_worker, args=(2, _free_port(), str(tmp_path), steps), nprocs=2, join=True)
    r0, r1 = (torch.load(tmp_path / f"rank{r}.pt", weights_only=True) for r in (0, 1))
    assert r0["step"] == r1["step"] == steps
    assert not set(r0["indices"]) & set(r1["indices"])
    assert sorted(r0["indices"] + r1["indices"]) == list(range(8))
    # Parameters (and their EMA) agree. BatchNorm running statistics are per-replica on CPU (no
    # SyncBatchNorm there; on CUDA the trainer converts to SyncBatchNorm); rank 0's are saved.
    for part in ("depth", "pose", "ema_depth"):
        for k in r0[part]:
            torch.testing.assert_close(r0[part][k], r1[part][k], rtol=0, atol=1e-6, msg=f"{part}.{k}")
        assert len(r0[part]) > 10
    # Only rank 0 writes the run folder.
    assert (tmp_path / "run" / "checkpoints" / "last.pt").is_file()


def test_refuses_to_overwrite_a_run(tmp_path):
    cfg = tiny_config(steps=1)
    assert train.run(cfg, tmp_path / "run", dataset=TinyDataset(4), progress=False) == 0
    with pytest.raises(ValueError, match="pass --resume"):
        train.run(cfg, tmp_path / "run", dataset=TinyDataset(4), progress=False)


def test_tensorboard_logs_terms_and_images(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    cfg = tiny_config(steps=2, image_every=2)
    train.Trainer(cfg, tmp_path / "run", dataset=TinyDataset(4), progress=False).train()
    acc = EventAccumulator(str(tmp_path / "run" / "tb"))
    acc.Reload()
    scalars = set(acc.Tags()["scalars"])
    for term in ("total", "inverse", "forward", "smooth_disp", "smooth_tau", "sparse_tau", "inverse/0"):
        assert f"loss/{term}" in scalars
    images = set(acc.Tags()["images"])
    assert {"disp/0", "img/inverse_warped_prev", "img/forward_splatted_tgt_into_prev"} <= images


def test_without_torchrun_is_single_process(monkeypatch):
    # No WORLD_SIZE in the environment (no torchrun): rank 0 of 1, no process group.
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    assert train.setup_distributed("cpu") == train.DistInfo()
