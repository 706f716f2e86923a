"""The camera rig, calibration and LiDAR of the synthetic drives (KITTI's values, scaled)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

FRAME_RATE_HZ = 10.0  # KITTI raw
CAMERA_HEIGHT_M = 1.65  # KITTI: cameras 1.65 m above the road
# KITTI 2011_09_26 P_rect_02 at its full size 1242×375, scaled to the synthetic size.
KITTI_SIZE = (1242, 375)
KITTI_FX, KITTI_FY, KITTI_CX, KITTI_CY = 721.5377, 721.5377, 609.5593, 172.854
T_C0_C2 = np.array([0.06, 0.0, 0.0])  # X_c2 = X_c0 + t: camera 2 is 6 cm left of camera 0
T_C0_C3 = np.array([-0.47, 0.0, 0.0])  # camera 3 is 0.47 m right of camera 0
T_VELO_CAM = np.array([-4.069766e-03, -7.631618e-02, -2.717806e-01])  # KITTI calib_velo_to_cam T (m)
LIDAR_ELEVATIONS_DEG = np.concatenate(
    [np.linspace(2.0, -8.33, 32), np.linspace(-8.83, -24.33, 32)]
)  # Velodyne HDL-64E: upper block 1/3° spacing, lower block 1/2°
LIDAR_MAX_RANGE_M = 120.0


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=np.float64)


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=np.float64)


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=np.float64)


@dataclass(frozen=True)
class SynthRig:
    """Calibration of the synthetic rig (see module docstring).

    Attributes:
        K: ``(3, 3)`` rectified intrinsics at (width, height), shared by cameras 2 and 3.
        width: image width (px).
        height: image height (px).
        R_rect_00: ``(3, 3)`` rectifying rotation of camera 0.
        R_velo_cam: ``(3, 3)`` LiDAR→(unrectified) camera-0 rotation.
        T_velo_cam: ``(3,)`` LiDAR→camera-0 translation (m).
    """

    K: np.ndarray
    width: int
    height: int
    R_rect_00: np.ndarray
    R_velo_cam: np.ndarray
    T_velo_cam: np.ndarray

    def P_rect(self, cam: int) -> np.ndarray:
        """``(3, 4)`` projection of rectified camera `cam` (0..3): ``K [I | t_cam]``."""
        t = {0: np.zeros(3), 1: np.array([-0.54, 0.0, 0.0]), 2: T_C0_C2, 3: T_C0_C3}[cam]
        return self.K @ np.hstack([np.eye(3), t[:, None]])


def rig_calibration(width: int, height: int) -> SynthRig:
    """The synthetic rig at image size (width, height): KITTI's camera scaled, KITTI-like LiDAR."""
    K = np.array(
        [
            [KITTI_FX * width / KITTI_SIZE[0], 0.0, KITTI_CX * width / KITTI_SIZE[0]],
            [0.0, KITTI_FY * height / KITTI_SIZE[1], KITTI_CY * height / KITTI_SIZE[1]],
            [0.0, 0.0, 1.0],
        ]
    )
    # Axis swap LiDAR (x fwd, y left, z up) -> camera (x right, y down, z fwd), then the small
    # mounting error of a real rig (KITTI's is 0.4–0.85°).
    swap = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    R_velo_cam = _rot_x(math.radians(-0.85)) @ _rot_y(math.radians(0.43)) @ swap @ _rot_z(math.radians(0.04))
    R_rect_00 = _rot_x(math.radians(0.25)) @ _rot_y(math.radians(-0.43)) @ _rot_z(math.radians(0.56))
    return SynthRig(K, int(width), int(height), R_rect_00, R_velo_cam, T_VELO_CAM.copy())


# ---------------------------------------------------------------------------------------------
# Procedural textures
