"""``sfmdepth poses`` (trajectory from the pose net) and ``kitti-eval pose`` (its metrics).

The metric is checked against the real OXTS trajectory of drive 0013 (itself: 0; with noise:
exactly what an independent numpy implementation computes), the chaining convention against a
fake pose net that returns the exact motions of a known trajectory, and the command line on the
tiny checkpoint and on bad inputs.
"""

from __future__ import annotations

import json
import types

import numpy as np
import pytest
import torch

import warpcore.kitti
from sfmdepth import cli, poses
from sfmdepth.data.image_io import save_png_atomic

DRIVE = "2011_09_26/2011_09_26_drive_0013_sync"


# --- an independent implementation of the two metrics (numpy, SVD Umeyama) ---------------------


def _read_kitti(path) -> np.ndarray:
    rows = np.loadtxt(path, ndmin=2).reshape(-1, 3, 4)
    out = np.tile(np.eye(4), (len(rows), 1, 1))
    out[:, :3] = rows
    return out


def _rel_positions(C: np.ndarray) -> np.ndarray:
    """Positions of C[1:] … in the frame of C[0]: R0ᵀ (t_j − t_0). The rigid inverse (transpose),
    not np.linalg.inv: rotations read from a 10-digit file are orthonormal only to ~1e-10, and the
    two inverses would differ by that much."""
    return (C[0, :3, :3].T @ (C[:, :3, 3] - C[0, :3, 3]).T).T


def _snippet_ate_numpy(gt: np.ndarray, pred: np.ndarray, n: int = 5) -> np.ndarray:
    errs = []
    for i in range(len(gt) - n + 1):
        g = _rel_positions(gt[i : i + n])
        p = _rel_positions(pred[i : i + n])
        s = np.sum(g * p) / np.sum(p * p)
        errs.append(np.sqrt(np.mean(np.sum((g - s * p) ** 2, axis=1))))
    return np.array(errs)


def _umeyama_ate_numpy(gt_xyz: np.ndarray, pred_xyz: np.ndarray) -> tuple[float, float]:
    mu_p, mu_g = pred_xyz.mean(0), gt_xyz.mean(0)
    X, Y = pred_xyz - mu_p, gt_xyz - mu_g
    U, D, Vt = np.linalg.svd(Y.T @ X / len(X))
    E = np.diag([1.0, 1.0, np.sign(np.linalg.det(U) * np.linalg.det(Vt))])
    R = U @ E @ Vt
    s = np.trace(np.diag(D) @ E) / np.mean(np.sum(X**2, axis=1))
    fit = s * (R @ pred_xyz.T).T + (mu_g - s * R @ mu_p)
    return float(np.sqrt(np.mean(np.sum((gt_xyz - fit) ** 2, axis=1)))), float(s)


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    k = axis / np.linalg.norm(axis)
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * Kx + (1 - np.cos(angle)) * Kx @ Kx


# --- the metric on real OXTS ----------------------------------------------------------------------


def test_oxts_trajectory_scores_zero_against_itself(kitti_sample, tmp_path):
    # The OXTS poses written with 10 significant digits and read back differ from the ones the
    # evaluator computes from the same OXTS files by rounding only (< 1e-8 m at ~50 m): both
    # metrics align scale and then compare a trajectory with itself.
    drive = kitti_sample / DRIVE
    traj = warpcore.kitti.poses_from_oxts(drive)
    assert traj.shape == (72, 4, 4)
    np.testing.assert_allclose(traj[0], np.eye(4), atol=1e-12)
    path = tmp_path / "oxts.txt"
    path.write_text(poses.format_kitti(traj))
    r = warpcore.kitti.evaluate_pose(path, drive, gt_format="oxts")
    assert (r["n_frames"], r["n_snippets"]) == (72, 68)
    assert r["snippet_ate_mean"] < 1e-6 and r["snippet_ate_std"] < 1e-6, r
    assert r["ate_rmse"] < 1e-6 and r["sim3_scale"] == pytest.approx(1.0, abs=1e-9), r
    # The command line gives the same (exit 0), and --calib pointing at the date folder is the default.
    assert (
        warpcore.kitti.main(
            ["pose", "--pred", str(path), "--gt", str(drive), "--gt-format", "oxts", "--calib", str(drive.parent)]
        )
        == 0
    )


