"""The study's ``supervised`` variant: the supervised ceiling (docs/recipes.md) as one row of any
study table.

A fast check of the variant's definition, and one tiny study of it end to end through the CLI
(``cpu-tiny``, 1 seed, 2 steps, on a 2-drive × 8-frame synthetic set, about 15 s on one thread).
"""

from __future__ import annotations

import json
import shutil

import pytest
import torch

from sfmdepth import cli, study
from sfmdepth.config import TrainConfig, config_from_preset

pytest.importorskip("warpcore.kitti", reason="kitti-eval Python module not built")


@pytest.fixture(autouse=True)
def _one_thread(one_torch_thread):
    yield


def test_the_supervised_variant_is_the_ceiling_option():
    # One override, the option itself, and a label saying what the row is.
    assert study.resolve_variants(["supervised", "full"]) == {"supervised": {"supervision": "depth"}, "full": {}}
    assert "ceiling" in study.VARIANT_LABELS["supervised"]
    # The study trains on the KITTI layout (its synthetic set or --data), where the option is valid.
    assert config_from_preset("cpu-tiny", dataset="kitti", **study.VARIANTS["supervised"]).supervision == "depth"


@pytest.mark.slow
def test_a_study_of_the_supervised_variant_runs_end_to_end(tmp_path):
    out = tmp_path / "s"
    argv = ["study", "--out", str(out), "--variants", "supervised", "--seeds", "0", "--steps", "2"]
    argv += ["--eval-every", "2", "--preset", "cpu-tiny", "--synth-drives", "2", "--synth-frames", "8"]
    old = torch.get_num_threads()
    try:
        assert cli.main([*argv, "--threads", "1", "--no-progress"]) == 0
    finally:
        torch.set_num_threads(old)
    run = out / "runs" / "supervised" / "seed0"
    assert TrainConfig.load_json(run / "config.json").supervision == "depth"
    doc = json.loads((out / "study.json").read_text())
    assert doc["complete"] and list(doc["variants"]) == ["supervised"]
    assert sorted(doc["variants"]["supervised"]["steps"], key=int) == ["0", "2"]
    md = (out / "study.md").read_text()
    assert f"`supervised` ({study.VARIANT_LABELS['supervised']})" in md
    shutil.rmtree(out / "runs", ignore_errors=True)  # checkpoints: do not leave them in /tmp
