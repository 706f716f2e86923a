"""Your own camera: a folder of frames, or a video file, plus an intrinsics JSON.

Frames are the image files of the folder (``sfmdepth.data.image_io.image_files``: the suffixes of
``IMAGE_SUFFIXES``), in natural name order (``f9.png`` before ``f10.png``); a video file is decoded with imageio-ffmpeg (imageio's ffmpeg
backend) once, at construction, and kept in memory at the training size (H·W·3 bytes a frame);
a folder's frames are decoded on first use and kept too (up to :data:`FRAME_CACHE_BYTES`).
Sample ``i`` is the triplet of frames ``(i, i+1, i+2)`` with target ``i+1`` — or, after
:meth:`VideoFolderDataset.use_frames` (``sfmdepth fit``'s frame selection), of the ``i``-th,
``i+1``-th and ``i+2``-th used frames; all frames must have one size.

The intrinsics JSON (``fx fy cx cy`` in pixels or normalised, or a 3×3 matrix) is read by
:mod:`sfmdepth.data.intrinsics`.
"""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional, Tuple

import numpy as np
from torch.utils.data import Dataset

from .augment import build_sample
from .errors import DataError
from .footage import video_frames
from .intrinsics import Intrinsics, intrinsics_from_json, read_intrinsics_json
from .image_io import IMAGE_SUFFIXES, image_files, read_rgb_uint8, resize_rgb_uint8, scale_intrinsics

__all__ = [
    "IMAGE_SUFFIXES",
    "Intrinsics",
    "intrinsics_from_json",
    "read_intrinsics_json",
    "VideoFolderDataset",
]


#: Memory for a frame folder's decoded, resized frames (a video's are all kept anyway): 1 GiB
#: holds 7000 frames at 128x416, 22000 at 64x224.
FRAME_CACHE_BYTES = 1 << 30