def test_noisy_oxts_trajectory_scores_what_numpy_computes(kitti_sample, tmp_path):
    # Noise (fixed seed) on every pose: 0.2 m on each position coordinate, a 0.02 rad rotation
    # about a random axis, and the whole thing scaled by 0.3 (monocular scale). The expected
    # values come from the numpy implementation above on the very numbers written to the file
    # (read back), against the evaluator's own OXTS poses; they agree to rounding.
    drive = kitti_sample / DRIVE
    gt = warpcore.kitti.poses_from_oxts(drive)
    rng = np.random.default_rng(0)
    noisy = gt.copy()
    for T in noisy[1:]:
        T[:3, :3] = _rot(rng.normal(size=3), 0.02) @ T[:3, :3]
        T[:3, 3] = 0.3 * (T[:3, 3] + rng.normal(scale=0.2, size=3))
    path = tmp_path / "noisy.txt"
    path.write_text(poses.format_kitti(noisy))
    pred = _read_kitti(path)
    want = _snippet_ate_numpy(gt, pred)
    want_ate, want_scale = _umeyama_ate_numpy(gt[:, :3, 3], pred[:, :3, 3])

    r = warpcore.kitti.evaluate_pose(path, drive, gt_format="oxts")
    assert want.mean() > 0.05 and want_ate > 0.05  # the noise shows: a zero result would fail
    np.testing.assert_allclose(r["snippet_ate"], want, rtol=1e-9, atol=1e-12)
    assert r["snippet_ate_mean"] == pytest.approx(want.mean(), rel=1e-9)
    assert r["snippet_ate_std"] == pytest.approx(want.std(), rel=1e-9)  # population std, like np.std
    assert r["ate_rmse"] == pytest.approx(want_ate, rel=1e-9)
    assert r["sim3_scale"] == pytest.approx(want_scale, rel=1e-9)
    # Ground truth in KITTI pose format gives the same numbers as OXTS (up to the 10-digit
    # rounding of the written ground truth).
    gt_path = tmp_path / "gt.txt"
    gt_path.write_text(poses.format_kitti(gt))
    r2 = warpcore.kitti.evaluate_pose(path, gt_path)
    assert r2["ate_rmse"] == pytest.approx(want_ate, rel=1e-6)


def test_evaluate_pose_errors_are_named(tmp_path):
    a = tmp_path / "a.txt"
    a.write_text(poses.format_kitti(np.tile(np.eye(4), (6, 1, 1))))
    b = tmp_path / "b.txt"
    b.write_text(poses.format_kitti(np.tile(np.eye(4), (5, 1, 1))))
    with pytest.raises(warpcore.kitti.KittiEvalError, match="5 poses, the ground truth 6"):
        warpcore.kitti.evaluate_pose(b, a)
    with pytest.raises(FileNotFoundError, match="missing.txt"):
        warpcore.kitti.evaluate_pose(tmp_path / "missing.txt", a)
    with pytest.raises(ValueError, match="gt_format"):
        warpcore.kitti.evaluate_pose(a, a, gt_format="tum")
    with pytest.raises(FileNotFoundError, match="oxts"):
        warpcore.kitti.evaluate_pose(a, tmp_path, gt_format="oxts", calib=tmp_path)


# --- chaining: which transform is which ---------------------------------------------------------


def _known_trajectory(n: int) -> np.ndarray:
    """Camera-to-world poses turning about the camera's y axis (down) while driving."""
    traj = np.tile(np.eye(4), (n, 1, 1))
    for k in range(n):
        theta = 0.05 * k + 0.01 * k * k
        traj[k, :3, :3] = _rot(np.array([0.0, 1.0, 0.0]), theta)
        traj[k, :3, 3] = [0.3 * k, 0.02 * k * k, 1.5 * k]
    return traj


def test_exact_triplet_motions_chain_back_to_the_trajectory():
    # T_{a<-b} = C_a^-1 C_b maps camera-b points to camera a (X_world = C_b X_b = C_a X_a). Given
    # the exact outputs of every triplet (T_{k-1<-k}, T_{k+1<-k}), both estimates of each pair
    # are exact, their average too, and chaining C_{k+1} = C_k T_{k+1<-k}^-1 from C_0 = I
    # returns the trajectory relative to its first frame.
    C = _known_trajectory(7)
    C = np.linalg.inv(C[0]) @ C
    prev = np.stack([np.linalg.inv(C[k - 1]) @ C[k] for k in range(1, 6)])
    nxt = np.stack([np.linalg.inv(C[k + 1]) @ C[k] for k in range(1, 6)])
    traj = poses.trajectory_from_motions(poses.motions_from_triplets(prev, nxt))
    np.testing.assert_allclose(traj, C, atol=1e-12)
    # Swapping the two outputs (the other convention) would be wrong: the chain goes elsewhere.
    wrong = poses.trajectory_from_motions(poses.motions_from_triplets(nxt, prev))
    assert np.abs(wrong[-1, :3, 3] - C[-1, :3, 3]).max() > 1.0


