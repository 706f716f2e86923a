"""``sfmdepth figure``: the moving-objects diagnosis picture on synthetic and on real KITTI data."""

from __future__ import annotations

from pathlib import Path

import pytest
from PIL import Image

from sfmdepth import cli
from sfmdepth.data.synth import synthesize


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory) -> Path:
    return synthesize(tmp_path_factory.mktemp("fig") / "kitti", seed=1, num_drives=1, frames_per_drive=6, test_every=2)


def test_figure_rows_per_checkpoint(synth_root, tiny_checkpoint, tmp_path, one_torch_thread):
    split = synth_root / "test_files.txt"
    sizes = []
    for n in (1, 2):
        out = tmp_path / f"fig{n}.png"
        argv = ["figure", "--data", str(synth_root), "--split", str(split), "--line", "1", "--out", str(out)]
        for k in range(n):
            argv += ["--checkpoint", f"model{k}={tiny_checkpoint}"]
        assert cli.main(argv) == 0
        with Image.open(out) as img:
            assert img.format == "PNG"
            sizes.append(img.size)
    # One row per checkpoint below the header row: the second figure is taller, equally wide.
    assert sizes[0][0] == sizes[1][0] and sizes[1][1] > sizes[0][1]


def test_figure_on_real_kitti_uses_the_lidar(kitti_sample, tiny_checkpoint, tmp_path, one_torch_thread):
    # Drive 0013 frame 5 has a LiDAR scan and no dense depth or mask: the ground truth row is the
    # projected scan and nothing is outlined.
    split = tmp_path / "split.txt"
    split.write_text("2011_09_26/2011_09_26_drive_0013_sync 0000000005 l\n")
    out = tmp_path / "real.png"
    argv = ["figure", "--data", str(kitti_sample), "--split", str(split), "--out", str(out)]
    assert cli.main([*argv, "--checkpoint", f"tiny={tiny_checkpoint}"]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--checkpoint", "noequals"], "expected NAME=PATH"),
        (["--checkpoint", "a=/does/not/exist.pt"], "is not a file"),
        (["--line", "99"], "--line 99"),
    ],
)
def test_figure_bad_arguments_exit_2(synth_root, tiny_checkpoint, tmp_path, capsys, extra, message):
    argv = [
        "figure",
        "--data",
        str(synth_root),
        "--split",
        str(synth_root / "test_files.txt"),
        "--out",
        str(tmp_path / "x.png"),
    ]
    if not any(a == "--checkpoint" for a in extra):
        argv += ["--checkpoint", f"m={tiny_checkpoint}"]
    assert cli.main([*argv, *extra]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()
