"""``sfmdepth.evaluation``: which data get region rows, and the flat metric names of a report."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from sfmdepth import evaluation


def _split(tmp_path, frames):
    split = tmp_path / "split.txt"
    split.write_text("".join(f"2000_01_01/2000_01_01_drive_0001_sync {f:010d} l\n" for f in frames))
    return split


def _mask(root, frame):
    path = evaluation.mask_path(root, "2000_01_01/2000_01_01_drive_0001_sync", frame, "l")
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.zeros((4, 6), np.uint16)).save(path)


def test_regions_root_all_none_or_a_named_error(tmp_path):
    split = _split(tmp_path, [1, 2])
    assert evaluation.regions_root(tmp_path, split) is None  # no mask: old data sets score as before
    _mask(tmp_path, 1)
    with pytest.raises(ValueError, match=r"1 of 2 lines .*drive_0001_sync 2 l has none"):
        evaluation.regions_root(tmp_path, split)  # half a data set is an error, not a silent choice
    _mask(tmp_path, 2)
    assert evaluation.regions_root(tmp_path, split) == tmp_path


def test_mask_path_follows_the_camera_of_the_side(tmp_path):
    assert evaluation.mask_path(tmp_path, "d/x", 7, "l") == tmp_path / "d/x/moving_02/data/0000000007.png"
    assert evaluation.mask_path(tmp_path, "d/x", 7, "r") == tmp_path / "d/x/moving_03/data/0000000007.png"


def test_flat_metrics_names_regions_and_leaves_out_empty_ones():
    base = {k: float(i) for i, k in enumerate(evaluation.METRICS)}
    assert evaluation.flat_metrics(base) == base  # a report without regions: the seven metrics only
    moving = {**{k: 10.0 + i for i, k in enumerate(evaluation.METRICS)}, "pred_over_gt": 1.5, "frames": 2}
    static = {**{k: None for k in evaluation.METRICS}, "pred_over_gt": None, "frames": 0}  # no pixel anywhere
    flat = evaluation.flat_metrics({**base, "regions": {"moving": moving, "static": static, "root": "/x"}})
    assert flat["moving/abs_rel"] == 10.0 and flat["moving/a3"] == 16.0 and flat["moving/pred_over_gt"] == 1.5
    assert not any(k.startswith("static/") for k in flat)
    assert set(flat) <= set(evaluation.METRICS) | set(evaluation.REGION_KEYS)
