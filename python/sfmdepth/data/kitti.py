"""KITTI raw: split files, calibration, and the training dataset `KittiRawDataset`.

Layout read (KITTI raw, ``*_sync`` drives)::

    <root>/<date>/calib_cam_to_cam.txt
    <root>/<date>/<date>_drive_NNNN_sync/image_02/data/%010d.png      side "l" (camera 2)
    <root>/<date>/<date>_drive_NNNN_sync/image_03/data/%010d.png      side "r" (camera 3)

and, for ``supervision=depth`` only (the supervised ceiling), the target frame's true depth::

    <root>/<date>/<date>_drive_NNNN_sync/depth_0{2|3}/data/%010d.npy     dense, float32 metres, 0 = none
                                                                        (the synthetic generator's)
    <root>/<date>/<date>_drive_NNNN_sync/velodyne_points/data/%010d.bin  else: the LiDAR scan, projected
    <root>/<date>/calib_velo_to_cam.txt                                  by kitti-eval (real KITTI)

Split files are monodepth2-style, one sample per line: ``<date>/<drive> <frame> l|r`` with the
frame zero-padded or not (``2011_09_26/2011_09_26_drive_0013_sync 0000000005 l``), or
SfMLearner's ``<date>/<drive>/image_02/data/<frame>.png``. Blank lines carry no sample and are
ignored; any other malformed line is an error naming file and line. Split and calibration files
are parsed by kitti-eval (``warpcore.kitti``): one rule for training, prediction and evaluation.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Tuple, Union

import numpy as np
from torch.utils.data import Dataset

import warpcore.kitti as kitti

from .augment import build_sample
from .errors import DataError
from .image_io import check_shape, read_rgb_uint8, scale_intrinsics

__all__ = [
    "SIDE_TO_CAMERA",
    "SplitEntry",
    "read_split",
    "intrinsics_from_calib",
    "cache_root",
    "cache_frame_path",
    "KittiRawDataset",
    "resize_depth_nearest",
]

PathLike = Union[str, "os.PathLike[str]"]

#: KITTI's colour cameras: image_02 is the left one, image_03 the right one.
SIDE_TO_CAMERA = {"l": 2, "r": 3}
#: Neighbour offsets of a training triplet, in the order of ``img_srcs``.
SOURCE_OFFSETS = (-1, 1)
#: Version of the frame-cache layout written by `sfmdepth prepare` (see `cache_root`).
CACHE_FORMAT = 1


@dataclass(frozen=True)
class SplitEntry:
    """One line of a split file.

    Attributes:
        drive: ``<date>/<date>_drive_NNNN_sync``, e.g. ``2011_09_26/2011_09_26_drive_0013_sync``.
        frame: frame number (int, whatever the padding in the file).
        side: ``"l"`` (image_02) or ``"r"`` (image_03).
        line_no: 1-based line number in the split file.
        split_path: the split file, for messages (not part of equality).
    """

    drive: str
    frame: int
    side: str
    line_no: int
    split_path: Optional[Path] = field(default=None, compare=False)

    @property
    def date(self) -> str:
        """The date folder, e.g. ``2011_09_26``."""
        return self.drive.split("/")[0]

    @property
    def camera(self) -> int:
        """KITTI camera index: 2 for ``l``, 3 for ``r``."""
        return SIDE_TO_CAMERA[self.side]

    def image_path(self, root: PathLike, frame: Optional[int] = None) -> Path:
        """PNG of this entry's camera at `frame` (default: the entry's own frame)."""
        frame = self.frame if frame is None else frame
        return Path(root) / self.drive / f"image_0{self.camera}" / "data" / f"{frame:010d}.png"

    def depth_path(self, root: PathLike) -> Path:
        """The synthetic generator's true depth of this entry's frame and camera (``.npy``)."""
        return Path(root) / self.drive / f"depth_0{self.camera}" / "data" / f"{self.frame:010d}.npy"

    def velodyne_path(self, root: PathLike) -> Path:
        """The LiDAR scan of this entry's frame."""
        return Path(root) / self.drive / "velodyne_points" / "data" / f"{self.frame:010d}.bin"

    def calib_path(self, root: PathLike) -> Path:
        """``<root>/<date>/calib_cam_to_cam.txt``."""
        return Path(root) / self.date / "calib_cam_to_cam.txt"

    def velo_calib_path(self, root: PathLike) -> Path:
        """``<root>/<date>/calib_velo_to_cam.txt`` (needed to project a velodyne scan)."""
        return Path(root) / self.date / "calib_velo_to_cam.txt"

    def where(self) -> str:
        """``split file X line N`` for error messages."""
        return f"split file {self.split_path} line {self.line_no}"


