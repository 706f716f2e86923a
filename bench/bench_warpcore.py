"""warpcore vs the same ops written with torch CPU primitives, side by side (`make bench`).

Batch 8×3×128×416 (the paper's training size). For each op: ms of warpcore and of the torch
formulation in this script (conv2d SSIM, grid_sample inverse warp, scatter_add splat) with 1 and
with 2 torch threads, the ratio against the faster torch run, the bytes the op must move at least
(inputs read once + outputs written once) and the bandwidth that implies, next to this machine's
memory-copy bandwidth (numpy copy of a 256 MiB array). Prints figures only; asserts nothing.

The machine is shared, so each figure is the *minimum* over repeats (the least disturbed run),
the runs of one op are interleaved (warpcore, torch×2, torch×1, warpcore, …) so load affects
them alike, and the load average is printed with the table.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np
import torch
import torch.nn.functional as F

import warpcore as wc

from benchtools import min_ms

B, C, H, W = 8, 3, 128, 416
REPEATS = int(os.environ.get("BENCH_REPEATS", "7"))


def interleaved_ms(fn_wc, fn_torch, repeats: int = REPEATS) -> tuple[float, float, float]:
    """(warpcore, torch with 2 threads, torch with 1 thread): minimum ms, runs interleaved."""
    threads = torch.get_num_threads()
    best = [math.inf, math.inf, math.inf]
    fn_wc(), fn_torch()  # warm-up
    for _ in range(repeats):
        for k, (fn, n_threads) in enumerate([(fn_wc, threads), (fn_torch, 2), (fn_torch, 1)]):
            torch.set_num_threads(n_threads)
            t0 = time.perf_counter()
            fn()
            best[k] = min(best[k], (time.perf_counter() - t0) * 1e3)
    torch.set_num_threads(threads)
    return best[0], best[1], best[2]


def copy_bandwidth_gbs() -> float:
    src = np.ones(64 * 1024 * 1024, np.float32)  # 256 MiB
    dst = np.empty_like(src)
    ms = min_ms(lambda: np.copyto(dst, src), repeats=5)
    return 2 * src.nbytes / (ms * 1e-3) / 1e9  # read + write


# ---- torch formulations (written here, independent of sfmdepth) ----

_g = torch.exp(-torch.tensor([1.0, 0.0, 1.0]) / (2 * 1.5**2))
WINDOW = (torch.outer(_g, _g) / torch.outer(_g, _g).sum()).expand(C, 1, 3, 3).contiguous()


def torch_ssim(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    pad = lambda t: F.pad(t, (1, 1, 1, 1), mode="reflect")  # noqa: E731
    conv = lambda t: F.conv2d(pad(t), WINDOW, groups=C)  # noqa: E731
    mx, my = conv(x), conv(y)
    sx, sy, sxy = conv(x * x) - mx * mx, conv(y * y) - my * my, conv(x * y) - mx * my
    c1, c2 = 0.01**2, 0.03**2
    return (2 * mx * my + c1) * (2 * sxy + c2) / ((mx * mx + my * my + c1) * (sx + sy + c2))


def torch_project(depth: torch.Tensor, T: torch.Tensor, K: torch.Tensor):
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32), indexing="ij")
    pix = torch.stack([u, v, torch.ones_like(u)]).reshape(1, 3, -1)
    X = torch.linalg.inv(K) @ pix * depth.reshape(B, 1, -1)
    Xs = T[:, :3, :3] @ X + T[:, :3, 3:]
    abz = K @ Xs
    z = abz[:, 2]
    return abz[:, 0] / z, abz[:, 1] / z, z


def torch_inverse_warp(img, depth, T, K):
    u, v, z = torch_project(depth, T, K)
    grid = torch.stack([2 * u / (W - 1) - 1, 2 * v / (H - 1) - 1], dim=-1).reshape(B, H, W, 2)
    warped = F.grid_sample(img, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    valid = (z > 1e-3) & (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
    return warped, valid.reshape(B, 1, H, W)


def torch_splat(img, depth, T, K):
    u, v, z = torch_project(depth, T, K)
    x0, y0 = torch.floor(u), torch.floor(v)
    num = torch.zeros(B, C, H * W)
    den = torch.zeros(B, 1, H * W)
    colour = img.reshape(B, C, -1)
    for dy in (0, 1):
        for dx in (0, 1):
            x, y = x0 + dx, y0 + dy
            ok = (z > 1e-3) & (x >= 0) & (x <= W - 1) & (y >= 0) & (y <= H - 1)
            wgt = torch.exp(-((x - u) ** 2 + (y - v) ** 2) / 2) * ok
            idx = (y.clamp(0, H - 1) * W + x.clamp(0, W - 1)).long().unsqueeze(1)
            den.scatter_add_(2, idx, wgt.unsqueeze(1))
            num.scatter_add_(2, idx.expand(B, C, -1), colour * wgt.unsqueeze(1))
    splat = torch.where(den > 0, num / den.clamp_min(1e-30), torch.zeros_like(num))
    return splat.reshape(B, C, H, W), den.reshape(B, 1, H, W)


#: Per op: floating-point operations per pixel of B×H×W (all channels; counted from the formulas
#: in docs/design.md, not measured) and why the op sits where it does against memory bandwidth.
#: Issue 22 asked for ≥ 25 % of memory-copy bandwidth "where the arithmetic allows": these ops
#: are not streaming copies, so the table prints the arithmetic rate next to the bandwidth.
OP_NOTES = {
    "ssim": (225, "5 moments × 2 separable passes × 3 taps + the SSIM ratio, per channel: arithmetic, not bytes"),
    "inverse_warp": (70, "projection (~30) + bilinear gather (4 taps × 3 channels); data-dependent reads"),
    "  vs grid_sample alone": (40, "the gather alone, given the grid (what grid_sample does)"),
    "forward_warp (splat)": (150, "projection + 4 Gaussian taps (exp) + 16 scattered read-modify-writes"),
    "photometric_error": (240, "SSIM + L1 + the channel mean"),
    "smoothness": (20, "six differences, abs and sums: the one op that should stream at bandwidth"),
    "resize_bilinear ×4": (10, "per output pixel: 4 reads, 3 lerps; output-bound"),
}


def main() -> None:
    rng = np.random.default_rng(0)
    img = rng.uniform(0, 1, (B, C, H, W)).astype(np.float32)
    img2 = np.clip(img + rng.normal(0, 0.05, img.shape), 0, 1).astype(np.float32)
    depth = rng.uniform(2, 30, (B, H, W)).astype(np.float32)
    K = np.array([[241.67, 0, 204.17], [0, 246.28, 59.0], [0, 0, 1]], np.float32)
    T = wc.pose_vec_to_mat((rng.uniform(-1, 1, (B, 6)) * [0.3, 0.1, 0.5, 0.01, 0.01, 0.01]).astype(np.float32))
    Kb = np.ascontiguousarray(np.broadcast_to(K, (B, 3, 3)))
    t_img, t_img2, t_depth = torch.from_numpy(img), torch.from_numpy(img2), torch.from_numpy(depth)
    t_T, t_K = torch.from_numpy(T), torch.from_numpy(Kb)

    mb = lambda *arrays: sum(a.nbytes for a in arrays)  # noqa: E731
    image_bytes, map_bytes = img.nbytes, depth.nbytes
    rows = []

    def row(name, fn_wc, fn_torch, nbytes, torch_name):
        rows.append((name, *interleaved_ms(fn_wc, fn_torch), nbytes, torch_name))

    row(
        "ssim",
        lambda: wc.ssim(img, img2),
        lambda: torch_ssim(t_img, t_img2),
        3 * image_bytes,
        "conv2d (reflect pad, groups=3)",
    )
    grid = torch.from_numpy(rng.uniform(-1, 1, (B, H, W, 2)).astype(np.float32))
    row(
        "inverse_warp",
        lambda: wc.inverse_warp(img, depth, T, K),
        lambda: torch_inverse_warp(t_img, t_depth, t_T, t_K),
        2 * image_bytes + map_bytes + map_bytes // 4,
        "project + grid_sample",
    )
    row(
        "  vs grid_sample alone",
        lambda: wc.inverse_warp(img, depth, T, K),
        lambda: F.grid_sample(t_img, grid, mode="bilinear", padding_mode="zeros", align_corners=True),
        2 * image_bytes + map_bytes + map_bytes // 4,
        "grid_sample only (given the grid)",
    )
    row(
        "forward_warp (splat)",
        lambda: wc.forward_warp(img, depth, T, K),
        lambda: torch_splat(t_img, t_depth, t_T, t_K),
        2 * image_bytes + 2 * map_bytes,
        "project + 4× scatter_add_",
    )
    row(
        "photometric_error",
        lambda: wc.photometric_error(img, img2),
        lambda: (0.85 * ((1 - torch_ssim(t_img, t_img2)) / 2).clamp(0, 1) + 0.15 * (t_img - t_img2).abs()).mean(1),
        2 * image_bytes + map_bytes,
        "conv2d SSIM + L1",
    )
    disp = rng.uniform(0.1, 2, (B, 1, H, W)).astype(np.float32)
    t_disp = torch.from_numpy(disp)

    def torch_smooth(f):
        dx, dy = f[..., :, 1:] - f[..., :, :-1], f[..., 1:, :] - f[..., :-1, :]
        second = [
            dx[..., :, 1:] - dx[..., :, :-1],
            dx[..., 1:, :] - dx[..., :-1, :],
            dy[..., :, 1:] - dy[..., :, :-1],
            dy[..., 1:, :] - dy[..., :-1, :],
        ]
        m = lambda t: t.abs().mean(dim=(1, 2, 3))  # noqa: E731
        return 0.25 * (m(dx) + m(dy)) + 0.75 * sum(m(t) for t in second)

    row("smoothness", lambda: wc.smoothness(disp), lambda: torch_smooth(t_disp), mb(disp), "slicing differences")
    small = rng.uniform(0.1, 2, (B, 1, H // 4, W // 4)).astype(np.float32)
    t_small = torch.from_numpy(small)
    row(
        "resize_bilinear ×4",
        lambda: wc.resize_bilinear(small, H, W),
        lambda: F.interpolate(t_small, size=(H, W), mode="bilinear", align_corners=False),
        mb(small) + map_bytes,
        "F.interpolate",
    )

    bw = copy_bandwidth_gbs()
    print(
        f"batch {B}×{C}×{H}×{W}, float32; rayon threads = os cores ({os.cpu_count()}), "
        f"torch threads = {torch.get_num_threads()}, torch {torch.__version__}"
    )
    print(f"memory-copy bandwidth (numpy copyto, 256 MiB, read+write): {bw:.1f} GB/s")
    print(f"load average (1, 5, 15 min): {os.getloadavg()}")
    print(
        f"{'op':24s} {'warpcore ms':>11s} {'torch×2 ms':>10s} {'torch×1 ms':>10s} {'best/wc':>8s} "
        f"{'MB moved':>8s} {'wc GB/s':>7s} {'% copy':>6s} {'flop/px':>7s} {'GFLOP/s':>7s}  torch version of the op"
    )
    for name, ms_wc, ms_t2, ms_t1, nbytes, torch_name in rows:
        ratio = min(ms_t2, ms_t1) / ms_wc
        gbs = nbytes / (ms_wc * 1e-3) / 1e9
        flops = OP_NOTES[name][0]
        gflops = flops * B * H * W / (ms_wc * 1e-3) / 1e9
        print(
            f"{name:24s} {ms_wc:11.2f} {ms_t2:10.2f} {ms_t1:10.2f} {ratio:8.2f} {nbytes / 1e6:8.2f} "
            f"{gbs:7.2f} {100 * gbs / bw:5.1f}% {flops:7d} {gflops:7.2f}  {torch_name}"
        )
    print("\nwhy each op sits where it does (flop/px counted from the formulas, not measured):")
    for name, (flops, why) in OP_NOTES.items():
        print(f"  {name.strip():22s} {why}")
    # The per-sample objective (no torch twin here: that comparison lives in tests/parity).
    sample = dict(
        img_tgt=img[0],
        img_srcs=np.stack([img2[0], img2[1]]),
        disps=[np.ascontiguousarray(disp[0, 0, :: 2**s, :: 2**s]) for s in range(3)],
        poses=(rng.uniform(-1, 1, (2, 6)) * 0.05).astype(np.float32),
        taus=[rng.uniform(-0.05, 0.05, (6, H >> s, W >> s)).astype(np.float32) for s in range(3)],
        K=K,
    )
    ms_obj = min_ms(lambda: wc.objective(**sample), repeats=3)
    print(f"objective (one sample, 3 scales × 2 sources, forward on): {ms_obj:.1f} ms")


if __name__ == "__main__":
    main()
