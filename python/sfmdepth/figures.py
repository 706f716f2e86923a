"""``sfmdepth figure``: one frame of a KITTI-layout data set seen by several checkpoints, as a PNG
for the moving-objects diagnosis (docs/recipes.md "Moving objects").

Rows: the target image with the moving-object mask outlined and its ground truth; then one row
per checkpoint: the predicted depth (as disparity), its relative error ``|s·pred − gt| / gt``
(``s`` = the median ratio over all valid pixels, as the evaluation scales), the translation
field's magnitude ``|τ|`` towards frame t+1 (blank without a field) and the photometric residual
of the t+1 warp with the model's depth, pose and field. The row's title gives the frame's AbsRel
on moving and on static pixels.

Ground truth: the generator's dense true depth (``depth_0X/data/<frame>.npy``, synthetic data)
where it exists, else the frame's LiDAR scan projected by kitti-eval (real KITTI: sparse, so
the error map shows dots; the points are drawn enlarged so that they survive the figure's
downsampling). Without moving-object masks (real KITTI, real video) nothing is outlined, every
pixel counts as static and the titles say "no masks" instead of a moving-pixel AbsRel.

The output is a PNG (``--out`` must end in ``.png``) and is never one of the inputs: an ``--out``
that is a checkpoint, the split file or lies inside ``--data`` is refused before anything is read
(``files.check_outputs``).
"""

from __future__ import annotations

import argparse
import io
import math
import sys
from pathlib import Path
from typing import Sequence

import numpy as np
from PIL import Image
import torch
import warpcore.kitti

from .checkpoint import config_of, load_checkpoint_file, load_weights
from .config import TrainConfig
from .data.kitti import KittiRawDataset, read_split
from .evaluation import mask_path
from .files import check_outputs, write_atomic
from .geometry import inverse_warp, mean_normalize, pose_vec_to_mat, resize_bilinear
from .losses import photometric_error
from .losses.objective import rigid_gate
from .models import depth_from_disps
from .train import build_nets
from .viz import rgb_from_disp

#: The evaluation's depth range (kitti-eval: 1e-3 < gt < 80 m).
MIN_DEPTH_M, MAX_DEPTH_M = 1e-3, 80.0
#: Top of the residual's colour scale (photometric error, 0.85·SSIM term + 0.15·L1).
RESIDUAL_MAX = 0.2
#: Figure geometry: 4 panels a row, 16 inches wide at 110 dpi (about 440 px a panel).
FIG_WIDTH_IN, FIG_DPI, PANELS = 16, 110, 4


def _check_request(checkpoints: Sequence[tuple[str, Path]], data_root: Path, split: Path, out: Path) -> None:
    """The refusals made before anything is read: a non-PNG name, a row label given twice, an
    output that is an input."""
    check_outputs(
        [("--out", out)],
        [*((f"--checkpoint {name}", path) for name, path in checkpoints), ("--split", split)],
        [("--data", data_root)],
    )
    if Path(out).suffix.lower() != ".png":
        raise ValueError(f"--out {out}: the figure is a PNG; give a name ending in .png")
    names = [name for name, _ in checkpoints]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"--checkpoint: the row label {twice[0]!r} is given twice; give each row its own NAME")


def _sparse_disp_image(gt: np.ndarray) -> np.ndarray:
    """The colour image of a sparse depth map (projected LiDAR): disparity coloured over its points
    only, each point grown to a square of about one displayed pixel (the max over the square, so
    near points win) so that the figure's downsampling does not average the dots away."""
    disp = np.where(gt > 0, 1.0 / np.maximum(gt, MIN_DEPTH_M), 0.0)
    k = max(1, math.ceil(gt.shape[1] / (FIG_WIDTH_IN * FIG_DPI / PANELS)))
    if k > 1:
        h, w = disp.shape
        pad = np.pad(disp, ((0, k - 1), (0, k - 1)))
        disp = np.max([pad[i : i + h, j : j + w] for i in range(k) for j in range(k)], axis=0)
    return rgb_from_disp(disp, where=disp > 0)