def read_split(path: PathLike) -> List[SplitEntry]:
    """Parse a split file with kitti-eval's parser (``warpcore.kitti.read_split``), so that a line
    is accepted or refused by the same rule for training, prediction and evaluation.

    Args:
        path: text file of ``<date>/<drive> <frame> l|r`` lines (or SfMLearner's
            ``<date>/<drive>/image_02/data/<frame>.png``).

    Returns:
        The entries in file order.

    Raises:
        DataError: missing or unreadable file, malformed line (file and line named), or no entry.
    """
    path = Path(path)
    try:
        rows = kitti.read_split(path)
    except (kitti.KittiEvalError, OSError) as exc:
        raise DataError(f"split file {exc}") from None
    return [SplitEntry(drive, frame, side, line_no, path) for drive, frame, side, line_no in rows]


def intrinsics_from_calib(
    calib_cam_to_cam_path: PathLike, cam: int = 2, image_size: Optional[Tuple[int, int]] = None
) -> Tuple[np.ndarray, Tuple[int, int]]:
    """Full-size pinhole K of a rectified KITTI camera, from ``P_rect_0<cam>``, read by kitti-eval's
    calibration parser (``warpcore.kitti.rect_intrinsics``; the rule ground truth is read by).

    Args:
        calib_cam_to_cam_path: ``<date>/calib_cam_to_cam.txt``.
        cam: 2 (left colour) or 3 (right colour); 0 and 1 work too.
        image_size: ``(width, height)`` to use when the file has no ``S_rect_0<cam>``.

    Returns:
        ``(K (3, 3) float64, (width, height))`` at the full (calibrated) image size; the size
        comes from ``S_rect_0<cam>`` (``width height``), else from `image_size`.

    Raises:
        DataError: missing file, no or malformed ``P_rect_0<cam>`` or ``S_rect_0<cam>`` (file,
            line and key named), no size available.
    """
    path = Path(calib_cam_to_cam_path)
    try:
        K, size = kitti.rect_intrinsics(path, cam)
    except (kitti.KittiEvalError, OSError) as exc:
        raise DataError(f"calibration file {exc}") from None
    if size is None:
        if image_size is None:
            raise DataError(f"calibration file {path} has no S_rect_0{cam} line and no image size was given")
        size = (int(image_size[0]), int(image_size[1]))
        if size[0] < 1 or size[1] < 1:
            raise DataError(f"image size {size} for {path} is not a size")
    return K, size


def resize_depth_nearest(depth: np.ndarray, height: int, width: int) -> np.ndarray:
    """Bring a true-depth map to ``height × width`` so that sparse stays sparse.

    Each output pixel takes the value of the input pixel nearest to its centre: with pixel
    centres at integers and the image extents matched (``align_corners=False``), output pixel
    ``i`` has its centre at input coordinate ``(i + 0.5)·n_in/n_out − 0.5``, whose nearest pixel
    is ``⌊(i + 0.5)·n_in/n_out⌋``, computed exactly in integers. No value is ever averaged: a
    LiDAR point is kept or dropped as a whole, never blended with the 0 ("no data") around it
    into a depth that no surface has, and a pixel without data stays without data. Downsampling
    keeps each point with probability about ``n_out/n_in`` per axis, so the density of valid
    pixels stays what it was (a 5 % LiDAR map gives a 5 % training map).

    Args:
        depth: ``(H0, W0)`` depth, 0 (or any invalid value) where there is none.
        height: output height.
        width: output width.

    Returns:
        ``(height, width)`` float32.
    """
    check_shape(depth, (None, None), "depth")
    h0, w0 = depth.shape
    if min(h0, w0, int(height), int(width)) < 1:
        raise ValueError(f"resize_depth_nearest: sizes must be positive, got {h0}x{w0} -> {height}x{width}")
    rows = ((2 * np.arange(int(height)) + 1) * h0) // (2 * int(height))
    cols = ((2 * np.arange(int(width)) + 1) * w0) // (2 * int(width))
    return np.ascontiguousarray(depth[rows[:, None], cols[None, :]], dtype=np.float32)


