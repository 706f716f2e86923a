"""The one training configuration object, its presets, and its command-line overrides.

A run is fully described by a :class:`TrainConfig`; ``sfmdepth train`` writes it to
``<run_dir>/config.json`` and every checkpoint carries a copy, so ``sfmdepth predict`` can rebuild
the network from the checkpoint alone.

Presets: ``presets.py`` (``PRESETS``, re-exported here).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

from .files import write_text_atomic
from .presets import PRESETS

# The depth net's encoder downsamples by 32 (docs/design.md "Networks"), so sizes must divide by it.
SIZE_MULTIPLE = 32
#: The one size cap of sfmdepth, pixels: decoded images and video frames, --height/--width of
#: train and export, and the size a checkpoint's config asks for. 16384 px a side and 2^26 px
#: (64 Mpx, 8192 x 8192) in all are far beyond any camera's frames that are trained on (KITTI:
#: 1242 x 375) and below what exhausts memory before a message could say why (a 32768^2 export
#: input alone is 12.9 GB of float32).
MAX_IMAGE_SIDE = 16384
MAX_IMAGE_PIXELS = 1 << 26
#: Upper bound of --num-workers: more DataLoader processes than this is a typo, not a machine.
MAX_NUM_WORKERS = 256
#: Seeds are numpy's and torch's: integers in [0, 2^32).
MAX_SEED = 2**32 - 1


def check_image_size(width: int, height: int, what: str) -> None:
    """Refuse an image size beyond the cap (:data:`MAX_IMAGE_SIDE`, :data:`MAX_IMAGE_PIXELS`).

    Args:
        width: pixels.
        height: pixels.
        what: what has that size, for the message (a file, an option, a checkpoint).

    Raises:
        ValueError: a side or the pixel count beyond the cap.
    """
    if width > MAX_IMAGE_SIDE or height > MAX_IMAGE_SIDE or width * height > MAX_IMAGE_PIXELS:
        raise ValueError(
            f"{what}: {width}x{height} (width x height) is beyond sfmdepth's size cap ({MAX_IMAGE_SIDE} px a side, "
            f"{MAX_IMAGE_PIXELS // (1 << 20)} Mpx in all); resize it first"
        )


def _check_types(cfg: Any) -> None:
    """Each field holds a value of its declared type (a config from JSON, a study variant, a
    hand-edited config.json): a string where a number belongs is named here, not by a comparison."""
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        kind = str(f.type)
        if kind.endswith(" | None"):
            if value is None:
                continue
            kind = kind[: -len(" | None")]
        ok = {
            "int": isinstance(value, int) and not isinstance(value, bool),
            "float": isinstance(value, (int, float)) and not isinstance(value, bool),
            "bool": isinstance(value, bool),
            "str": isinstance(value, str),
        }.get(kind)
        if kind.startswith("tuple"):
            ok = isinstance(value, (tuple, list)) and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in value
            )
        elif kind.startswith("dict"):
            ok = isinstance(value, dict)
        if ok is False:
            want = {"int": "an integer", "float": "a number", "bool": "true or false", "str": "a string"}.get(
                kind, kind
            )
            raise ValueError(f"{f.name} must be {want}; got {value!r}")


#: Options that change how fast a step runs, not what it computes (beyond float rounding; bf16 aside).
SPEED_GROUP = 'speed (docs/design.md "Speed")'
GROUPS = (
    "data",
    "model",
    "objective (the paper's switches)",
    "beyond the paper (docs/recipes.md)",
    "optimisation",
    SPEED_GROUP,
    "logging",
)


def _opt(
    default: Any,
    help: str,
    group: str,
    choices: tuple[str, ...] | None = None,
    flag: str | None = None,
    action: str | None = None,
    kind: type | None = None,
) -> Any:
    """A config field that carries its command-line option: help, group, choices, flag, type.

    ``flag`` defaults to ``--<name-with-dashes>``; ``action`` is ``store_true`` / ``store_false``
    for switches; ``kind`` is the argparse type (default: the type of ``default``).
    """
    meta = {"help": help, "group": group, "choices": choices, "flag": flag, "action": action, "kind": kind}
    return field(default=default, metadata=meta)


@dataclass
class TrainConfig:
    """Everything a training run depends on: one field per option, each carrying its help,
    choices and command-line flag (``sfmdepth train --help`` lists them; :func:`add_arguments`
    and :meth:`validate` read them from here, so an option is defined once).

    ``preset`` names the preset the run started from (informative); ``betas``, ``eps`` and
    ``extra`` have no flag.
    """

    preset: str = "paper"
    dataset: str = _opt(
        "kitti",
        "training data; cityscapes+kitti is the paper's CK",
        "data",
        choices=("kitti", "cityscapes", "cityscapes+kitti", "video"),
    )
    data: str = _opt("", "KITTI raw root (or video file/folder for --dataset video)", "data")
    split: str = _opt("", "training split file, lines '<date>/<drive> <frame> l|r'", "data")
    cityscapes_data: str = _opt("", "Cityscapes root (leftImg8bit_sequence + camera)", "data")
    intrinsics: str = _opt("", "intrinsics JSON (fx, fy, cx, cy) for --dataset video", "data")
    cache_dir: str = _opt("", "frame cache of `sfmdepth prepare` (KITTI; empty = decode the PNGs)", "data")
    height: int = _opt(128, "training height in pixels (multiple of 32)", "data")
    width: int = _opt(416, "training width in pixels (multiple of 32)", "data")
    augment: bool = _opt(
        True, "disable colour augmentation and flips", "data", flag="--no-augment", action="store_false"
    )
    flip: bool = _opt(
        True,
        "with augmentation: never mirror a sample (colour augmentation only; the colour draws are unchanged)",
        "data",
        flag="--no-flip",
        action="store_false",
    )
    num_workers: int = _opt(4, "DataLoader worker processes", "data")
    encoder: str = _opt(
        "resnet50",
        "depth encoder: resnet50 (paper), resnet18, or resnet18-w0.5 (resnet18 at half of every width, "
        "a quarter of its arithmetic; docs/design.md 'Networks')",
        "model",
        # models/depth.py's ENCODERS; a test holds the two lists equal (config imports no torch).
        choices=("resnet50", "resnet18", "resnet18-w0.5"),
    )
    width_mult: float = _opt(
        1.0, "channel multiplier of the depth decoder (and of the pose net unless --pose-width)", "model"
    )
    weights_path: str = _opt("", "local encoder weights file (nothing is downloaded)", "model")
    init: str = _opt(
        "",
        "start from this checkpoint's weights (its EMA depth and pose nets; new optimiser, step 0); "
        "its encoder and widths must be this run's",
        "model",
    )
    disp_head_init: str = _opt(
        "kaiming",
        "initial weights of the disparity heads: kaiming (like every decoder conv) "
        "or zero (the untrained net predicts a flat map)",
        "beyond the paper (docs/recipes.md)",
        choices=("kaiming", "zero"),
    )
    reduction: str = _opt(
        "min",
        "inverse-warp reduction over the two sources (min = the paper's best)",
        "objective (the paper's switches)",
        choices=("min", "avg"),
    )
    forward: bool = _opt(
        True,
        "drop the forward-warp (splatting) term",
        "objective (the paper's switches)",
        flag="--no-forward",
        action="store_false",
    )
    translation: bool = _opt(
        True,
        "drop the per-pixel translation field",
        "objective (the paper's switches)",
        flag="--no-translation",
        action="store_false",
    )
    z_temperature: float | None = _opt(
        None,
        "soft z-buffer temperature of the forward warp (none = the paper's g = 1; its code uses 4)",
        "objective (the paper's switches)",
        kind=float,
    )
    pose_width: float | None = _opt(
        None,
        "channel multiplier of the pose net (default: --width-mult)",
        "beyond the paper (docs/recipes.md)",
        kind=float,
    )
    pose_scale: float = _opt(
        0.01,
        "output factor of the pose head (the paper's 0.01; the translation heads keep 0.01)",
        "beyond the paper (docs/recipes.md)",
    )
    translation_warmup: int = _opt(
        0,
        "steps during which the translation field is held at zero (0 = from the start, the paper)",
        "beyond the paper (docs/recipes.md)",
    )
    tau_weight: float = _opt(
        1.0,
        "factor on the translation field's regularisers (1 = the paper's 0.01/2^s)",
        "beyond the paper (docs/recipes.md)",
    )
    tau_form: str = _opt(
        "multiplicative",
        "how the translation field moves a point: multiplicative (1+tau)*X (the paper) or additive X+tau",
        "beyond the paper (docs/recipes.md)",
        choices=("multiplicative", "additive"),
    )
    tau_sparsity: str = _opt(
        "l1",
        "sparsity penalty of the translation field: l1 mean|tau| (the paper) or sqrt (Li et al. 2020's L1/2-like)",
        "beyond the paper (docs/recipes.md)",
        choices=("l1", "sqrt"),
    )
    tau_smoothness: str = _opt(
        "paper",
        "smoothness penalty of the translation field: paper (second order) or group "
        "(total variation of each 3-vector: piecewise constant, one motion per object, Li et al. 2020)",
        "beyond the paper (docs/recipes.md)",
        choices=("paper", "group"),
    )
    tau_gate: bool = _opt(
        False,
        "use the translation field only where the rigid warp explains a pixel worse than no motion",
        "beyond the paper (docs/recipes.md)",
        action="store_true",
    )
    tau_gate_detach: bool = _opt(
        False,
        "with --tau-gate: no photometric gradient reaches the depth of gated pixels "
        "(a mover's depth is learned from appearance, not from its ambiguous motion)",
        "beyond the paper (docs/recipes.md)",
        action="store_true",
    )
    tau_gate_detach_both: bool = _opt(
        False,
        "with --tau-gate-detach: stop the depth gradient only where both neighbours' gates are on",
        "beyond the paper (docs/recipes.md)",
        action="store_true",
    )
    tau_gate_both: bool = _opt(
        False,
        "with --tau-gate: the field only where both neighbours' gates are on (and the depth gradient "
        "stopped there with --tau-gate-detach)",
        "beyond the paper (docs/recipes.md)",
        action="store_true",
    )
    loss_scales: int = _opt(
        3,
        "how many scales the objective sums, from the full one: 3 = full, 1/2 and 1/4 (the paper); "
        "1 = the full-resolution disparity only (each scale is warped at full size and costs the same)",
        "beyond the paper (docs/recipes.md)",
        choices=(1, 2, 3),
    )
    smooth_weight: float = _opt(
        1.0,
        "factor on the disparity smoothness (1 = the paper's 0.01/2^s)",
        "beyond the paper (docs/recipes.md)",
    )
    automask: bool = _opt(
        False,
        "monodepth2's auto-masking: the inverse term ignores pixels that the unwarped source explains better",
        "beyond the paper (docs/recipes.md)",
        action="store_true",
    )
    lr_schedule: str = _opt(
        "constant",
        "learning-rate schedule: constant (the paper) or cosine (from --lr down to lr/10 at the last step)",
        "beyond the paper (docs/recipes.md)",
        choices=("constant", "cosine"),
    )
    supervision: str = _opt(
        "photometric",
        "what trains the depth net: photometric (self-supervised, the paper) or depth = the true "
        "depth of each target frame with the scale-invariant log loss (a ceiling, not "
        "self-supervised; KITTI layout only; the pose net is not run)",
        "beyond the paper (docs/recipes.md)",
        choices=("photometric", "depth"),
    )
    steps: int = _opt(200_000, "total optimiser steps", "optimisation")
    batch_size: int = _opt(8, "samples per step per process", "optimisation")
    lr: float = _opt(1e-4, "NAdam learning rate", "optimisation")
    betas: tuple[float, float] = (0.9, 0.999)
    eps: float = 1e-8
    ema_decay: float = _opt(0.9997, "EMA decay of the exported weights", "optimisation")
    seed: int = _opt(8964, "seed of weights, data order and augmentation", "optimisation")
    device: str = _opt(
        "auto", "compute device (auto = CUDA when available)", "optimisation", choices=("auto", "cpu", "cuda")
    )
    channels_last: bool = _opt(
        False,
        "run the nets in channels-last memory layout (oneDNN/cuDNN's preferred layout; the same "
        "numbers within float rounding)",
        SPEED_GROUP,
        action="store_true",
    )
    amp: str = _opt(
        "off",
        "mixed precision of the nets: off (float32) or bf16 autocast around the depth and pose "
        "nets (CPU and CUDA); the objective's geometry and losses always run in float32",
        SPEED_GROUP,
        choices=("off", "bf16"),
    )
    compile: bool = _opt(
        False,
        "torch.compile the depth and pose nets (inductor; minutes of compilation before the first step)",
        SPEED_GROUP,
        action="store_true",
    )
    cudnn_benchmark: bool = _opt(
        False,
        "let cuDNN time its convolution algorithms at the first step (CUDA only; faster, not bitwise reproducible)",
        SPEED_GROUP,
        action="store_true",
    )
    checkpoint_every: int = _opt(5100, "steps between numbered checkpoints (last.pt is kept as well)", "logging")
    autosave_minutes: float = _opt(
        5.0,
        "also write last.pt after this many minutes without a checkpoint, so a "
        "SIGKILL or OOM loses at most that much work (0 = off)",
        "logging",
    )
    log_every: int = _opt(50, "steps between TensorBoard scalar logs", "logging")
    image_every: int = _opt(500, "steps between TensorBoard image logs (0 = never)", "logging")
    extra: dict[str, Any] = field(default_factory=dict)

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first inconsistent field."""
        _check_types(self)
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            values = value if isinstance(value, (tuple, list)) else (value,)
            if any(isinstance(v, float) and not math.isfinite(v) for v in values):
                raise ValueError(f"{f.name} must be a finite number; got {value}")
        if not self.lr > 0:
            raise ValueError(f"lr must be > 0; got {self.lr}")
        if not (self.eps > 0 and all(0.0 <= b < 1.0 for b in self.betas)):
            raise ValueError(f"betas must lie in [0, 1) and eps be > 0; got betas {self.betas}, eps {self.eps}")
        if self.autosave_minutes < 0:
            raise ValueError(f"autosave_minutes must be >= 0 (0 = off); got {self.autosave_minutes}")
        if not 0 <= self.num_workers <= MAX_NUM_WORKERS:
            raise ValueError(f"num_workers must be between 0 and {MAX_NUM_WORKERS}; got {self.num_workers}")
        if not 0 <= self.seed <= MAX_SEED:
            raise ValueError(f"seed must be between 0 and {MAX_SEED} (numpy's and torch's seeds); got {self.seed}")
        if self.image_every < 0:
            raise ValueError(f"image_every must be >= 0 (0 = never); got {self.image_every}")
        if self.height % SIZE_MULTIPLE or self.width % SIZE_MULTIPLE or self.height <= 0 or self.width <= 0:
            raise ValueError(
                f"height and width must be positive multiples of {SIZE_MULTIPLE} (the depth net "
                f"downsamples by {SIZE_MULTIPLE}); got {self.height}x{self.width}"
            )
        check_image_size(self.width, self.height, "the training size (--width, --height)")
        for f in dataclasses.fields(self):
            allowed = f.metadata.get("choices")
            if allowed and getattr(self, f.name) not in allowed:
                raise ValueError(f"{f.name} must be one of {allowed}; got {getattr(self, f.name)!r}")
        positive = ("batch_size", "steps", "checkpoint_every", "log_every")
        for name in positive:
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0; got {getattr(self, name)}")
        if not (0.0 <= self.ema_decay < 1.0):
            raise ValueError(f"ema_decay must be in [0, 1); got {self.ema_decay}")
        if self.z_temperature is not None and self.z_temperature <= 0:
            raise ValueError(f"z_temperature must be > 0; got {self.z_temperature}")
        if self.width_mult <= 0:
            raise ValueError(f"width_mult must be > 0; got {self.width_mult}")
        if self.pose_width is not None and not self.pose_width > 0:
            raise ValueError(f"pose_width must be > 0 (or None); got {self.pose_width}")
        if not self.pose_scale > 0:
            raise ValueError(f"pose_scale must be > 0; got {self.pose_scale}")
        if self.translation_warmup < 0:
            raise ValueError(f"translation_warmup must be >= 0; got {self.translation_warmup}")
        if self.tau_gate_detach and not self.tau_gate:
            raise ValueError("tau_gate_detach needs tau_gate")
        if self.tau_gate_detach_both and not self.tau_gate_detach:
            raise ValueError("tau_gate_detach_both needs tau_gate_detach")
        if self.tau_gate_both and not self.tau_gate:
            raise ValueError("tau_gate_both needs tau_gate")
        for name in ("tau_weight", "smooth_weight"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0; got {getattr(self, name)}")
        if self.supervision == "depth" and self.dataset != "kitti":
            raise ValueError(
                f"supervision='depth' needs dataset 'kitti' (the true depth is read from the KITTI "
                f"layout: depth_0x/ maps or velodyne scans); got dataset {self.dataset!r}"
            )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (tuples become lists)."""
        d = dataclasses.asdict(self)
        d["betas"] = list(self.betas)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "TrainConfig":
        """Inverse of :meth:`to_dict`; unknown keys are an error (a typo must not pass silently)."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown config keys {unknown}; known: {sorted(names)}")
        d = dict(d)
        if "betas" in d:
            d["betas"] = tuple(float(b) for b in d["betas"])
        return cls(**d)

    def save_json(self, path: str | os.PathLike) -> None:
        """Write the config as JSON, atomically."""
        write_text_atomic(Path(path), json.dumps(self.to_dict(), indent=2, sort_keys=True) + "\n")

    @classmethod
    def load_json(cls, path: str | os.PathLike) -> "TrainConfig":
        """Read a config written by :meth:`save_json`."""
        try:
            d = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"cannot read config {path}: {exc}") from exc
        return cls.from_dict(d)


