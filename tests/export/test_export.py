"""``sfmdepth export``: TorchScript and ONNX files reproduce the torch model on a real KITTI frame.

Tolerances: TorchScript runs the same kernels (trace of the same graph), so it must match to
1e-6 relative; onnxruntime's CPU kernels differ in summation order and fused ops, so 1e-4
relative on depth (a model whose fusion or weights were wrong would be off by orders more).
"""

from __future__ import annotations

import warnings

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from sfmdepth import cli, export, predict
from sfmdepth.data.image_io import load_rgb

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "train"))
from tinydata import HEIGHT, WIDTH  # noqa: E402

FRAME = "2011_09_26/2011_09_26_drive_0013_sync/image_02/data/0000000005.png"


@pytest.fixture(autouse=True)
def _one_thread(one_torch_thread):
    yield


@pytest.fixture
def frames(kitti_sample) -> torch.Tensor:
    img = load_rgb(kitti_sample / FRAME, HEIGHT, WIDTH)
    flipped = img[:, :, ::-1].copy()
    return torch.from_numpy(np.stack([img, flipped]))  # a batch of two real frames


def _jit_load(path: Path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # torch's TorchScript deprecation notice
        return torch.jit.load(str(path))


def _reference(checkpoint: Path, rgb: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    net, _ = predict.load_depth_model(checkpoint)
    depth = predict.depth_from_images(net, rgb).numpy()
    return depth, 1.0 / depth


def test_torchscript_reproduces_the_model(tiny_checkpoint, frames, tmp_path):
    out = tmp_path / "depth.pt"
    assert cli.main(["export", "--checkpoint", str(tiny_checkpoint), "--format", "torchscript", "--out", str(out)]) == 0
    model = _jit_load(out)
    depth, disp = (t.numpy() for t in model(frames))  # batch 2, traced at batch 1: dynamic batch
    ref_depth, ref_disp = _reference(tiny_checkpoint, frames)
    np.testing.assert_allclose(depth, ref_depth, rtol=1e-6)
    np.testing.assert_allclose(disp, ref_disp, rtol=1e-6)
    meta = export.read_metadata(out)
    assert (meta["height"], meta["width"], meta["training_size"], meta["preset"], meta["weights"]) == (
        HEIGHT,
        WIDTH,
        [HEIGHT, WIDTH],
        "cpu-tiny",
        "ema",
    )
    assert meta["commit"]


def test_onnx_reproduces_the_model_in_onnxruntime(tiny_checkpoint, frames, tmp_path):
    ort = pytest.importorskip("onnxruntime", reason="pip install '.[export]' (make test installs it)")
    out = tmp_path / "depth.onnx"
    assert cli.main(["export", "--checkpoint", str(tiny_checkpoint), "--format", "onnx", "--out", str(out)]) == 0
    session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == ["rgb"]
    assert [o.name for o in session.get_outputs()] == ["depth", "disparity"]
    depth, disp = session.run(None, {"rgb": frames.numpy()})
    ref_depth, ref_disp = _reference(tiny_checkpoint, frames)
    np.testing.assert_allclose(depth, ref_depth, rtol=1e-4)
    np.testing.assert_allclose(disp, ref_disp, rtol=1e-4)
    meta = export.read_metadata(out)
    assert meta["format"] == "onnx" and meta["height"] == HEIGHT


def test_export_at_another_size(tiny_checkpoint, tmp_path):
    out = tmp_path / "big.pt"
    export.export_model(tiny_checkpoint, "torchscript", out, height=64, width=128)
    depth, _ = _jit_load(out)(torch.rand(1, 3, 64, 128))
    assert depth.shape == (1, 1, 64, 128)


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--height", "50"], "multiples of 32"),
    ],
)
def test_bad_export_is_a_named_error_and_writes_nothing(tiny_checkpoint, tmp_path, args, needle, capsys):
    out = tmp_path / "m.pt"
    rc = cli.main(["export", "--checkpoint", str(tiny_checkpoint), "--format", "torchscript", "--out", str(out), *args])
    assert rc == cli.EXIT_ERROR and needle in capsys.readouterr().err
    assert not out.exists() and not list(tmp_path.glob(".*.tmp"))


def test_export_of_a_bad_checkpoint(tmp_path, capsys):
    bad = tmp_path / "last.pt"
    bad.write_bytes(b"")
    out = tmp_path / "m.onnx"
    rc = cli.main(["export", "--checkpoint", str(bad), "--format", "onnx", "--out", str(out)])
    assert rc == cli.EXIT_ERROR and "empty (0 bytes)" in capsys.readouterr().err
    assert not out.exists()