class VideoFolderDataset(Dataset):
    """Triplets from a folder of frames or a video file (see module docstring).

    Args:
        path: folder of frames, or a video file.
        intrinsics_json: the camera's intrinsics (module docstring).
        height: training height H.
        width: training width W.
        augment: apply `sfmdepth.data.augment`, deterministic from (seed, epoch, index).
        seed: augmentation seed.
        flip: with `augment`, mirror half the samples (False: colour augmentation only).
    """

    def __init__(
        self, path, intrinsics_json, height: int, width: int, augment: bool = False, seed: int = 0, flip: bool = True
    ) -> None:
        if int(height) < 1 or int(width) < 1:
            raise ValueError(f"height and width must be positive, got {height}×{width}")
        self.path = Path(path)
        self.height, self.width = int(height), int(width)
        self.augment, self.seed, self.epoch = bool(augment), int(seed), 0
        self.flip = bool(flip)
        self._frames: Optional[List[np.ndarray]] = None
        self._files: List[Path] = []
        # Frames of a folder, decoded and resized once (each frame is read by three triplets and
        # again every epoch), up to FRAME_CACHE_BYTES; the same pixels as decoding again.
        self._cache: dict = {}
        self._cache_bytes = 0
        # The frames the triplets are made of (None: every frame, in order).
        self._used: Optional[List[int]] = None
        if self.path.is_dir():
            self._files = image_files(self.path, "sfmdepth train")
            if len(self._files) < 3:
                raise DataError(f"frame folder {self.path} has {len(self._files)} image files, a triplet needs 3")
            _, self.full_size = read_rgb_uint8(self._files[0])
            self.num_frames = len(self._files)
        elif self.path.is_file():
            self._frames, self.full_size = self._decode_video()
            self.num_frames = len(self._frames)
        else:
            raise DataError(f"frames folder or video not found: {self.path}")
        K = intrinsics_from_json(intrinsics_json, self.full_size)
        self._K = scale_intrinsics(K, self.full_size, (self.width, self.height)).astype(np.float32)

    def _decode_video(self) -> Tuple[List[np.ndarray], Tuple[int, int]]:
        """Every stored frame once, in order (``footage.video_frames``: no resampling of a
        variable-frame-rate clip), resized to the training size; all of one size."""
        frames: List[np.ndarray] = []
        size: Optional[Tuple[int, int]] = None
        try:
            for rgb in video_frames(self.path):
                h0, w0 = rgb.shape[:2]
                if size is None:
                    size = (w0, h0)
                elif (w0, h0) != size:
                    raise DataError(
                        f"video {self.path}: frame {len(frames)} is {w0}x{h0}, the first is {size[0]}x{size[1]}"
                    )
                chw = np.ascontiguousarray(rgb.transpose(2, 0, 1))
                frames.append(resize_rgb_uint8(chw, self.height, self.width))
        except ValueError as exc:
            raise DataError(str(exc)) from None
        if len(frames) < 3 or size is None:
            raise DataError(f"video {self.path} has {len(frames)} frames, a triplet needs 3")
        return frames, size

    def __len__(self) -> int:
        return (self.num_frames if self._used is None else len(self._used)) - 2

    def use_frames(self, frames: Optional[List[int]]) -> None:
        """Make the triplets of consecutive entries of ``frames`` (increasing frame indices, at
        least 3); None: every frame again. With every frame the samples are those of the plain clip."""
        if frames is None:
            self._used = None
            return
        frames = [int(f) for f in frames]
        if len(frames) < 3:
            raise DataError(f"{self.path}: {len(frames)} frames to train on, a triplet needs 3")
        if any(b <= a for a, b in zip(frames, frames[1:])) or frames[0] < 0 or frames[-1] >= self.num_frames:
            raise ValueError(f"used frames must increase within 0…{self.num_frames - 1}, got {frames[:5]} …")
        self._used = frames

    @property
    def files(self) -> List[Path]:
        """The frame files of a folder, in order (empty for a video)."""
        return list(self._files)

    @property
    def K(self) -> np.ndarray:
        """``(3, 3)`` float32 intrinsics at the training size."""
        return self._K.copy()

    def frame_uint8(self, i: int) -> np.ndarray:
        """Frame ``i`` (of all frames) at the training size, ``(3, H, W)`` uint8 (read-only)."""
        if not 0 <= i < self.num_frames:
            raise IndexError(f"frame {i} out of range for {self.num_frames} frames")
        return self._frame(i)

    def set_epoch(self, epoch: int) -> None:
        """Select the augmentation draws of `epoch`."""
        if epoch < 0:
            raise ValueError(f"epoch must be ≥ 0, got {epoch}")
        self.epoch = int(epoch)

    def preload(self) -> None:
        """Decode every frame of a folder into the cache now (up to :data:`FRAME_CACHE_BYTES`), so
        that training steps are timed at their steady speed (``sfmdepth fit``'s budget)."""
        for i in range(self.num_frames):
            self._frame(i)

    def _frame(self, i: int) -> np.ndarray:
        if self._frames is not None:
            return self._frames[i]
        if i in self._cache:
            return self._cache[i]
        img, size = read_rgb_uint8(self._files[i], self.height, self.width)
        if size != self.full_size:
            raise DataError(
                f"frame {self._files[i]} is {size[0]}x{size[1]}, the first frame {self._files[0].name} "
                f"is {self.full_size[0]}x{self.full_size[1]}"
            )
        if self._cache_bytes + img.nbytes <= FRAME_CACHE_BYTES:
            img.setflags(write=False)  # shared by every later read: nobody may change it in place
            self._cache[i] = img
            self._cache_bytes += img.nbytes
        return img

    def __getitem__(self, index: int) -> dict:
        if not 0 <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} samples")
        which = range(index, index + 3) if self._used is None else self._used[index : index + 3]
        frames = [self._frame(i) for i in which]
        return build_sample(frames, self._K, index, self.augment, self.seed, self.epoch, flip=self.flip)
