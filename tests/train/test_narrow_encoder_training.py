"""The narrow encoder ``resnet18-w0.5`` through the Trainer (issue 31): a tiny run trains, its
checkpoint rebuilds (and exports) the narrow net, and its weights cannot start a full-width run.

The networks themselves are tested in tests/models/test_narrow_encoder.py.
"""

from __future__ import annotations

import math

import pytest
import torch

from sfmdepth import export, predict, synthetic_start, train
from sfmdepth.checkpoint import CheckpointError
from tinydata import TinyDataset, tiny_config

NARROW = "resnet18-w0.5"


@pytest.fixture(scope="module")
def narrow_run(tmp_path_factory):
    """Two steps of cpu-tiny with the narrow encoder: the trainer, each step's losses, and the
    encoder's weights before training."""
    torch.set_num_threads(1)
    run_dir = tmp_path_factory.mktemp("narrow") / "run"
    trainer = train.Trainer(tiny_config(steps=2, encoder=NARROW), run_dir, dataset=TinyDataset(4), progress=False)
    before = {k: v.detach().clone() for k, v in trainer.depth_net.encoder.state_dict().items()}
    losses, step = [], trainer.train_step

    def recorded(batch):
        out = step(batch)
        losses.append(out)
        return out

    trainer.train_step = recorded
    assert trainer.train() == 0
    return trainer, losses, before


def test_a_tiny_run_with_the_narrow_encoder_trains(narrow_run):
    trainer, losses, before = narrow_run
    assert trainer.step == 2 and trainer.depth_net.encoder.channels == (32, 32, 64, 128, 256)
    assert len(losses) == 2 and all(math.isfinite(float(step["total"])) for step in losses)
    # The optimiser moved the narrow encoder's weights (every conv, first to last).
    after = trainer.depth_net.encoder.state_dict()
    for key in ("conv1.weight", "layer1.0.downsample.0.weight", "layer4.1.conv2.weight"):
        assert not torch.equal(before[key], after[key]), key


def test_its_checkpoint_rebuilds_the_narrow_net(narrow_run):
    trainer, _, _ = narrow_run
    net, cfg = predict.load_depth_model(trainer.run_dir / "checkpoints" / "last.pt")
    assert cfg.encoder == NARROW and net.encoder.conv1.out_channels == 32
    with torch.no_grad():
        disps = net(torch.rand(1, 3, 32, 64))
    assert [tuple(d.shape) for d in disps] == [(1, 1, 32, 64), (1, 1, 16, 32), (1, 1, 8, 16)]


def test_its_weights_cannot_start_a_full_width_run(narrow_run, tmp_path):
    trainer, _, _ = narrow_run
    full = train.Trainer(tiny_config(steps=1), tmp_path / "full", dataset=TinyDataset(4), progress=False)
    with pytest.raises(CheckpointError, match=f"its encoder is '{NARROW}', this run's is 'resnet18'"):
        full.init_from(trainer.run_dir / "checkpoints" / "last.pt")


def test_the_synthetic_start_takes_the_encoder_into_its_config_and_key():
    # synthetic_start.ARCHITECTURE carries `encoder`, so a narrow fit gets a narrow start of its own.
    narrow, wide = tiny_config(encoder=NARROW), tiny_config()
    start = synthetic_start.start_config(narrow, steps=2)
    assert start.encoder == NARROW
    world = synthetic_start.WORLD
    assert synthetic_start.start_key(start, world) != synthetic_start.start_key(
        synthetic_start.start_config(wide, steps=2), world
    )


def test_its_checkpoint_exports_with_the_encoder_in_the_metadata(narrow_run, tmp_path):
    trainer, _, _ = narrow_run
    meta = export.export_model(trainer.run_dir / "checkpoints" / "last.pt", "torchscript", tmp_path / "narrow.pt")
    assert meta["encoder"] == NARROW and export.read_metadata(tmp_path / "narrow.pt")["encoder"] == NARROW
