"""Type stub of the native extension ``warpcore._native`` (crates/warpcore-py).

Arrays are float32, C-contiguous, with optional leading batch dims ``…``.
"""

from typing import Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt

_F32 = npt.NDArray[np.float32]

__all__ = [
    "pose_vec_to_mat",
    "points_from_depth",
    "project",
    "inverse_warp",
    "forward_warp",
    "ssim",
    "photometric_error",
    "smoothness",
    "group_smoothness",
    "sqrt_sparsity",
    "resize_bilinear",
    "mean_normalize",
    "objective",
    "scale_invariant_log_loss",
    "supervised_objective",
    "_set_serial",
    "_is_serial",
    "Z_MIN",
    "GT_MIN_DEPTH",
    "GT_MAX_DEPTH",
    "kitti",
    "ShapeError",
    "InvalidValueError",
]

Z_MIN: float
GT_MIN_DEPTH: float
GT_MAX_DEPTH: float

class ShapeError(ValueError): ...
class InvalidValueError(ValueError): ...

def pose_vec_to_mat(vec: _F32) -> _F32:
    """``(…, 6)`` pose vectors ``(tx, ty, tz, rx, ry, rz)`` → ``(…, 4, 4)``, ``R = Rx·Ry·Rz``."""

def points_from_depth(depth: _F32, K: _F32) -> _F32:
    """``(…, H, W)``, ``(…, 3, 3)`` → ``(…, 3, H, W)`` camera points."""

def project(
    depth: _F32, T_src_tgt: _F32, K: _F32, tau: Optional[_F32] = None, tau_form: str = "multiplicative"
) -> Tuple[_F32, _F32, _F32]:
    """→ ``(u, v, z)``, each ``(…, H, W)``; ``tau`` moves the point by ``(1 + tau) ⊙ X``
    (``tau_form="multiplicative"``) or ``X + tau`` (``"additive"``)."""

def inverse_warp(
    img_src: _F32,
    depth_tgt: _F32,
    T_src_tgt: _F32,
    K: _F32,
    tau: Optional[_F32] = None,
    tau_form: str = "multiplicative",
) -> Tuple[_F32, npt.NDArray[np.bool_]]:
    """→ ``(warped (…, C, H, W), valid (…, H, W) bool)``; ``tau_form`` as in ``project``."""

def forward_warp(
    img_tgt: _F32,
    depth_tgt: _F32,
    T_src_tgt: _F32,
    K: _F32,
    tau: Optional[_F32] = None,
    z_temperature: Optional[float] = None,
    tau_form: str = "multiplicative",
) -> Tuple[_F32, _F32]:
    """→ ``(splat (…, C, H, W), weight (…, H, W))``; ``tau_form`` as in ``project``."""

def ssim(x: _F32, y: _F32) -> _F32:
    """``(…, C, H, W)`` ×2 → SSIM map ``(…, C, H, W)``."""

def photometric_error(x: _F32, y: _F32, ssim_weight: float = ...) -> _F32:
    """``(…, C, H, W)`` ×2 → ``(…, H, W)``; ``ssim_weight`` defaults to ``SSIM_WEIGHT`` = 0.85."""

def smoothness(f: _F32, beta: float = ...) -> Union[float, npt.NDArray[np.float64]]:
    """``(C, H, W)`` → float; ``(…, C, H, W)`` → float64 array ``(…)``; ``beta`` defaults to 0.25."""

def group_smoothness(f: _F32, group: int = 3) -> Union[float, npt.NDArray[np.float64]]:
    """``(C, H, W)`` → float; ``(…, C, H, W)`` → float64 ``(…)``: mean over groups of ``group``
    channels and the ``(H−1)×(W−1)`` pixels of ``sqrt(Σ_c (∂x f_c)² + (∂y f_c)² + 1e-24)``."""

def sqrt_sparsity(f: _F32) -> Union[float, npt.NDArray[np.float64]]:
    """``(C, H, W)`` → float; ``(…, C, H, W)`` → float64 ``(…)``: mean over channels and pixels of
    ``2 m_c sqrt(|f_c| / (m_c + 1e-24) + 1)``, ``m_c`` the channel's mean ``|f_c|``."""

def resize_bilinear(x: _F32, height: int, width: int) -> _F32:
    """``(…, H, W)`` → ``(…, height, width)``, torch bilinear ``align_corners=False``."""

def mean_normalize(disp: _F32) -> _F32:
    """``disp / mean(disp)`` over the last two dims."""

