"""The one training configuration object, its presets, and its command-line overrides.

A run is fully described by a :class:`TrainConfig`; ``sfmdepth train`` writes it to
``<run_dir>/config.json`` and every checkpoint carries a copy, so ``sfmdepth predict`` can rebuild
the network from the checkpoint alone.

Presets:

* ``paper`` — DESIGN.md "Training" / Luo (2019) §4: ResNet-50 encoder, 128×416, batch 8, NAdam
  lr 1e-4, betas (0.9, 0.999), eps 1e-8, EMA 0.9997, three scales, a checkpoint every 5100 steps.
* ``cpu-small`` — the same objective on a CPU budget: ResNet-18, decoder width 0.25, 64×224,
  batch 4, lr 5e-4 (short runs).
* ``cpu-recipe`` — ``cpu-small`` with the study's recipe (pose output factor 0.1, see
  ``docs/recipes.md``): what to train on a CPU.
* ``cpu-tiny`` — for tests and smoke runs: ResNet-18, width 0.125, 32×64, batch 2.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .files import write_text_atomic

# The depth net's encoder downsamples by 32 (DESIGN.md "Networks"), so sizes must divide by it.
SIZE_MULTIPLE = 32


@dataclass
class TrainConfig:
    """Everything a training run depends on.

    Attributes:
        preset: Name of the preset the run started from (informative).
        dataset: ``kitti``, ``cityscapes``, ``cityscapes+kitti`` (the paper's "CK") or ``video``.
        data: Root of the KITTI raw tree (or the video file/folder for ``video``).
        split: Training split file (monodepth2 format, ``<date>/<drive> <frame> l|r``).
        cityscapes_data: Root of Cityscapes (``leftImg8bit_sequence`` + ``camera``), for CK.
        intrinsics: Intrinsics JSON for ``video`` (``fx, fy, cx, cy``).
        cache_dir: Frame cache written by ``sfmdepth prepare`` (KITTI; empty = decode PNGs).
        height: Training image height in pixels (multiple of 32).
        width: Training image width in pixels (multiple of 32).
        encoder: ``resnet50`` (paper) or ``resnet18``.
        width_mult: Channel multiplier of the depth decoder and pose net.
        batch_size: Samples per step per process.
        lr: NAdam learning rate (constant).
        betas: NAdam betas.
        eps: NAdam epsilon.
        ema_decay: Decay of the exponential moving average of the weights.
        steps: Total optimiser steps of the run.
        checkpoint_every: Steps between numbered checkpoints (``last.pt`` is kept as well).
        log_every: Steps between TensorBoard scalar logs.
        image_every: Steps between TensorBoard image logs (0 = never).
        reduction: Inverse-warp reduction over sources, ``min`` (paper's best) or ``avg``.
        forward: Use the forward-warp (splatting) term.
        translation: Use the pose net's per-pixel translation field.
        z_temperature: Soft z-buffer temperature of the forward warp (None = the paper's g = 1).
        augment: Apply DESIGN.md's photometric augmentation and flips.
        pose_width: Channel multiplier of the pose net (None = ``width_mult``; beyond the paper).
        pose_scale: Output factor of the pose head (the paper's 0.01; beyond the paper when changed).
        translation_warmup: Steps during which the translation field is held at zero (beyond the
            paper; 0 = from the start, as the paper).
        tau_weight: Factor on the translation field's regularisers (smoothness and sparsity;
            1 = the paper's ``0.01 / 2^s``).
        automask: monodepth2's auto-masking: the inverse term ignores pixels whose error with the
            unwarped source is lower than with the warped one (beyond the paper).
        lr_schedule: ``constant`` (the paper) or ``cosine`` (from ``lr`` down to ``lr / 10`` at
            the last step; beyond the paper).
        seed: Seed of weights, data order and augmentation.
        num_workers: DataLoader worker processes.
        device: ``auto`` (CUDA when available), ``cpu`` or ``cuda``.
        weights_path: Optional local encoder weights file (nothing is downloaded).
    """

    preset: str = "paper"
    dataset: str = "kitti"
    data: str = ""
    split: str = ""
    cityscapes_data: str = ""
    intrinsics: str = ""
    cache_dir: str = ""
    height: int = 128
    width: int = 416
    encoder: str = "resnet50"
    width_mult: float = 1.0
    batch_size: int = 8
    lr: float = 1e-4
    betas: tuple[float, float] = (0.9, 0.999)
    eps: float = 1e-8
    ema_decay: float = 0.9997
    steps: int = 200_000
    checkpoint_every: int = 5100
    log_every: int = 50
    image_every: int = 500
    reduction: str = "min"
    forward: bool = True
    translation: bool = True
    z_temperature: float | None = None
    augment: bool = True
    pose_width: float | None = None
    pose_scale: float = 0.01
    translation_warmup: int = 0
    tau_weight: float = 1.0
    automask: bool = False
    lr_schedule: str = "constant"
    seed: int = 8964
    num_workers: int = 4
    device: str = "auto"
    weights_path: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first inconsistent field."""
        if self.height % SIZE_MULTIPLE or self.width % SIZE_MULTIPLE or self.height <= 0 or self.width <= 0:
            raise ValueError(
                f"height and width must be positive multiples of {SIZE_MULTIPLE} (the depth net "
                f"downsamples by {SIZE_MULTIPLE}); got {self.height}x{self.width}"
            )
        choices = {
            "dataset": ("kitti", "cityscapes", "cityscapes+kitti", "video"),
            "encoder": ("resnet50", "resnet18"),
            "reduction": ("min", "avg"),
            "device": ("auto", "cpu", "cuda"),
            "lr_schedule": ("constant", "cosine"),
        }
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {allowed}; got {getattr(self, name)!r}")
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
        if not self.tau_weight >= 0:
            raise ValueError(f"tau_weight must be >= 0; got {self.tau_weight}")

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


PRESETS: dict[str, dict[str, Any]] = {
    "paper": {},
    "cpu-small": dict(
        # 64x224, not 64x208: the width must divide by 32 (aspect 3.5 vs KITTI's 3.3).
        # lr 5e-4, not the paper's 1e-4: a CPU run has hundreds of steps, not 10^5. Measured on the
        # synthetic set (AbsRel after 100/200/300 steps): 1e-4 -> 0.78/0.96/0.83, 5e-4 -> 0.95/0.68/0.52.
        encoder="resnet18", width_mult=0.25, height=64, width=224, batch_size=4, lr=5e-4, checkpoint_every=500,
        log_every=10, image_every=100, num_workers=0, device="cpu",
    ),
    # cpu-small with the pose head's output factor 0.1 instead of the paper's 0.01 (docs/recipes.md;
    # the study behind it: README "Which preset").
    "cpu-recipe": dict(
        encoder="resnet18", width_mult=0.25, height=64, width=224, batch_size=4, lr=5e-4, checkpoint_every=500,
        log_every=10, image_every=100, num_workers=0, device="cpu", pose_scale=0.1,
    ),
    "cpu-tiny": dict(
        encoder="resnet18", width_mult=0.125, height=32, width=64, batch_size=2, checkpoint_every=50,
        log_every=5, image_every=0, num_workers=0, device="cpu",
    ),
}


def config_from_preset(name: str, **overrides: Any) -> TrainConfig:
    """The preset ``name`` with ``overrides`` applied, validated."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose from {sorted(PRESETS)}")
    cfg = TrainConfig(**{**PRESETS[name], "preset": name})
    cfg = dataclasses.replace(cfg, **overrides)
    cfg.validate()
    return cfg


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the training options (preset + every override) to ``parser``, grouped by purpose."""
    parser.add_argument("--preset", default="paper", choices=sorted(PRESETS), help="starting configuration")
    parser.add_argument("--run-dir", required=True, help="folder for config.json, checkpoints, TensorBoard logs")
    parser.add_argument("--resume", action="store_true", help="continue exactly from <run-dir>/checkpoints/last.pt")

    g = parser.add_argument_group("data")
    g.add_argument("--dataset", choices=("kitti", "cityscapes", "cityscapes+kitti", "video"),
                   help="training data; cityscapes+kitti is the paper's CK")
    g.add_argument("--data", help="KITTI raw root (or video file/folder for --dataset video)")
    g.add_argument("--split", help="training split file, lines '<date>/<drive> <frame> l|r'")
    g.add_argument("--cityscapes-data", help="Cityscapes root (leftImg8bit_sequence + camera)")
    g.add_argument("--intrinsics", help="intrinsics JSON for --dataset video")
    g.add_argument("--cache-dir", help="frame cache of `sfmdepth prepare` (KITTI)")
    g.add_argument("--height", type=int, help="training height in pixels (multiple of 32)")
    g.add_argument("--width", type=int, help="training width in pixels (multiple of 32)")
    g.add_argument("--no-augment", dest="augment", action="store_false", default=None,
                   help="disable colour augmentation and flips")
    g.add_argument("--num-workers", type=int, help="DataLoader worker processes")

    g = parser.add_argument_group("model")
    g.add_argument("--encoder", choices=("resnet50", "resnet18"), help="depth encoder")
    g.add_argument("--width-mult", type=float, help="channel multiplier of decoder and pose net")
    g.add_argument("--weights-path", help="local encoder weights file (nothing is downloaded)")

    g = parser.add_argument_group("objective (the paper's switches)")
    g.add_argument("--reduction", choices=("min", "avg"), help="inverse-warp reduction over sources")
    g.add_argument("--no-forward", dest="forward", action="store_false", default=None,
                   help="drop the forward-warp (splatting) term")
    g.add_argument("--no-translation", dest="translation", action="store_false", default=None,
                   help="drop the per-pixel translation field")
    g.add_argument("--z-temperature", type=float, help="soft z-buffer temperature of the forward warp")

    g = parser.add_argument_group("beyond the paper (see README 'Recipes')")
    g.add_argument("--pose-width", type=float, help="channel multiplier of the pose net (default: --width-mult)")
    g.add_argument("--pose-scale", type=float, help="output factor of the pose head (paper 0.01)")
    g.add_argument("--translation-warmup", type=int, help="steps with the translation field held at zero")
    g.add_argument("--tau-weight", type=float, help="factor on the translation field's regularisers (paper 1)")
    g.add_argument("--automask", action="store_true", default=None,
                   help="monodepth2's auto-masking of pixels the unwarped source explains better")
    g.add_argument("--lr-schedule", choices=("constant", "cosine"), help="learning-rate schedule")

    g = parser.add_argument_group("optimisation")
    g.add_argument("--steps", type=int, help="total optimiser steps")
    g.add_argument("--batch-size", type=int, help="samples per step per process")
    g.add_argument("--lr", type=float, help="NAdam learning rate")
    g.add_argument("--ema-decay", type=float, help="EMA decay of the exported weights")
    g.add_argument("--seed", type=int, help="seed of weights, data order and augmentation")
    g.add_argument("--device", choices=("auto", "cpu", "cuda"), help="compute device")

    g = parser.add_argument_group("logging")
    g.add_argument("--checkpoint-every", type=int, help="steps between numbered checkpoints")
    g.add_argument("--log-every", type=int, help="steps between scalar logs")
    g.add_argument("--image-every", type=int, help="steps between image logs (0 = never)")


_OVERRIDE_KEYS = (
    "dataset", "data", "split", "cityscapes_data", "intrinsics", "cache_dir", "height", "width", "augment", "num_workers",
    "encoder", "width_mult", "weights_path", "reduction", "forward", "translation", "z_temperature", "steps",
    "pose_width", "pose_scale", "translation_warmup", "tau_weight", "automask", "lr_schedule",
    "batch_size", "lr", "ema_decay", "seed", "device", "checkpoint_every", "log_every", "image_every",
)


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """Preset + the options given on the command line (``None`` = not given)."""
    overrides = {k: getattr(args, k) for k in _OVERRIDE_KEYS if getattr(args, k, None) is not None}
    return config_from_preset(args.preset, **overrides)