def config_from_preset(name: str, **overrides: Any) -> TrainConfig:
    """The preset ``name`` with ``overrides`` applied, validated."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose from {sorted(PRESETS)}")
    cfg = TrainConfig(**{**PRESETS[name], "preset": name})
    cfg = dataclasses.replace(cfg, **overrides)
    cfg.validate()
    return cfg


def option_fields() -> list[dataclasses.Field]:
    """The :class:`TrainConfig` fields that have a command-line option, in declaration order."""
    return [f for f in dataclasses.fields(TrainConfig) if "group" in f.metadata]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the training options (preset + every override) to ``parser``, grouped by purpose.

    Every option comes from a :class:`TrainConfig` field's metadata; its default is ``None``
    (= not given), so the preset's value stands unless the option is on the command line.
    """
    parser.add_argument("--preset", default="paper", choices=sorted(PRESETS), help="starting configuration")
    parser.add_argument("--run-dir", required=True, help="folder for config.json, checkpoints, TensorBoard logs")
    parser.add_argument("--resume", action="store_true", help="continue exactly from <run-dir>/checkpoints/last.pt")
    groups = {name: parser.add_argument_group(name) for name in GROUPS}
    for f in option_fields():
        meta = f.metadata
        flag = meta["flag"] or "--" + f.name.replace("_", "-")
        kwargs: dict[str, Any] = {"dest": f.name, "default": None, "help": meta["help"]}
        if meta["action"]:
            kwargs["action"] = meta["action"]
        else:
            kwargs["type"] = meta["kind"] or type(f.default)
            if meta["choices"]:
                kwargs["choices"] = meta["choices"]
        groups[meta["group"]].add_argument(flag, **kwargs)