def objective(
    img_tgt: _F32,
    img_srcs: _F32,
    disps: Sequence[_F32],
    poses: _F32,
    taus: Optional[Sequence[_F32]],
    K: _F32,
    reduction: str = "min",
    forward: bool = True,
    z_temperature: Optional[float] = None,
    automask: bool = False,
    tau_weight: float = 1.0,
    smooth_weight: float = 1.0,
    tau_form: str = "multiplicative",
    tau_sparsity: str = "l1",
    tau_smoothness: str = "paper",
    tau_gate: bool = False,
    tau_gate_both: bool = False,
) -> dict[str, float]:
    """Per-sample objective: ``total, inverse, forward, smooth_disp, smooth_tau, sparse_tau`` and ``<term>/<s>``.

    ``tau_sparsity``: ``"l1"`` (``mean|tau|``) or ``"sqrt"`` (``sqrt_sparsity``); ``tau_smoothness``:
    ``"paper"`` (``smoothness``) or ``"group"`` (``group_smoothness``, groups of 3); ``tau_gate``:
    each source's tau times ``valid_rigid & (e_rigid > id)`` (the regularisers see it ungated);
    ``tau_gate_both`` (needs ``tau_gate``): each source's tau times both sources' gates.
    """

def scale_invariant_log_loss(depth_pred: _F32, depth_gt: _F32) -> Union[float, npt.NDArray[np.float64]]:
    """``(…, H, W)`` ×2 → float, or float64 ``(…)``: the variance of ``ln pred − ln gt`` over
    ``GT_MIN_DEPTH < gt < GT_MAX_DEPTH`` (0 where no pixel is valid)."""

def supervised_objective(disps: Sequence[_F32], depth_gt: _F32) -> dict[str, float]:
    """Per-sample supervised objective: ``total, silog`` and ``<term>/<s>``."""

def _set_serial(serial: bool) -> None: ...
def _is_serial() -> bool: ...

# ---- kitti submodule ----
# A class here because a stub cannot declare a submodule of an extension module without turning
# `_native` into a package; tests/bindings/test_stubs.py allows that one difference.

class kitti:
    """``warpcore._native.kitti`` — bindings of the kitti-eval crate (facade: ``warpcore.kitti``)."""

    class KittiEvalError(ValueError): ...

    @staticmethod
    def run_cli(argv: list[str]) -> int: ...
    @staticmethod
    def gt_depth_from_velodyne(
        velo_path: str, calib_dir: str, cam: int = 2, gt_depth: str = "lidar", legacy_sub2ind: bool = False
    ) -> npt.NDArray[np.float32]: ...
    @staticmethod
    def gt_depth_from_png(path: str) -> npt.NDArray[np.float32]: ...
    @staticmethod
    def convert_gt(npz: str, out: str) -> Tuple[int, int]: ...
    @staticmethod
    def frame_metrics(
        gt: npt.NDArray[np.float32],
        pred: npt.NDArray[np.float32],
        protocol: str = "monodepth2",
        eval_split: str = "eigen",
        pred_kind: Optional[str] = None,
        mode: str = "mono",
        scale: Optional[float] = None,
        median: Optional[bool] = None,
        crop: Optional[str] = None,
        min_depth: Optional[float] = None,
        max_depth: Optional[float] = None,
        resize_coords: str = "f32",
    ) -> dict[str, object]: ...
    @staticmethod
    def evaluate(
        pred_path: Optional[str] = None,
        pred_frames: Optional[list[npt.NDArray[np.float32]]] = None,
        gt_path: Optional[str] = None,
        gt_frames: Optional[list[npt.NDArray[np.float32]]] = None,
        split: Optional[str] = None,
        protocol: str = "monodepth2",
        eval_split: Optional[str] = None,
        pred_kind: Optional[str] = None,
        mode: str = "mono",
        scale: Optional[float] = None,
        median: Optional[bool] = None,
        crop: Optional[str] = None,
        min_depth: Optional[float] = None,
        max_depth: Optional[float] = None,
        resize_coords: str = "f32",
        eigen_to_benchmark: bool = False,
        threads: int = 0,
        gt_depth: Optional[str] = None,
        legacy_sub2ind: Optional[bool] = None,
        annotated_root: Optional[str] = None,
        regions: Optional[str] = None,
    ) -> str: ...
    @staticmethod
    def evaluate_pose(pred: str, gt: str, gt_format: str = "kitti", calib: Optional[str] = None) -> str: ...
    @staticmethod
    def poses_from_oxts(drive: str, calib: Optional[str] = None) -> npt.NDArray[np.float64]: ...
    @staticmethod
    def read_split(path: str) -> list[tuple[str, int, str, int]]: ...
    @staticmethod
    def rect_intrinsics(path: str, cam: int = 2) -> tuple[list[float], Optional[tuple[int, int]]]: ...