def _load(checkpoint: Path) -> tuple[torch.nn.Module, torch.nn.Module, TrainConfig]:
    ckpt = load_checkpoint_file(checkpoint, map_location="cpu")
    cfg = config_of(ckpt, checkpoint)
    depth_net, pose_net = build_nets(cfg)
    load_weights(depth_net, ckpt, "ema_depth", checkpoint)
    load_weights(pose_net, ckpt, "ema_pose", checkpoint)
    return depth_net.eval(), pose_net.eval(), cfg


@torch.no_grad()
def _model_maps(checkpoint: Path, data_root: Path, split: Path, index: int, size: tuple[int, int]) -> dict:
    """Depth (at ``size`` = (H, W) of the true depth), |τ| and the t+1 residual of one split line."""
    depth_net, pose_net, cfg = _load(checkpoint)
    sample = KittiRawDataset(data_root, split, cfg.height, cfg.width, augment=False)[index]
    img_tgt, img_srcs, K = sample["img_tgt"][None], sample["img_srcs"][None], sample["K"][None]
    disps = depth_net(img_tgt)
    depth = depth_from_disps(disps, *size)[0, 0].numpy()
    poses, taus = pose_net(img_tgt, img_srcs)
    tau = taus[0][:, 3:6] if cfg.translation else None
    depth0 = resize_bilinear(1.0 / mean_normalize(disps[0]), cfg.height, cfg.width)
    T_src_tgt = pose_vec_to_mat(poses[:, 1])
    if tau is not None and cfg.tau_gate:  # the field as the warp uses it (objective(tau_gate=True))
        tau = tau * rigid_gate(
            img_srcs[:, 1], img_tgt, depth0, T_src_tgt, K, photometric_error(img_srcs[:, 1], img_tgt)
        )
    warped, valid = inverse_warp(img_srcs[:, 1], depth0, T_src_tgt, K, tau, cfg.tau_form)
    residual = torch.where(valid, photometric_error(warped, img_tgt), torch.zeros_like(depth0))[0, 0].numpy()
    tau_norm = None if tau is None else tau[0].norm(dim=0).numpy()
    return {"depth": depth, "tau": tau_norm, "residual": residual, "config": cfg}


def _abs_rel(pred: np.ndarray, gt: np.ndarray, where: np.ndarray) -> float:
    return float(np.mean(np.abs(pred[where] - gt[where]) / gt[where])) if where.any() else float("nan")