#: Config fields settable from the command line (derived from the fields' metadata).
OVERRIDE_KEYS = tuple(f.name for f in option_fields())


def overrides_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """The training options given on the command line (``None`` = not given)."""
    return {k: getattr(args, k) for k in OVERRIDE_KEYS if getattr(args, k, None) is not None}


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """Preset + the options given on the command line."""
    return config_from_preset(args.preset, **overrides_from_args(args))


def parse_value(text: str) -> Any:
    """A ``--set`` value: JSON (``false``, ``0.003``, ``null``, ``[0.9, 0.99]``), else the string."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def parse_overrides(
    items: Iterable[str], what: str = "--set", reserved: Iterable[str] = (), owner: str = "the command"
) -> dict[str, Any]:
    """``["lr=0.001", "forward=false"]`` -> ``{"lr": 0.001, "forward": False}``: keys are
    :class:`TrainConfig` fields (``-`` read as ``_``), each given once, none of ``reserved`` (the
    fields the calling command sets itself, e.g. the study's steps and seeds).

    Raises:
        ValueError: a malformed item, an unknown, reserved or repeated key (named).
    """
    known = {f.name for f in dataclasses.fields(TrainConfig)}
    reserved = tuple(reserved)
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip().replace("-", "_")
        if not sep or not key:
            raise ValueError(f"{what}: expected key=value, got {item!r}")
        if key not in known:
            raise ValueError(f"{what}: unknown config key {key!r}; known: {sorted(known)}")
        if key in reserved:
            raise ValueError(
                f"{what}: {key!r} is set by {owner} itself (one of {list(reserved)}); use its own option instead"
            )
        if key in out:
            raise ValueError(f"{what}: {key!r} is given twice ({item!r} after {key}={json.dumps(out[key])})")
        out[key] = parse_value(value.strip())
    return out
