"""The demo end to end at a toy size (slow: renders, trains, predicts and evaluates)."""

from __future__ import annotations

import json

import pytest

from sfmdepth import demo


@pytest.mark.slow
def test_demo_small(tmp_path, capsys):
    # 2 drives x 12 frames (the last drive is the test drive: frames 5 and 10 are test lines),
    # 4 steps. The table must list all four rows with kitti-eval's metrics; the JSON reports are
    # kitti-eval's own output, so the printed AbsRel must equal the one in the file.
    pytest.importorskip("warpcore.kitti", reason="kitti-eval Python module not built")
    rc = demo.main(["--out", str(tmp_path / "d"), "--steps", "4", "--drives", "2", "--frames", "12", "--threads", "1"])
    out = capsys.readouterr().out
    for row in ("trained (EMA)", "untrained", "constant depth", "true depth (ceiling)"):
        assert row in out
    trained = json.loads((tmp_path / "d" / "metrics_pred_trained.json").read_text())
    assert trained["n_frames"] == 2
    assert f"{trained['abs_rel']:.4f}" in out
    true = json.loads((tmp_path / "d" / "metrics_pred_true.json").read_text())
    # The true depth scores near-perfectly (LiDAR sampling and the protocol's resize keep it off 0).
    assert true["abs_rel"] < 0.05
    assert rc in (0, 1)
