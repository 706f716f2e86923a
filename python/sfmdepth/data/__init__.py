"""Data: video on disk → training samples, and a synthetic KITTI-format generator.

Sample schema (every dataset here returns one dict per sample; the DataLoader's default
collate adds the batch dimension B in front of each tensor):

=============  ==================================  ===================================================
key            type, shape                         meaning
=============  ==================================  ===================================================
``img_tgt``    torch.float32 ``(3, H, W)``         target frame I_t, RGB in [0, 1]
``img_srcs``   torch.float32 ``(2, 3, H, W)``      source frames ordered ``[t−1, t+1]``, same camera
``K``          torch.float32 ``(3, 3)``            pinhole intrinsics of all three frames at (H, W),
                                                   after augmentation (a flip maps cx → W − 1 − cx)
``index``      int                                 position of the sample in its split / dataset
``depth_gt``   torch.float32 ``(1, H, W)``         only with ``supervision=depth`` (KITTI): the target
                                                   frame's true depth in metres, 0 = none, flipped
                                                   with the frames
=============  ==================================  ===================================================

Pixel centres are at integers (docs/design.md). Augmentation (`augment.py`) is identical across the
three frames of a sample and deterministic from (seed, epoch, index): call
``dataset.set_epoch(e)`` before each epoch (DataLoader workers pick it up when they start, i.e.
with ``persistent_workers=False``); without it every epoch repeats epoch 0's draws.

Datasets: `KittiRawDataset` (KITTI raw + monodepth2 split files), `CityscapesSequenceDataset`
(``leftImg8bit_sequence`` + ``camera``), `VideoFolderDataset` (a folder of frames or a video file
plus an intrinsics JSON). Bad data raise `DataError` (a `ValueError`) naming the file and line.
`synth` writes synthetic drives in the KITTI raw layout; `prepare` caches resized frames.
"""

from __future__ import annotations

from torch.utils.data import ConcatDataset

from .cityscapes import CityscapesSequenceDataset
from .errors import DataError
from .folder import VideoFolderDataset
from .image_io import load_rgb
from .kitti import KittiRawDataset, SplitEntry, intrinsics_from_calib, read_split

__all__ = [
    "DataError",
    "load_rgb",
    "KittiRawDataset",
    "SplitEntry",
    "intrinsics_from_calib",
    "read_split",
    "CityscapesSequenceDataset",
    "VideoFolderDataset",
    "build_dataset",
]


def build_dataset(cfg):
    """The training set that ``cfg.dataset`` of a ``TrainConfig`` names (``cityscapes+kitti``
    concatenates both, the paper's "CK")."""

    def kitti():
        if not cfg.data or not cfg.split:
            raise ValueError("--dataset kitti needs --data (KITTI raw root) and --split (split file)")
        return KittiRawDataset(
            cfg.data,
            cfg.split,
            cfg.height,
            cfg.width,
            augment=cfg.augment,
            seed=cfg.seed,
            flip=cfg.flip,
            cache_dir=cfg.cache_dir or None,
            depth_gt=cfg.supervision == "depth",
        )

    def cityscapes():
        if not cfg.cityscapes_data:
            raise ValueError(f"--dataset {cfg.dataset} needs --cityscapes-data (Cityscapes root)")
        return CityscapesSequenceDataset(
            cfg.cityscapes_data, cfg.height, cfg.width, augment=cfg.augment, seed=cfg.seed, flip=cfg.flip
        )

    if cfg.dataset == "kitti":
        return kitti()
    if cfg.dataset == "cityscapes":
        return cityscapes()
    if cfg.dataset == "cityscapes+kitti":
        return ConcatDataset([cityscapes(), kitti()])
    if not cfg.data or not cfg.intrinsics:
        raise ValueError("--dataset video needs --data (video file or frame folder) and --intrinsics (JSON)")
    return VideoFolderDataset(
        cfg.data, cfg.intrinsics, cfg.height, cfg.width, augment=cfg.augment, seed=cfg.seed, flip=cfg.flip
    )
