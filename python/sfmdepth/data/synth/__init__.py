"""Synthetic driving video in the KITTI raw layout (``sfmdepth synth``).

Each drive is a street: a curving textured road with lane markings, buildings (facades with
windows) and walls in two rows on both sides, poles, parked cars, and moving cars (oncoming, and
ahead in the camera's lane), seen by a camera rig that drives forward at ~10 m/s with small
turns, rendered at 10 Hz by vectorised numpy ray casting against planes and axis-aligned boxes.
Textures are procedural (hashed value noise, several octaves, band-limited by each pixel's
footprint so that distant surfaces do not alias), lighting is Lambertian and fixed, so
brightness constancy between frames holds. Everything is deterministic from the seed.

Written (the KITTI raw layout; ``<date>`` defaults to ``2000_01_01``)::

    <out>/<date>/calib_cam_to_cam.txt          KITTI key format: S_/K_/D_/R_/T_/S_rect_/R_rect_/P_rect_0{0..3}
    <out>/<date>/calib_velo_to_cam.txt         R, T (KITTI-like LiDAR→camera transform), delta_f, delta_c
    <out>/<date>/<date>_drive_NNNN_sync/
        image_02/data/%010d.png                left colour camera (image_03 with stereo=True)
        velodyne_points/data/%010d.bin         float32 x, y, z, reflectance in the LiDAR frame
        depth_02/data/%010d.npy                true camera-2 depth z, float32 metres, 0 = sky (depth_03 too)
        moving_02/data/%010d.png               moving-object ids, 16-bit greyscale PNG: k = the pixel sees
                                               moving car k (1, 2, …), 0 = static (moving_03 too)
        moving_objects.json                    every moving car: id, kind (oncoming/ahead), size, speed, and
                                               per frame its true world position and velocity (m, m/s)
        poses_02.txt                           per frame T_world_cam2, 12 numbers (3×4 row-major), not KITTI raw
    <out>/train_files.txt, <out>/test_files.txt   monodepth2 format ``<date>/<drive> <frame> l|r``
    <out>/synth_manifest.json                  every file above (``files.write_owned_files``), written
                                               first: ``--overwrite`` removes exactly these, then renders

Geometry of the rig (as in KITTI): the world and camera frames are x right, y down, z forward;
ground is the plane y = 0. The rectified camera 0 (the rig frame C0) is 1.65 m above the ground;
camera 2 sits 6 cm left of it (``P_rect_02 = K [I | t2]``, t2 = (0.06, 0, 0)), camera 3 0.47 m
right; the LiDAR maps to C0 as ``X_c0 = R_rect_00 (R X_velo + T)`` with R a few tenths of a degree
from the axis swap and T = (−0.004, −0.076, −0.272) m (0.27 m behind and 7.6 cm above the camera,
KITTI's values). The LiDAR is a 64-beam scanner (HDL-64E elevations, +2° … −24.3°) sampled every
`lidar_azimuth_step_deg` over the forward `lidar_fov_deg` (default 100°, more than the camera's
81°, so every pixel column is covered; 360 for a full scan), ranges up to 120 m, no return from
the sky; the rendering of the LiDAR uses the same geometry as the images, at the same instant.

Splits: the last `num_test_drives` drives are test drives; every `test_every`-th frame of them
that has both neighbours is a test line (side ``l``), like the Eigen split. Train lines are all
frames with both neighbours of the other drives (``l``, plus ``r`` with stereo). With a single
drive, test frames come from it too and are left out of train.

Default size 416×128 with KITTI's intrinsics scaled to it (fx 241.67, fy 246.28, cx 204.17,
cy 59.0), so a model trained at 128×416 on KITTI sees the same camera. Defaults: 3 drives × 100
frames (300 frames, 196 train and 19 test lines); one core renders 5–7 frames/s (image, depth
and scan), about 45–60 s for the defaults (``bench/bench_data.py`` prints the rate).
"""

from __future__ import annotations

from .rig import (  # noqa: F401 (the rig's constants, for tests and users)
    CAMERA_HEIGHT_M,
    FRAME_RATE_HZ,
    LIDAR_ELEVATIONS_DEG,
    LIDAR_MAX_RANGE_M,
    T_C0_C2,
    T_C0_C3,
    T_VELO_CAM,
    SynthRig,
    rig_calibration,
)
from .scene import LANE_OFFSET_M, ROAD_HALF_WIDTH_M, _make_scene  # noqa: F401
from .writer import MOVING_OBJECTS_FILE, add_arguments, run, synthesize

__all__ = ["MOVING_OBJECTS_FILE", "synthesize", "add_arguments", "run", "rig_calibration", "SynthRig"]
