"""sfmdepth torch core vs warpcore, side by side on CPU (prints ms and ratios; asserts nothing).

1. Every warpcore op against its torch twin at B×3×128×416 (B = 8): warpcore on numpy (rayon over
   the batch), torch batched, both on this machine's CPU threads.
2. The torch objective, forward and forward+backward, at 8×3×128×416.

The full training step (data, forward, backward, optimiser, EMA) of the real Trainer is timed in
``bench_train_step.py``.

Environment: ``SFMDEPTH_BENCH_REPEATS`` (default 5) repeats per figure, median reported;
``SFMDEPTH_BENCH_THREADS`` (default 1) threads for both sides (torch intra-op threads and
rayon's pool), so the two are compared on the same CPU budget. On a shared, loaded machine more
torch threads than free cores make torch's OpenMP kernels many times slower, hence the default.
"""

from __future__ import annotations

import os

THREADS = int(os.environ.get("SFMDEPTH_BENCH_THREADS", "1"))
os.environ.setdefault("RAYON_NUM_THREADS", str(THREADS))  # before warpcore starts its pool

import numpy as np  # noqa: E402
import torch  # noqa: E402

from sfmdepth import geometry as G  # noqa: E402
from sfmdepth import losses as L  # noqa: E402

from benchtools import median_ms  # noqa: E402

torch.set_num_threads(THREADS)

REPEATS = int(os.environ.get("SFMDEPTH_BENCH_REPEATS", "5"))
B, H, W = 8, 128, 416


def inputs(b: int, h: int, w: int, seed: int = 0):
    gen = torch.Generator().manual_seed(seed)
    img = torch.rand(b, 3, h, w, generator=gen)
    img_srcs = torch.rand(b, 2, 3, h, w, generator=gen)
    depth = 1.0 + 4.0 * torch.rand(b, 1, h, w, generator=gen)
    vec = (torch.rand(b, 6, generator=gen) - 0.5) * 0.05
    tau = (torch.rand(b, 3, h, w, generator=gen) - 0.5) * 0.02
    K = torch.tensor([[0.58 * w, 0, 0.49 * w], [0, 1.92 * h, 0.46 * h], [0, 0, 1]]).expand(b, 3, 3).contiguous()
    disps = [0.5 + torch.rand(b, 1, h >> s, w >> s, generator=gen) for s in range(3)]
    taus = [(torch.rand(b, 6, h >> s, w >> s, generator=gen) - 0.5) * 0.02 for s in range(3)]
    poses = (torch.rand(b, 2, 6, generator=gen) - 0.5) * 0.05
    return img, img_srcs, depth, vec, tau, K, disps, taus, poses


def op_table() -> None:
    try:
        import warpcore as wc

        wc.forward_warp  # noqa: B018 — the bindings exist
    except (ImportError, AttributeError) as exc:
        print(f"warpcore not available ({exc}); torch figures only")
        wc = None
    img, img_srcs, depth, vec, tau, K, disps, taus, poses = inputs(B, H, W)
    T = G.pose_vec_to_mat(vec)
    n = lambda t: np.ascontiguousarray(t.numpy())  # noqa: E731
    img_n, src_n, depth_n, T_n, K_n, tau_n = n(img), n(img_srcs[:, 0]), n(depth[:, 0]), n(T), n(K), n(tau)
    small = disps[2]
    ops = [
        ("pose_vec_to_mat", lambda: G.pose_vec_to_mat(vec), lambda: wc.pose_vec_to_mat(n(vec))),
        ("points_from_depth", lambda: G.points_from_depth(depth, K), lambda: wc.points_from_depth(depth_n, K_n)),
        ("project", lambda: G.project(depth, T, K, tau), lambda: wc.project(depth_n, T_n, K_n, tau_n)),
        (
            "inverse_warp",
            lambda: G.inverse_warp(img_srcs[:, 0], depth, T, K, tau),
            lambda: wc.inverse_warp(src_n, depth_n, T_n, K_n, tau_n),
        ),
        (
            "forward_warp",
            lambda: G.forward_warp(img, depth, T, K, tau),
            lambda: wc.forward_warp(img_n, depth_n, T_n, K_n, tau_n),
        ),
        (
            "forward_warp z_T=4",
            lambda: G.forward_warp(img, depth, T, K, tau, 4.0),
            lambda: wc.forward_warp(img_n, depth_n, T_n, K_n, tau_n, 4.0),
        ),
        ("ssim", lambda: L.ssim(img, img_srcs[:, 0]), lambda: wc.ssim(img_n, src_n)),
        (
            "photometric_error",
            lambda: L.photometric_error(img, img_srcs[:, 0]),
            lambda: wc.photometric_error(img_n, src_n),
        ),
        ("smoothness", lambda: L.smoothness(img), lambda: wc.smoothness(img_n)),
        (
            "resize_bilinear ×4",
            lambda: G.resize_bilinear(small, H, W),
            lambda: wc.resize_bilinear(n(small[:, 0]), H, W),
        ),
        ("mean_normalize", lambda: G.mean_normalize(depth), lambda: wc.mean_normalize(depth_n)),
    ]
    obj_np = [n(img), n(img_srcs), [n(d[:, 0]) for d in disps], n(poses), [n(t) for t in taus], n(K)]

    def wc_objective():
        for b in range(B):
            wc.objective(
                obj_np[0][b],
                obj_np[1][b],
                [d[b] for d in obj_np[2]],
                obj_np[3][b],
                [t[b] for t in obj_np[4]],
                obj_np[5][b],
            )

    ops.append(("objective (8 samples)", lambda: L.objective(img, img_srcs, disps, poses, taus, K), wc_objective))
    print(
        f"CPU, {torch.get_num_threads()} torch thread(s), RAYON_NUM_THREADS={os.environ['RAYON_NUM_THREADS']}; inputs {B}×3×{H}×{W}; median of {REPEATS}"
    )
    print(f"{'op':<24}{'warpcore ms':>13}{'torch ms':>11}{'torch/warpcore':>16}")
    with torch.no_grad():
        for name, torch_fn, wc_fn in ops:
            t_ms = median_ms(torch_fn, REPEATS)
            w_ms = median_ms(wc_fn, REPEATS) if wc is not None else float("nan")
            print(f"{name:<24}{w_ms:>13.2f}{t_ms:>11.2f}{t_ms / w_ms:>16.2f}")


def objective_timing() -> None:
    img, img_srcs, _, _, _, K, disps, taus, poses = inputs(B, H, W, seed=1)
    leaves = [d.clone().requires_grad_(True) for d in disps] + [t.clone().requires_grad_(True) for t in taus]
    p = poses.clone().requires_grad_(True)

    def fwd():
        with torch.no_grad():
            L.objective(img, img_srcs, leaves[:3], p, leaves[3:], K)

    def fwd_bwd():
        L.objective(img, img_srcs, leaves[:3], p, leaves[3:], K)["total"].backward()

    f_ms, fb_ms = median_ms(fwd, REPEATS), median_ms(fwd_bwd, REPEATS)
    print(
        f"\ntorch objective at {B}×3×{H}×{W}: forward {f_ms:.1f} ms, forward+backward {fb_ms:.1f} ms "
        f"(backward/forward {fb_ms / f_ms - 1:.2f})"
    )


if __name__ == "__main__":
    op_table()
    objective_timing()
