"""Cityscapes video: ``leftImg8bit_sequence`` frames with the ``camera`` JSON intrinsics.

Layout read (the official archives unpacked under one root)::

    <root>/leftImg8bit_sequence/<split>/<city>/<city>_<seq>_<frame>_leftImg8bit.png
    <root>/camera/<split>/<city>/<city>_<seq>_<frame>_camera.json     {"intrinsic": {"fx", "fy", "u0", "v0"}}

Each 30-frame snippet ``(city, seq)`` has one camera file (that of its annotated frame); it
gives the intrinsics of the whole snippet. Sample: frames ``(t − gap, t, t + gap)`` of one
snippet. Each frame is cropped to its top 75 % (the bottom 25 % shows the car's bonnet and logo;
docs/design.md "Training") and then resized; a bottom crop leaves fx, fy, cx, cy unchanged, the
resize scales them by ``W / W0`` and ``H / (0.75 · H0)``.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Dict, List, Tuple

import numpy as np
from torch.utils.data import Dataset

from .augment import build_sample
from .errors import DataError
from .image_io import read_rgb_uint8, resize_rgb_uint8, scale_intrinsics

__all__ = ["KEEP_TOP_FRACTION", "CityscapesSequenceDataset"]

#: Fraction of the rows kept, from the top (docs/design.md: crop the bottom 25 %).
KEEP_TOP_FRACTION = 0.75
_FRAME_RE = re.compile(r"^(?P<city>.+)_(?P<seq>\d+)_(?P<frame>\d+)_leftImg8bit\.png$")


class CityscapesSequenceDataset(Dataset):
    """Cityscapes sequence triplets at a training size (see module docstring).

    Args:
        root: folder holding ``leftImg8bit_sequence/`` and ``camera/``.
        height: training height H.
        width: training width W.
        split: ``train``, ``val`` or ``test`` (a sub-folder name).
        augment: apply `sfmdepth.data.augment`, deterministic from (seed, epoch, index).
        seed: augmentation seed.
        flip: with `augment`, mirror half the samples (False: colour augmentation only).
        frame_gap: frames between t and its neighbours (1 = consecutive 17 Hz frames).
    """

    def __init__(
        self,
        root,
        height: int,
        width: int,
        split: str = "train",
        augment: bool = False,
        seed: int = 0,
        frame_gap: int = 1,
        flip: bool = True,
    ) -> None:
        if int(height) < 1 or int(width) < 1:
            raise ValueError(f"height and width must be positive, got {height}×{width}")
        if frame_gap < 1:
            raise ValueError(f"frame_gap must be ≥ 1, got {frame_gap}")
        self.root = Path(root)
        self.height, self.width = int(height), int(width)
        self.split, self.frame_gap = split, int(frame_gap)
        self.augment, self.seed, self.epoch = bool(augment), int(seed), 0
        self.flip = bool(flip)
        image_dir = self.root / "leftImg8bit_sequence" / split
        if not image_dir.is_dir():
            raise DataError(f"Cityscapes sequence folder not found: {image_dir}")
        snippets: Dict[Tuple[str, str], Dict[int, Path]] = {}
        for path in sorted(image_dir.glob("*/*_leftImg8bit.png")):
            m = _FRAME_RE.match(path.name)
            if m is None:
                raise DataError(f"unexpected file name {path} (expected <city>_<seq>_<frame>_leftImg8bit.png)")
            snippets.setdefault((m["city"], m["seq"]), {})[int(m["frame"])] = path
        if not snippets:
            raise DataError(f"no *_leftImg8bit.png frames under {image_dir}/<city>/")
        self.samples: List[Tuple[Path, Path, Path, Tuple[str, str]]] = []
        self._K_full: Dict[Tuple[str, str], np.ndarray] = {}
        for key, frames in snippets.items():
            for f in sorted(frames):
                if f - self.frame_gap in frames and f + self.frame_gap in frames:
                    self.samples.append((frames[f], frames[f - self.frame_gap], frames[f + self.frame_gap], key))
            self._K_full[key] = self._read_camera(*key)
        if not self.samples:
            raise DataError(f"no frame under {image_dir} has both neighbours at ±{self.frame_gap} in its snippet")
        _, self.full_size = read_rgb_uint8(self.samples[0][0])
        self.crop_height = int(round(KEEP_TOP_FRACTION * self.full_size[1]))

    def _read_camera(self, city: str, seq: str) -> np.ndarray:
        folder = self.root / "camera" / self.split / city
        files = sorted(folder.glob(f"{city}_{seq}_*_camera.json"))
        if not files:
            raise DataError(f"no camera file {folder}/{city}_{seq}_*_camera.json for snippet {city}_{seq}")
        path = files[0]
        try:
            intrinsic = json.loads(path.read_text())["intrinsic"]
            fx, fy, cx, cy = (float(intrinsic[k]) for k in ("fx", "fy", "u0", "v0"))
        except OSError as exc:
            raise DataError(f"cannot read camera file {path}: {exc}") from None
        except (ValueError, KeyError, TypeError) as exc:
            raise DataError(f"camera file {path}: needs intrinsic.fx, fy, u0, v0 as numbers ({exc!r})") from None
        if not (fx > 0 and fy > 0 and np.isfinite([fx, fy, cx, cy]).all()):
            raise DataError(f"camera file {path}: bad intrinsics fx={fx}, fy={fy}, u0={cx}, v0={cy}")
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    def __len__(self) -> int:
        return len(self.samples)

    def set_epoch(self, epoch: int) -> None:
        """Select the augmentation draws of `epoch`."""
        if epoch < 0:
            raise ValueError(f"epoch must be ≥ 0, got {epoch}")
        self.epoch = int(epoch)

    def intrinsics(self, index: int) -> np.ndarray:
        """K ``(3, 3)`` float32 of sample `index` at the training size (crop, then resize)."""
        K_full = self._K_full[self.samples[index][3]]
        size_cropped = (self.full_size[0], self.crop_height)
        return scale_intrinsics(K_full, size_cropped, (self.width, self.height)).astype(np.float32)

    def _load(self, path: Path) -> np.ndarray:
        img, size = read_rgb_uint8(path)
        if size != self.full_size:
            raise DataError(f"frame {path} is {size[0]}x{size[1]}, expected {self.full_size[0]}x{self.full_size[1]}")
        return resize_rgb_uint8(np.ascontiguousarray(img[:, : self.crop_height]), self.height, self.width)

    def __getitem__(self, index: int) -> dict:
        if not 0 <= index < len(self.samples):
            raise IndexError(f"index {index} out of range for {len(self.samples)} samples")
        tgt_path, prev_path, next_path, _ = self.samples[index]
        frames = [self._load(p) for p in (prev_path, tgt_path, next_path)]
        return build_sample(frames, self.intrinsics(index), index, self.augment, self.seed, self.epoch, flip=self.flip)