def cache_root(cache_dir: PathLike, height: int, width: int) -> Path:
    """Folder of the frames cached at ``height × width``: ``<cache_dir>/<H>x<W>``."""
    return Path(cache_dir) / f"{int(height)}x{int(width)}"


def cache_frame_path(cache_dir: PathLike, height: int, width: int, drive: str, cam: int, frame: int) -> Path:
    """Cached frame: ``<cache_dir>/<H>x<W>/<drive>/image_0<cam>/data/%010d.npy``, uint8 ``(3, H, W)``."""
    return cache_root(cache_dir, height, width) / drive / f"image_0{cam}" / "data" / f"{frame:010d}.npy"


class KittiRawDataset(Dataset):
    """KITTI raw triplets ``(t−1, t, t+1)`` at a training size, with optional augmentation.

    Every split line must have its frame and both neighbours in the same drive and camera;
    this is checked for every line when the dataset is built (a missing file is an error
    naming the split line and the path, nothing is skipped). Frames are decoded and resized
    to (height, width) per sample, or read from a ``sfmdepth prepare`` cache (`cache_dir`),
    which gives the same pixels bit for bit. The sample schema is in `sfmdepth.data`.

    With `depth_gt`, samples also carry the target frame's true depth ``depth_gt (1, H, W)``
    (0 = none), mirrored with the frames when augmentation flips. Source per line, first found:
    the dense map ``depth_0<cam>/data/<frame>.npy`` (the synthetic generator's), else the
    velodyne scan projected by kitti-eval (``warpcore.kitti.gt_depth_from_velodyne``, its default
    ``lidar`` depth, the one the evaluation scores); neither is an error naming the line and
    both paths, raised here. Either is brought to (height, width) by `resize_depth_nearest`.

    Args:
        root: KITTI raw root (holding the ``<date>`` folders).
        split_file: monodepth2-style split file.
        height: training height H.
        width: training width W.
        augment: apply `sfmdepth.data.augment` (deterministic from seed, epoch, index).
        seed: augmentation seed (≥ 0).
        flip: with `augment`, mirror half the samples (False: colour augmentation only).
        cache_dir: folder given to ``sfmdepth prepare --out``; None decodes the PNGs.
        memory_cache_mb: budget of the decoded frames (and true-depth maps) kept in memory.
        depth_gt: also return the target frame's true depth (``supervision=depth``); it is
            read from `root` even with a `cache_dir`.
    """

    def __init__(
        self,
        root: PathLike,
        split_file: PathLike,
        height: int,
        width: int,
        augment: bool = False,
        seed: int = 0,
        cache_dir: Optional[PathLike] = None,
        memory_cache_mb: float = 1024.0,
        depth_gt: bool = False,
        flip: bool = True,
    ) -> None:
        if int(height) < 1 or int(width) < 1:
            raise ValueError(f"height and width must be positive, got {height}×{width}")
        self.root = Path(root)
        self.split_file = Path(split_file)
        self.height = int(height)
        self.width = int(width)
        self.augment, self.flip = bool(augment), bool(flip)
        self.seed = int(seed)
        self.epoch = 0
        self.cache_dir = None if cache_dir is None else Path(cache_dir)
        # Decoded, resized frames kept in memory (each frame serves three samples and every
        # epoch); read-only arrays, filled until the budget is spent.
        self._memory: Dict[Tuple[str, int, int], np.ndarray] = {}
        self._gt_memory: Dict[int, np.ndarray] = {}
        self.depth_gt = bool(depth_gt)
        self._memory_left = int(max(0.0, float(memory_cache_mb)) * 2**20)
        self.entries = read_split(self.split_file)
        if self.cache_dir is not None:
            self._check_cache_manifest()
        self._listing: Dict[Path, frozenset] = {}
        for entry in self.entries:
            for offset in (0,) + SOURCE_OFFSETS:
                self._check_exists(entry, offset)
        # Per entry: ("npy" | "velodyne", path) of its true depth.
        self._gt_sources: List[Tuple[str, Path]] = (
            [self._find_gt(entry) for entry in self.entries] if self.depth_gt else []
        )
        # Full-size K and size per (date, camera), and the K at training size.
        self._calib: Dict[Tuple[str, int], Tuple[np.ndarray, Tuple[int, int]]] = {}
        for entry in self.entries:
            key = (entry.date, entry.camera)
            if key not in self._calib:
                self._calib[key] = self._read_calib(entry)
        self._K = {
            key: scale_intrinsics(K, size, (self.width, self.height)).astype(np.float32)
            for key, (K, size) in self._calib.items()
        }
        del self._listing

    # -- construction checks -------------------------------------------------------------
    def _frame_path(self, entry: SplitEntry, frame: int) -> Path:
        if self.cache_dir is None:
            return entry.image_path(self.root, frame)
        return cache_frame_path(self.cache_dir, self.height, self.width, entry.drive, entry.camera, frame)

    def _check_exists(self, entry: SplitEntry, offset: int) -> None:
        frame = entry.frame + offset
        path = self._frame_path(entry, frame)
        if self._listed(path):
            return
        name = "target" if offset == 0 else ("neighbour t-1" if offset < 0 else "neighbour t+1")
        if self.cache_dir is not None:
            raise DataError(
                f"{entry.where()}: {entry.drive} frame {entry.frame} side {entry.side}: {name} (frame {frame}): "
                f"cached frame not found: {path}; run `sfmdepth prepare` for this split and size"
            )
        if offset == 0:
            raise DataError(
                f"{entry.where()}: {entry.drive} frame {entry.frame} side {entry.side}: frame not found: {path}"
            )
        raise DataError(
            f"{entry.where()}: {entry.drive} frame {entry.frame} side {entry.side}: {name} "
            f"(frame {frame}) not found: {path}; a triplet (t-1, t, t+1) must lie within one drive"
        )

    def _listed(self, path: Path) -> bool:
        """Whether `path` exists, from one listing per folder (a split has thousands of lines)."""
        folder = path.parent
        if folder not in self._listing:
            try:
                self._listing[folder] = frozenset(os.listdir(folder))
            except OSError:
                self._listing[folder] = frozenset()
        return path.name in self._listing[folder]

    def _find_gt(self, entry: SplitEntry) -> Tuple[str, Path]:
        npy, velo = entry.depth_path(self.root), entry.velodyne_path(self.root)
        if self._listed(npy):
            return "npy", npy
        if self._listed(velo):
            calib = entry.velo_calib_path(self.root)
            if not self._listed(calib):
                raise DataError(
                    f"{entry.where()}: {entry.drive} frame {entry.frame} side {entry.side}: true depth "
                    f"(supervision=depth): velodyne scan {velo} needs {calib}, which is missing"
                )
            return "velodyne", velo
        raise DataError(
            f"{entry.where()}: {entry.drive} frame {entry.frame} side {entry.side}: no true depth for "
            f"supervision=depth: neither {npy} (dense map) nor {velo} (velodyne scan) exists"
        )

    def _read_calib(self, entry: SplitEntry) -> Tuple[np.ndarray, Tuple[int, int]]:
        path = entry.calib_path(self.root)
        try:
            return intrinsics_from_calib(path, entry.camera)
        except DataError as exc:
            if "no S_rect" not in str(exc) or self.cache_dir is not None:
                raise DataError(f"{entry.where()}: {exc}") from None
        # No S_rect_0x: the full size is the image's own.
        _, size = read_rgb_uint8(entry.image_path(self.root))
        return intrinsics_from_calib(path, entry.camera, image_size=size)

    def _check_cache_manifest(self) -> None:
        folder = cache_root(self.cache_dir, self.height, self.width)
        manifest = folder / "manifest.json"
        try:
            meta = json.loads(manifest.read_text())
        except OSError:
            raise DataError(
                f"no frame cache for {self.height}x{self.width} in {self.cache_dir} ({manifest} missing): "
                f"run `sfmdepth prepare --root {self.root} --split {self.split_file} --height {self.height} "
                f"--width {self.width} --out {self.cache_dir}`"
            ) from None
        except ValueError as exc:
            raise DataError(f"corrupt cache manifest {manifest}: {exc}") from None
        if meta.get("format") != CACHE_FORMAT or meta.get("height") != self.height or meta.get("width") != self.width:
            raise DataError(
                f"cache manifest {manifest} is for format {meta.get('format')} at "
                f"{meta.get('height')}x{meta.get('width')}, expected format {CACHE_FORMAT} at {self.height}x{self.width}"
            )

    # -- Dataset API -----------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.entries)

    def set_epoch(self, epoch: int) -> None:
        """Select the augmentation draws of `epoch` (call before each epoch; workers see it
        when they are (re)started, i.e. with ``persistent_workers=False``)."""
        if epoch < 0:
            raise ValueError(f"epoch must be ≥ 0, got {epoch}")
        self.epoch = int(epoch)

    def intrinsics(self, index: int) -> np.ndarray:
        """K ``(3, 3)`` float32 of sample `index` at the training size, before any flip."""
        entry = self.entries[index]
        return self._K[(entry.date, entry.camera)].copy()

    def load_frame_uint8(self, entry: SplitEntry, frame: int) -> np.ndarray:
        """One frame of `entry`'s drive and camera at the training size, uint8 ``(3, H, W)``
        (read-only: it may be the copy kept in memory)."""
        key = (entry.drive, entry.camera, frame)
        img = self._memory.get(key)
        if img is None:
            img = self._load_frame_uint8(entry, frame)
            img.setflags(write=False)
            if img.nbytes <= self._memory_left:
                self._memory[key] = img
                self._memory_left -= img.nbytes
        return img

    def _load_frame_uint8(self, entry: SplitEntry, frame: int) -> np.ndarray:
        path = self._frame_path(entry, frame)
        if self.cache_dir is not None:
            try:
                img = np.load(path, allow_pickle=False)
            except (OSError, ValueError) as exc:
                raise DataError(f"{entry.where()}: cannot read cached frame {path}: {exc}") from None
            if img.dtype != np.uint8 or img.shape != (3, self.height, self.width):
                raise DataError(
                    f"{entry.where()}: cached frame {path} is {img.dtype} {img.shape}, "
                    f"expected uint8 (3, {self.height}, {self.width})"
                )
            return img
        try:
            img, size = read_rgb_uint8(path, self.height, self.width)
        except DataError as exc:
            raise DataError(f"{entry.where()}: {exc}") from None
        expected = self._calib[(entry.date, entry.camera)][1]
        if size != expected:
            raise DataError(
                f"{entry.where()}: image {path} is {size[0]}x{size[1]} but its calibration "
                f"{entry.calib_path(self.root)} says {expected[0]}x{expected[1]}"
            )
        return img

    def load_depth_gt(self, index: int) -> np.ndarray:
        """The true depth of sample `index`'s target frame at the training size, float32
        ``(H, W)``, 0 where there is none, before any flip (read-only: it may be the copy kept in
        memory). Needs ``depth_gt=True``."""
        if not self.depth_gt:
            raise ValueError("this dataset was built without depth_gt=True (supervision=depth)")
        depth = self._gt_memory.get(index)
        if depth is None:
            depth = self._load_depth_gt(index)
            depth.setflags(write=False)
            if depth.nbytes <= self._memory_left:
                self._gt_memory[index] = depth
                self._memory_left -= depth.nbytes
        return depth

    def _load_depth_gt(self, index: int) -> np.ndarray:
        entry = self.entries[index]
        kind, path = self._gt_sources[index]
        try:
            if kind == "npy":
                depth = np.load(path, allow_pickle=False)
            else:
                depth = kitti.gt_depth_from_velodyne(path, self.root / entry.date, entry.camera)
        except (OSError, ValueError) as exc:  # KittiEvalError is a ValueError
            raise DataError(f"{entry.where()}: cannot read the true depth {path}: {exc}") from None
        full = self._calib[(entry.date, entry.camera)][1]
        if depth.ndim != 2 or depth.dtype.kind != "f" or depth.shape != (full[1], full[0]):
            raise DataError(
                f"{entry.where()}: true depth {path} is {depth.dtype} {depth.shape}, expected a float "
                f"map of the image size ({full[1]}, {full[0]})"
            )
        return resize_depth_nearest(depth, self.height, self.width)

    def __getitem__(self, index: int) -> dict:
        if not 0 <= index < len(self.entries):
            raise IndexError(f"index {index} out of range for {len(self.entries)} samples")
        entry = self.entries[index]
        frames = [self.load_frame_uint8(entry, entry.frame + o) for o in (SOURCE_OFFSETS[0], 0, SOURCE_OFFSETS[1])]
        depth_gt = self.load_depth_gt(index) if self.depth_gt else None
        return build_sample(
            frames, self.intrinsics(index), index, self.augment, self.seed, self.epoch, depth_gt, flip=self.flip
        )
