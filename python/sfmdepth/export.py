"""``sfmdepth export``: the depth net of a checkpoint as a TorchScript or ONNX model.

The exported model takes an RGB batch ``(B, 3, H, W)``, float32 in [0, 1], and returns
``(depth, disparity)``, each ``(B, 1, H, W)``: ``depth`` is the prediction fusion of
``sfmdepth predict`` (the mean over scales of the upsampled normalised depths, docs/design.md
"Prediction"), up to an unknown scale; ``disparity = 1 / depth``. The weights are the EMA weights
(``--raw-weights`` for the raw ones). The batch dimension is dynamic; height and width are fixed
at the export size (default: the training size; multiples of 32), recorded in the file with the
training size, preset, scale note and the project's commit:

* ONNX: ``metadata_props`` of the model (``onnx.load(f).metadata_props``), key ``sfmdepth``;
* TorchScript: the extra file ``sfmdepth.json`` (``torch.jit.load(f, _extra_files={...})``).

Files are written atomically; a bad checkpoint or size is a named error and writes nothing.
"""

from __future__ import annotations

import io
import json
import os
import warnings
from pathlib import Path
from typing import Any, Optional

import torch

from .config import check_image_size
from .files import write_atomic
from .models.depth import STRIDE
from .models.fusion import fuse
from .predict import load_depth_model
from .version import git_commit

FORMATS = ("onnx", "torchscript")
#: ONNX opset of the export (onnxruntime ≥ 1.16 runs it).
ONNX_OPSET = 17
METADATA_KEY = "sfmdepth"


class ExportedDepth(torch.nn.Module):
    """RGB in [0, 1] → (fused depth up to scale, disparity = 1 / depth), at the input's size."""

    def __init__(self, depth_net: torch.nn.Module) -> None:
        super().__init__()
        self.depth_net = depth_net

    def forward(self, rgb: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        depth = fuse(self.depth_net(rgb), rgb.shape[-2], rgb.shape[-1])
        return depth, 1.0 / depth


def export_model(
    checkpoint: str | os.PathLike,
    fmt: str,
    out: str | os.PathLike,
    height: Optional[int] = None,
    width: Optional[int] = None,
    raw_weights: bool = False,
) -> dict[str, Any]:
    """Export the depth net of ``checkpoint`` to ``out`` as ``fmt`` (``onnx`` or ``torchscript``).

    Returns:
        The metadata written into the file.

    Raises:
        FileNotFoundError, ValueError: a missing or bad checkpoint, format or size (nothing written).
    """
    if fmt not in FORMATS:
        raise ValueError(f"export format must be one of {FORMATS}, got {fmt!r}")
    net, cfg = load_depth_model(checkpoint, "cpu", use_ema=not raw_weights)
    h = cfg.height if height is None else int(height)
    w = cfg.width if width is None else int(width)
    if h <= 0 or w <= 0 or h % STRIDE or w % STRIDE:
        raise ValueError(
            f"export size must be positive multiples of {STRIDE} (the depth net downsamples by {STRIDE}); got {h}x{w}"
        )
    check_image_size(w, h, "export size (--width, --height)")
    model = ExportedDepth(net).eval().requires_grad_(False)
    meta = {
        "format": fmt,
        "inputs": {"rgb": f"(B, 3, {h}, {w}) float32 RGB in [0, 1]; B is dynamic"},
        "outputs": {
            "depth": f"(B, 1, {h}, {w}) float32, up to scale (median-scale to metres)",
            "disparity": f"(B, 1, {h}, {w}) float32 = 1 / depth",
        },
        "height": h,
        "width": w,
        "training_size": [cfg.height, cfg.width],
        "preset": cfg.preset,
        "encoder": cfg.encoder,
        "width_mult": cfg.width_mult,
        "weights": "raw" if raw_weights else "ema",
        "checkpoint": str(Path(checkpoint).name),
        "commit": git_commit(),
    }
    example = torch.rand(1, 3, h, w, generator=torch.Generator().manual_seed(0))
    buf = io.BytesIO()
    with torch.no_grad():
        if fmt == "torchscript":
            with warnings.catch_warnings():
                # torch marks TorchScript deprecated in favour of torch.export; it is still what
                # C++ (libtorch) and mobile runtimes load, which is why users ask for it.
                warnings.simplefilter("ignore", FutureWarning)
                # The shape checks read sizes as Python ints (comparisons only); the test holds the
                # traced model to the eager one at another batch size.
                warnings.simplefilter("ignore", torch.jit.TracerWarning)
                traced = torch.jit.trace(model, (example,), check_trace=False)
                torch.jit.save(traced, buf, _extra_files={"sfmdepth.json": json.dumps(meta)})
        else:
            _export_onnx(model, example, buf, meta)
    data = buf.getvalue()
    write_atomic(Path(out), lambda f: f.write(data))
    return meta


def _export_onnx(model: torch.nn.Module, example: torch.Tensor, buf: io.BytesIO, meta: dict[str, Any]) -> None:
    try:
        import onnx  # the optional 'export' extra: only the ONNX format needs it
    except ImportError:
        raise ValueError(
            "ONNX export needs the optional dependencies: pip install '.[export]' (onnx and onnxruntime)"
        ) from None
    raw = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the legacy exporter's deprecation notice
        torch.onnx.export(
            model,
            (example,),
            raw,
            dynamo=False,
            opset_version=ONNX_OPSET,
            input_names=["rgb"],
            output_names=["depth", "disparity"],
            dynamic_axes={"rgb": {0: "batch"}, "depth": {0: "batch"}, "disparity": {0: "batch"}},
        )
    proto = onnx.load_from_string(raw.getvalue())
    entry = proto.metadata_props.add()
    entry.key, entry.value = METADATA_KEY, json.dumps(meta)
    proto.producer_name = "sfmdepth"
    onnx.checker.check_model(proto)
    buf.write(proto.SerializeToString())


def read_metadata(path: str | os.PathLike) -> dict[str, Any]:
    """The metadata of an exported file (either format)."""
    path = Path(path)
    if path.suffix == ".onnx":
        import onnx  # the optional extra, as above

        props = {p.key: p.value for p in onnx.load(str(path), load_external_data=False).metadata_props}
        if METADATA_KEY not in props:
            raise ValueError(f"{path} has no {METADATA_KEY} metadata (not exported by sfmdepth)")
        return json.loads(props[METADATA_KEY])
    extra = {"sfmdepth.json": ""}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # TorchScript's deprecation notice
        torch.jit.load(str(path), map_location="cpu", _extra_files=extra)
    if not extra["sfmdepth.json"]:
        raise ValueError(f"{path} has no sfmdepth.json (not exported by sfmdepth)")
    return json.loads(extra["sfmdepth.json"])