def moving_objects_figure(
    checkpoints: Sequence[tuple[str, Path]], data_root: Path, split: Path, line: int, out: Path
) -> Path:
    """Write the figure (see module docstring) of split line ``line`` (0-based) to ``out`` (PNG).

    Raises:
        ValueError: a line out of range, data without ground truth for it, a row label given twice,
            an ``out`` not ending in ``.png``.
        files.OutputIsInputError: ``out`` is a checkpoint, the split or inside ``data_root``.
    """
    _check_request(checkpoints, Path(data_root), Path(split), Path(out))
    # matplotlib here, not at the top: its import costs a second and only the figure needs it.
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    entries = read_split(split)
    if not 0 <= line < len(entries):
        raise ValueError(f"--line {line}: {split} has {len(entries)} lines (0-based)")
    e = entries[line]
    cam = "02" if e.side == "l" else "03"
    gt_path = Path(data_root) / e.drive / f"depth_{cam}" / "data" / f"{e.frame:010d}.npy"
    m_path = mask_path(data_root, e.drive, e.frame, e.side)
    velo = Path(data_root) / e.drive / "velodyne_points" / "data" / f"{e.frame:010d}.bin"
    if gt_path.is_file():
        gt, gt_name = np.load(gt_path).astype(np.float64), "true depth"
    elif velo.is_file():
        gt = warpcore.kitti.gt_depth_from_velodyne(velo, Path(data_root) / e.date, int(cam)).astype(np.float64)
        gt_name = "LiDAR depth"
    else:
        raise ValueError(f"{split} line {line + 1}: no ground truth ({gt_path} or {velo})")
    has_masks = m_path.is_file()
    if has_masks:
        with Image.open(m_path) as im:
            moving = np.asarray(im).astype(np.int64) > 0
    else:
        moving = np.zeros(gt.shape, bool)
    if moving.shape != gt.shape:
        raise ValueError(
            f"{m_path}: mask of {moving.shape[1]}x{moving.shape[0]}, ground truth {gt.shape[1]}x{gt.shape[0]}"
        )
    with Image.open(e.image_path(data_root)) as im:
        rgb = np.asarray(im.convert("RGB"))
    valid = (gt > MIN_DEPTH_M) & (gt < MAX_DEPTH_M)
    maps = [(name, _model_maps(Path(ckpt), Path(data_root), split, line, gt.shape)) for name, ckpt in checkpoints]

    rows = 1 + len(maps)
    fig, axes = plt.subplots(rows, PANELS, figsize=(FIG_WIDTH_IN, 1.6 * rows + 0.4), dpi=FIG_DPI, squeeze=False)
    for ax in axes.ravel():
        ax.set_axis_off()

    def outline(ax):
        if has_masks and moving.any():
            ax.contour(moving, levels=[0.5], colors="cyan", linewidths=0.6)

    axes[0, 0].imshow(rgb)
    outline(axes[0, 0])
    outlined = "moving cars outlined" if has_masks else "no masks"
    axes[0, 0].set_title(f"{e.drive.split('/')[-1]} frame {e.frame}: {outlined}", fontsize=8)
    if gt_path.is_file():
        axes[0, 1].imshow(rgb_from_disp(np.where(gt > 0, 1.0 / np.maximum(gt, MIN_DEPTH_M), 0.0)))
    else:
        axes[0, 1].imshow(_sparse_disp_image(gt))
    axes[0, 1].set_title(f"{gt_name} (as disparity)", fontsize=8)
    for row, (name, m) in enumerate(maps, start=1):
        scale = np.median(gt[valid] / m["depth"][valid])
        pred = np.clip(scale * m["depth"], MIN_DEPTH_M, MAX_DEPTH_M)
        err = np.where(valid, np.abs(pred - gt) / np.where(valid, gt, 1.0), 0.0)
        if not has_masks:
            title = f"{name}: AbsRel {_abs_rel(pred, gt, valid):.3f} over all pixels with ground truth (no masks)"
        elif not (valid & moving).any():
            title = f"{name}: AbsRel static {_abs_rel(pred, gt, valid):.3f} (no moving pixel with ground truth)"
        else:
            ratio = np.median(pred[valid & moving] / gt[valid & moving])
            title = (
                f"{name}: AbsRel moving {_abs_rel(pred, gt, valid & moving):.3f}, "
                f"static {_abs_rel(pred, gt, valid & ~moving):.3f}, moving pred/true {ratio:.2f}"
            )
        axes[row, 0].imshow(rgb_from_disp(1.0 / pred))
        axes[row, 0].set_title(title, fontsize=8, loc="left")
        axes[row, 1].imshow(err, cmap="inferno", vmin=0, vmax=1)
        outline(axes[row, 1])
        axes[row, 1].set_title("|s·pred − gt| / gt (0 … 1)", fontsize=8)
        if m["tau"] is not None:
            axes[row, 2].imshow(m["tau"], cmap="viridis")
            gated = ", gated" if m["config"].tau_gate else ""
            axes[row, 2].set_title(f"|τ| to t+1 ({m['config'].tau_form}{gated}), max {m['tau'].max():.3g}", fontsize=8)
        axes[row, 3].imshow(m["residual"], cmap="magma", vmin=0, vmax=RESIDUAL_MAX)
        axes[row, 3].set_title(f"photometric residual of the t+1 warp (0 … {RESIDUAL_MAX})", fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return write_atomic(out, lambda f: f.write(buf.getvalue()))


def run(args: argparse.Namespace) -> int:
    """The body of ``sfmdepth figure``."""
    checkpoints = []
    for item in args.checkpoint:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            print(f"sfmdepth figure: error: --checkpoint {item!r}: expected NAME=PATH", file=sys.stderr)
            return 2
        if not Path(path).is_file():
            print(f"sfmdepth figure: error: --checkpoint {name}: {path} is not a file", file=sys.stderr)
            return 2
        checkpoints.append((name, Path(path)))
    try:
        out = moving_objects_figure(checkpoints, args.data, args.split, args.line, args.out)
    except (ValueError, OSError) as exc:
        print(f"sfmdepth figure: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {out}")
    return 0
