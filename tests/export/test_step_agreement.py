"""How far the pose net's two estimates of each step agree (``trajectory.step_agreement``), and
``poses``' warning in metres when they do not.

The expected values come from the construction: exact triplet outputs of a known trajectory give
estimates that agree exactly (ratio 1, angle 0); scaling every forward translation by ``c`` gives
the ratio ``c`` for every pair, whatever the trajectory.
"""

from __future__ import annotations

import json
import types

import numpy as np
import pytest
import torch

from sfmdepth import poses, trajectory
from sfmdepth.data.image_io import save_png_atomic


def _rot_y(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _trajectory(n: int, speed=lambda k: 1.5) -> np.ndarray:
    """A car turning slowly while it drives forward; ``speed(k)`` metres from frame k to k+1."""
    traj = np.tile(np.eye(4), (n, 1, 1))
    for k in range(1, n):
        traj[k, :3, :3] = _rot_y(0.03 * k)
        traj[k, :3, 3] = traj[k - 1, :3, 3] + traj[k - 1, :3, :3] @ np.array([0.05, 0.0, speed(k - 1)])
    return traj


def _outputs(C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The exact triplet outputs ``(T_{k-1<-k}, T_{k+1<-k})``, ``T_{a<-b} = C_a^-1 C_b``."""
    n = len(C)
    prev = np.stack([np.linalg.inv(C[k - 1]) @ C[k] for k in range(1, n - 1)])
    nxt = np.stack([np.linalg.inv(C[k + 1]) @ C[k] for k in range(1, n - 1)])
    return prev, nxt


def test_exact_estimates_agree():
    prev, nxt = _outputs(_trajectory(9))
    doc = trajectory.step_agreement(prev, nxt)
    # N = 9 frames: pairs (1,2) … (6,7) have both estimates.
    assert doc["pairs"] == 6
    assert doc["length_ratio"] == pytest.approx(1.0, abs=1e-12)
    assert doc["length_ratio_spread"] == pytest.approx(0.0, abs=1e-12)
    assert doc["angle_deg"] == pytest.approx(0.0, abs=1e-5)
    assert trajectory.agreement_warning(doc) is None


@pytest.mark.parametrize("factor", [0.9, 1.12])
def test_forward_estimates_scaled_give_that_ratio_and_a_warning(factor):
    prev, nxt = _outputs(_trajectory(9))
    nxt[:, :3, 3] *= factor
    doc = trajectory.step_agreement(prev, nxt)
    assert doc["length_ratio"] == pytest.approx(factor, rel=1e-12)
    warning = trajectory.agreement_warning(doc)
    assert f"{abs(1 - factor):.0%} {'shorter' if factor < 1 else 'longer'}" in warning
    assert "6 pairs" in warning


def test_a_small_disagreement_is_not_warned_about():
    prev, nxt = _outputs(_trajectory(9))
    nxt[:, :3, 3] *= 1.0 + 0.9 * trajectory.AGREEMENT_WARN
    assert trajectory.agreement_warning(trajectory.step_agreement(prev, nxt)) is None


def test_standing_pairs_are_left_out_and_a_standing_camera_has_no_measure():
    # Frames 3-5 stand (no motion): their pairs' ratios are noise (here: 0 / 0) and are left out;
    # the moving pairs' forward estimates are 0.8x, so the median over what is left is 0.8.
    C = _trajectory(12, speed=lambda k: 0.0 if 3 <= k <= 5 else 1.5)
    prev, nxt = _outputs(C)
    nxt[:, :3, 3] *= 0.8
    doc = trajectory.step_agreement(prev, nxt)
    assert doc["length_ratio"] == pytest.approx(0.8, rel=1e-12)
    assert doc["pairs"] == 9 - 3
    standing = _outputs(np.tile(np.eye(4), (8, 1, 1)))
    assert trajectory.step_agreement(*standing) is None
    # One triplet (3 frames): no pair has two estimates.
    assert trajectory.step_agreement(*_outputs(_trajectory(3))) is None


def test_shapes_are_checked():
    with pytest.raises(ValueError, match=r"\(N-2, 4, 4\)"):
        trajectory.step_agreement(np.zeros((3, 4, 4)), np.zeros((2, 4, 4)))


def _vec(T: np.ndarray) -> list[float]:
    """Pose vector (t, rx, ry, rz) of a rotation about y only."""
    return [*T[:3, 3], 0.0, float(np.arctan2(T[0, 2], T[0, 0])), 0.0]


def test_poses_from_a_speed_records_and_does_not_warn(tmp_path, monkeypatch, capsys):
    # Frame k is a flat grey image of value 10k; a fake pose net returns the exact outputs of a known
    # trajectory with every forward translation 0.85x. The sidecar records the ratio, up to scale and
    # with a known speed alike; neither warns: the speed's scale is fitted to the pose net's own
    # averaged steps, so their disagreement does not bias the length (poses --camera-height warns:
    # tests/export/test_metric_scale.py).
    n = 8
    C = _trajectory(n)
    frames = tmp_path / "frames"
    frames.mkdir()
    for k in range(n):
        save_png_atomic(frames / f"{k:04d}.png", np.full((3, 20, 30), 10 * k, np.uint8))

    def fake_net(img_tgt, img_srcs):
        out = []
        for tgt in img_tgt:
            k = int(round(float(tgt.mean()) * 255 / 10))
            fwd = np.linalg.inv(C[k + 1]) @ C[k]
            fwd[:3, 3] *= 0.85
            out.append([_vec(np.linalg.inv(C[k - 1]) @ C[k]), _vec(fwd)])
        return torch.tensor(out, dtype=torch.float32), None

    monkeypatch.setattr(
        poses, "load_pose_model", lambda *a, **k: (fake_net, types.SimpleNamespace(height=32, width=64))
    )
    for name, extra in (("speed", {"speed": 15.0, "fps": 10.0}), ("free", {})):
        poses.poses("unused.pt", tmp_path / f"{name}.txt", source=frames, device="cpu", **extra)
        doc = json.loads((tmp_path / f"{name}.txt.json").read_text())["step_agreement"]
        assert doc["length_ratio"] == pytest.approx(0.85, rel=1e-5)  # float32 pose vectors
        assert doc["pairs"] == n - 3 and "warning" not in doc
    assert "warning" not in capsys.readouterr().err
