"""What ``sfmdepth fit`` writes and says after training, besides ``infer``'s depth files: the
frames' names, the per-pixel confidence maps (``--format conf``) and the confidence report
(docs/design.md "Fitting a clip")."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch
from PIL import Image

from .data.folder import VideoFolderDataset
from .files import write_atomic
from .fit_folder import CONF_SUFFIX
from .geometry import resize_bilinear

#: A frame below this confidence is named in the output: on the real clips the confidence of
#: well-fitted frames is (docs/studies.md "Fitting a clip") well above it.
LOW_CONFIDENCE = 0.3


def frame_names(dataset: VideoFolderDataset) -> list[str]:
    """The names ``infer`` gives the frames (a folder's file stems, a video's ``frame_NNNNNN``)."""
    files = dataset.files
    return [p.stem for p in files] if files else [f"frame_{i:06d}" for i in range(dataset.num_frames)]


def report_confidence(record: dict[str, Any], names: list[str]) -> None:
    """The fit's self-check in words: the median confidence, and the frames that fall well below it."""
    conf = record["confidence"]
    if conf["median"] is None:
        return
    low = [r for r in conf["per_frame"] if r["confidence"] is not None and r["confidence"] < LOW_CONFIDENCE]
    print(
        f"sfmdepth fit: confidence (share of pixels the fitted depth and motion explain better than no motion): "
        f"median {conf['median']:.2f}, lowest {conf['min']:.2f} (frame {names[conf['frame_of_min']]})",
        file=sys.stderr,
    )
    if low:
        print(
            f"sfmdepth fit: warning: {len(low)} of {len(names)} frames have a confidence below {LOW_CONFIDENCE:g} "
            f"(e.g. {', '.join(names[r['frame']] for r in low[:5])}): their depth is not checked by the video "
            "(a standing camera, traffic moving with the camera, little texture); treat it with care",
            file=sys.stderr,
        )


def write_confidence_maps(folder: Path, names: list[str], maps: list, dataset: VideoFolderDataset) -> None:
    """``<name>_conf.png``: the per-pixel confidence (``fit_confidence``) as 8-bit grey (255 = 1) at the
    frames' size; all black for a frame without two neighbours (no check)."""
    w, h = dataset.full_size
    for name, conf in zip(names, maps):
        if conf is None:
            conf = np.zeros((dataset.height, dataset.width), np.float32)
        full = resize_bilinear(torch.from_numpy(conf)[None, None], h, w)[0, 0].clamp(0.0, 1.0).numpy()
        grey = Image.fromarray(np.round(full * 255.0).astype(np.uint8))
        write_atomic(folder / f"{name}{CONF_SUFFIX}", lambda f, grey=grey: grey.save(f, format="PNG"))
