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
=============  ==================================  ===================================================

Pixel centres are at integers (DESIGN.md). Augmentation (`augment.py`) is identical across the
three frames of a sample and deterministic from (seed, epoch, index): call
``dataset.set_epoch(e)`` before each epoch (DataLoader workers pick it up when they start, i.e.
with ``persistent_workers=False``); without it every epoch repeats epoch 0's draws.

Datasets: `KittiRawDataset` (KITTI raw + monodepth2 split files), `CityscapesSequenceDataset`
(``leftImg8bit_sequence`` + ``camera``), `VideoFolderDataset` (a folder of frames or a video file
plus an intrinsics JSON). Bad data raise `DataError` (a `ValueError`) naming the file and line.
`synth` writes synthetic drives in the KITTI raw layout; `prepare` caches resized frames.
"""
from __future__ import annotations

from .errors import DataError
from .images import load_rgb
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
]


def __getattr__(name: str):
    # The two other loaders are imported on first use: most runs need only one dataset.
    if name == "CityscapesSequenceDataset":
        from .cityscapes import CityscapesSequenceDataset

        return CityscapesSequenceDataset
    if name == "VideoFolderDataset":
        from .folder import VideoFolderDataset

        return VideoFolderDataset
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