def test_inner_pairs_average_both_estimates_and_ends_use_the_one_there_is():
    # Three triplets (N = 5). The forward output of the triplet at k is off by +d in x, the
    # backward one (inverted) exact: the inner pairs (1,2), (2,3) average to +d/2, the first pair
    # (0,1) has only the backward estimate (exact), the last (3,4) only the forward one (+d).
    C = _known_trajectory(5)
    d = 0.2
    prev = np.stack([np.linalg.inv(C[k - 1]) @ C[k] for k in range(1, 4)])
    nxt = np.stack([np.linalg.inv(C[k + 1]) @ C[k] for k in range(1, 4)])
    nxt[:, 0, 3] += d
    motions = poses.motions_from_triplets(prev, nxt)
    exact = np.stack([np.linalg.inv(C[k + 1]) @ C[k] for k in range(4)])
    np.testing.assert_allclose(motions[:, :3, :3], exact[:, :3, :3], atol=1e-12)
    np.testing.assert_allclose(motions[:, 0, 3] - exact[:, 0, 3], [0, d / 2, d / 2, d], atol=1e-12)


def test_quaternions_round_trip_every_branch():
    # Rotations by angles up to pi about axes near each coordinate axis exercise every branch of
    # Shepperd's method; the quaternion's rotation matrix must be the input.
    rng = np.random.default_rng(1)
    for axis in [np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0, 0, 1.0]), rng.normal(size=3)]:
        for angle in (0.0, 0.3, 2.0, np.pi):
            R = _rot(axis + 0.01 * rng.normal(size=3), angle)
            x, y, z, w = poses.quaternion_from_rotation(R)
            assert w >= 0 and abs(np.linalg.norm([x, y, z, w]) - 1) < 1e-12
            Rq = np.array(
                [
                    [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                    [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                    [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
                ]
            )
            np.testing.assert_allclose(Rq, R, atol=1e-12)


def _vec_between(C: np.ndarray, a: int, b: int) -> list[float]:
    """Pose vector of T_{a<-b} for poses rotating about y only: (t, 0, dtheta, 0)."""
    T = np.linalg.inv(C[a]) @ C[b]
    dtheta = np.arctan2(T[0, 2], T[0, 0])
    return [*T[:3, 3], 0.0, dtheta, 0.0]


def test_predict_trajectory_feeds_the_net_target_and_sources_in_order(tmp_path, monkeypatch):
    # Frame k is a flat grey image of value 10k; a fake pose net reads k from its target image and
    # returns the exact T_src_tgt for the sources [k-1, k+1] of a known trajectory — provided it
    # was given (target, [previous, next]) as docs/design.md says. The trajectory that comes out must
    # be the known one: any mix-up of the order, the direction or the chaining would move it.
    n = 6
    C = _known_trajectory(n)
    for k in range(n):
        save_png_atomic(tmp_path / f"f{k:02d}.png", np.full((3, 20, 30), 10 * k, np.uint8))

    def fake_net(img_tgt, img_srcs):
        out = []
        for tgt, srcs in zip(img_tgt, img_srcs):
            k = int(round(float(tgt.mean()) * 255 / 10))
            assert [int(round(float(s.mean()) * 255 / 10)) for s in srcs] == [k - 1, k + 1]
            out.append([_vec_between(C, k - 1, k), _vec_between(C, k + 1, k)])
        return torch.tensor(out, dtype=torch.float32), None

    cfg = types.SimpleNamespace(height=32, width=64)
    monkeypatch.setattr(poses, "load_pose_model", lambda *a, **k: (fake_net, cfg))
    names, traj = poses.predict_trajectory("unused.pt", source=tmp_path, batch_size=2, device="cpu")
    assert names == [f"f{k:02d}" for k in range(n)]
    np.testing.assert_allclose(traj, np.linalg.inv(C[0]) @ C, atol=1e-5)  # float32 pose vectors


# --- the command line ---------------------------------------------------------------------------


def _image_folder(folder, n: int, seed: int = 0):
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    for k in range(n):
        save_png_atomic(folder / f"{k:04d}.png", rng.integers(0, 256, (3, 40, 80), dtype=np.uint8))
    return folder


def test_cli_poses_kitti_and_tum(tiny_checkpoint, tmp_path, one_torch_thread):
    # One line per frame; the first is the identity by definition (C_0 = I); TUM lines parse as
    # 8 numbers with timestamp = index / fps and a unit quaternion.
    frames = _image_folder(tmp_path / "frames", 5)
    out = tmp_path / "traj.txt"
    assert (
        cli.main(["poses", str(frames), "--checkpoint", str(tiny_checkpoint), "--out", str(out), "--device", "cpu"])
        == 0
    )
    rows = np.loadtxt(out, ndmin=2)
    assert rows.shape == (5, 12)
    np.testing.assert_array_equal(rows[0], np.eye(4)[:3].reshape(-1))
    side = json.loads((tmp_path / "traj.txt.json").read_text())
    assert side["frames"] == [f"{k:04d}" for k in range(5)] and side["fps"] == 10.0
    assert "up to an unknown scale" in side["scale"] and side["weights"] == "ema"

    tum = tmp_path / "traj.tum"
    assert (
        cli.main(
            [
                "poses",
                str(frames),
                "--checkpoint",
                str(tiny_checkpoint),
                "--out",
                str(tum),
                "--format",
                "tum",
                "--fps",
                "5",
                "--device",
                "cpu",
            ]
        )
        == 0
    )
    text = tum.read_text()
    comments = [line for line in text.splitlines() if line.startswith("#")]
    assert any("up to an unknown scale" in c for c in comments)
    data = np.array([[float(v) for v in line.split()] for line in text.splitlines() if not line.startswith("#")])
    assert data.shape == (5, 8)
    np.testing.assert_allclose(data[:, 0], np.arange(5) / 5)
    np.testing.assert_array_equal(data[0, 1:], [0, 0, 0, 0, 0, 0, 1])
    np.testing.assert_allclose(np.linalg.norm(data[:, 4:], axis=1), 1, atol=1e-8)
    # The same poses in both files: TUM positions equal the KITTI translations.
    np.testing.assert_allclose(data[:, 1:4], rows[:, [3, 7, 11]], atol=1e-8)


def _kitti_root(root, frames):
    d = root / DRIVE / "image_02" / "data"
    d.mkdir(parents=True)
    rng = np.random.default_rng(2)
    for f in frames:
        save_png_atomic(d / f"{f:010d}.png", rng.integers(0, 256, (3, 40, 80), dtype=np.uint8))
    return root


def test_cli_poses_on_a_kitti_split(tiny_checkpoint, tmp_path, one_torch_thread):
    root = _kitti_root(tmp_path / "raw", range(3, 7))
    split = tmp_path / "split.txt"
    split.write_text("".join(f"{DRIVE} {f} l\n" for f in range(3, 7)))
    out = tmp_path / "traj.txt"
    assert (
        cli.main(
            [
                "poses",
                "--data",
                str(root),
                "--split",
                str(split),
                "--checkpoint",
                str(tiny_checkpoint),
                "--out",
                str(out),
                "--device",
                "cpu",
            ]
        )
        == 0
    )
    assert np.loadtxt(out, ndmin=2).shape == (4, 12)
    assert json.loads((tmp_path / "traj.txt.json").read_text())["frames"] == [f"{f:010d}" for f in range(3, 7)]


@pytest.mark.parametrize(
    "case, message",
    [
        ("two_frames", "at least 3"),
        ("no_checkpoint", "missing.pt"),
        ("split_gap", "does not follow frame 4"),
        ("split_two_drives", "one drive seen by one camera"),
        ("split_missing_image", "not found"),
        ("input_and_split", "not both"),
        ("bad_fps", "--fps"),
        # One camera, one size: a frame of another size would bend the trajectory if resized.
        ("mixed_sizes", "frame 0002 is 40x20, the first frame 0000 is 80x40"),
    ],
)
def test_cli_poses_bad_inputs(case, message, tiny_checkpoint, tmp_path, capsys, one_torch_thread):
    frames = _image_folder(tmp_path / "frames", 2 if case == "two_frames" else 4)
    if case == "mixed_sizes":
        save_png_atomic(frames / "0002.png", np.zeros((3, 20, 40), np.uint8))
    root = _kitti_root(tmp_path / "raw", [3, 4, 6])
    split = tmp_path / "split.txt"
    lines = {
        "split_gap": [f"{DRIVE} 3 l", f"{DRIVE} 4 l", f"{DRIVE} 6 l"],
        "split_two_drives": [f"{DRIVE} 3 l", "2011_09_26/2011_09_26_drive_0001_sync 4 l"],
        "split_missing_image": [f"{DRIVE} 4 l", f"{DRIVE} 5 l", f"{DRIVE} 6 l"],
    }.get(case, [f"{DRIVE} 3 l"])
    split.write_text("\n".join(lines) + "\n")
    ckpt = tmp_path / "missing.pt" if case == "no_checkpoint" else tiny_checkpoint
    args = ["poses", "--checkpoint", str(ckpt), "--out", str(tmp_path / "t.txt"), "--device", "cpu"]
    if case.startswith("split"):
        args += ["--data", str(root), "--split", str(split)]
    elif case == "input_and_split":
        args += [str(frames), "--data", str(root), "--split", str(split)]
    else:
        args += [str(frames)]
    if case == "bad_fps":
        args += ["--fps", "0"]
    assert cli.main(args) == cli.EXIT_ERROR
    err = capsys.readouterr().err
    assert err.startswith("sfmdepth poses: error:") and message in err, err
    assert not (tmp_path / "t.txt").exists()
