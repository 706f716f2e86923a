"""Fixtures of the data tests: a small synthetic KITTI-format data set, made once per session."""

from __future__ import annotations

from pathlib import Path

import pytest

from sfmdepth.data.synth import synthesize

# Small but complete: two drives (one train, one test), both cameras, 8 frames each at 416×128.
SYNTH_KW = dict(seed=3, num_drives=2, frames_per_drive=8, width=416, height=128, stereo=True, test_every=2)


@pytest.fixture(scope="session")
def synth_kw() -> dict:
    """The generator arguments of `synth_root`."""
    return dict(SYNTH_KW)


@pytest.fixture(scope="session")
def synth_root(tmp_path_factory) -> Path:
    """Root of a synthetic KITTI raw tree (see `SYNTH_KW`)."""
    return synthesize(tmp_path_factory.mktemp("synth") / "kitti", **SYNTH_KW)
