"""Training: the :class:`Trainer` (one step = predict_depth -> predict_poses -> compute_losses -> log).

With ``supervision="depth"`` (the supervised ceiling, docs/recipes.md) a step is predict_depth ->
compute_supervised_losses -> log: the pose net is neither run nor trained (it stays in the
checkpoint, so prediction and export work unchanged) and no photometric term is computed.

The maths lives elsewhere (``sfmdepth.losses.objective``, ``sfmdepth.models``); this module owns the
loop around it: data order, NAdam, the EMA of the weights (what is evaluated and exported),
atomic checkpoints with everything needed to resume exactly, TensorBoard, signals and
``torchrun`` / DistributedDataParallel.

Exact resume. A checkpoint stores model, EMA, optimiser, step, the global torch / numpy / Python
RNG states and the data position (epoch, batch within the epoch). The data order is a pure
function of (seed, epoch) — :class:`ResumableSampler` is torch's ``DistributedSampler`` plus a
start offset — and the DataLoader gets its own generator seeded from (seed, epoch), so creating
an iterator mid-epoch consumes no global randomness. The datasets derive their augmentation from
(seed, epoch, index) (see ``sfmdepth.data``), so N steps + resume M steps equals N + M steps.

EMA. ``ema = d·ema + (1 − d)·w`` after every optimiser step with
``d = min(ema_decay, (1 + step) / (10 + step))`` — TensorFlow's ``ExponentialMovingAverage``
with ``num_updates``. For the paper's 0.9997 the warm-up ends after 33 k steps, long before its
best checkpoints (357 k–908 k), so it only matters for short runs, where a fixed 0.9997 would
leave the exported model equal to its random initialisation. BatchNorm buffers are copied from
the live model (they are statistics, not weights).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import math
import os
import random
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
import torch
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader, Dataset, DistributedSampler

from .checkpoint import (  # noqa: F401 (re-exported: the run folder's names)
    CHECKPOINT_DIR,
    CHECKPOINT_FORMAT,
    LAST_CHECKPOINT,
    CheckpointError,
    config_of,
    existing_checkpoints,
    load_checkpoint_file,
    load_weights,
    save_checkpoint_file,
)
from .config import TrainConfig
from .data import build_dataset  # noqa: F401 (re-exported)
from .distributed import DistInfo, resolve_device, setup_distributed, teardown_distributed  # noqa: F401 (DistInfo re-exported)
from .files import lock_folder, new_folder_removed_if_left_empty, remove_stale_temps
from .geometry import forward_warp, inverse_warp, mean_normalize, pose_vec_to_mat
from .losses import objective, supervised_objective
from .models import depth_net_for, pose_net_for, pose_width
from .viz import colormap_disparity

# Exit codes of an interrupted run: the shell's 128 + signal number convention.
EXIT_SIGNAL_BASE = 128


class NonFiniteLossError(RuntimeError):
    """A loss term became NaN or infinite; names the step and the term."""

    def __init__(self, step: int, term: str, value: float) -> None:
        super().__init__(f"non-finite loss at step {step}: term {term!r} = {value}")
        self.step = step
        self.term = term
        self.value = value


class ResumableSampler(DistributedSampler):
    """``DistributedSampler`` (shuffled by seed + epoch, drop_last) that can start mid-epoch.

    Args:
        dataset: The training set.
        num_replicas: World size (1 without distributed training).
        rank: This process's rank.
        seed: Shuffling seed (the epoch is added, as in ``DistributedSampler``).
    """

    def __init__(self, dataset: Dataset, num_replicas: int, rank: int, seed: int) -> None:
        super().__init__(dataset, num_replicas=num_replicas, rank=rank, shuffle=True, seed=seed, drop_last=True)
        self.start_index = 0

    def set_position(self, epoch: int, start_index: int) -> None:
        """Start the next iteration at sample ``start_index`` of epoch ``epoch`` (this rank's share)."""
        self.set_epoch(epoch)
        self.start_index = start_index

    def __iter__(self) -> Iterator[int]:
        indices = list(super().__iter__())
        return iter(indices[self.start_index :])

    def __len__(self) -> int:
        return self.num_samples - self.start_index


def build_nets(cfg: TrainConfig) -> tuple[torch.nn.Module, torch.nn.Module]:
    """Fresh (DepthNet, PoseNet) for ``cfg``; the weights depend only on ``cfg.seed``."""

    torch.manual_seed(cfg.seed)
    depth_net = depth_net_for(cfg, encoder_weights=True)
    return depth_net, pose_net_for(cfg)


def learning_rate(cfg: TrainConfig, step: int) -> float:
    """The learning rate of optimiser step ``step + 1`` (0-based ``step``).

    ``constant``: ``cfg.lr`` (the paper). ``cosine``: ``lr_min + (lr − lr_min)(1 + cos(π·step/steps))/2``
    with ``lr_min = lr / 10``, so the last steps refine at a tenth of the rate.
    """
    if cfg.lr_schedule == "constant":
        return cfg.lr
    lr_min = cfg.lr / 10.0
    progress = min(step, cfg.steps) / cfg.steps
    return lr_min + (cfg.lr - lr_min) * 0.5 * (1.0 + math.cos(math.pi * progress))


def _unwrap(module: torch.nn.Module) -> torch.nn.Module:
    return module.module if isinstance(module, DistributedDataParallel) else module


def _rng_state() -> dict[str, Any]:
    # Stored as tensors and plain Python values so torch.load(weights_only=True) can read them.
    np_name, np_keys, np_pos, np_has_gauss, np_gauss = np.random.get_state()
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy": [np_name, torch.from_numpy(np_keys.astype(np.int64)), int(np_pos), int(np_has_gauss), float(np_gauss)],
        "python": random.getstate(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    name, keys, pos, has_gauss, gauss = state["numpy"]
    np.random.set_state((name, keys.numpy().astype(np.uint32), pos, has_gauss, gauss))
    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


class Trainer:
    """Self-supervised training of DepthNet + PoseNet with the objective of docs/design.md (or, with
    ``cfg.supervision == "depth"``, of DepthNet alone on the true depth: the supervised ceiling).

    Args:
        cfg: The run's configuration (validated here).
        run_dir: Folder for ``config.json``, ``checkpoints/`` and ``tb/`` (TensorBoard).
        dataset: Training set; built from ``cfg`` when None. Its samples follow the schema of
            ``sfmdepth.data`` (``img_tgt (3, H, W)``, ``img_srcs (2, 3, H, W)``, ``K (3, 3)``;
            ``depth_gt (1, H, W)`` too for ``supervision="depth"``).
        progress: Show a tqdm bar (main process only).
    """

    def __init__(
        self, cfg: TrainConfig, run_dir: str | os.PathLike, dataset: Dataset | None = None, progress: bool = True
    ) -> None:
        cfg.validate()
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.info = setup_distributed(
            "cuda" if (cfg.device == "cuda" or (cfg.device == "auto" and torch.cuda.is_available())) else "cpu"
        )
        self.device = resolve_device(cfg.device, self.info.local_rank)
        self.dataset = dataset if dataset is not None else build_dataset(cfg)
        self.progress = progress

        depth_net, pose_net = build_nets(cfg)
        self.depth_net = depth_net.to(self.device)
        self.pose_net = pose_net.to(self.device)
        self.ema_depth = copy.deepcopy(self.depth_net).requires_grad_(False).eval()
        self.ema_pose = copy.deepcopy(self.pose_net).requires_grad_(False).eval()
        if cfg.channels_last:
            self.depth_net.to(memory_format=torch.channels_last)
            self.pose_net.to(memory_format=torch.channels_last)
        if self.device.type == "cuda":
            torch.backends.cudnn.benchmark = cfg.cudnn_benchmark
        params = list(self.depth_net.parameters()) + list(self.pose_net.parameters())
        # foreach: one fused update over all tensors instead of a Python loop (same arithmetic).
        self.optimizer = torch.optim.NAdam(params, lr=cfg.lr, betas=tuple(cfg.betas), eps=cfg.eps, foreach=True)
        if self.info.world_size > 1:
            ids = [self.device.index] if self.device.type == "cuda" else None
            if self.device.type == "cuda":
                # One batch over all GPUs, as on one GPU; CPU (gloo tests) keeps per-replica
                # BN statistics (DDP broadcasts rank 0's buffers at every forward).
                self.depth_net = torch.nn.SyncBatchNorm.convert_sync_batchnorm(self.depth_net)
            self.depth_net = DistributedDataParallel(self.depth_net, device_ids=ids)
            # Without the translation term the pose net's translation decoder gets no gradient.
            self.pose_net = DistributedDataParallel(
                self.pose_net, device_ids=ids, find_unused_parameters=not cfg.translation
            )

        # The callables that run the nets (compiled when asked); the modules themselves stay as
        # they are, so state dicts, the EMA and DDP see the same parameters and key names.
        self._run_depth_net = torch.compile(self.depth_net) if cfg.compile else self.depth_net
        self._run_pose_net = torch.compile(self.pose_net) if cfg.compile else self.pose_net

        self.sampler = ResumableSampler(self.dataset, self.info.world_size, self.info.rank, cfg.seed)
        self.batches_per_epoch = len(self.sampler) // cfg.batch_size
        if self.batches_per_epoch == 0:
            raise ValueError(
                f"the training set has {len(self.dataset)} samples, fewer than one batch of "
                f"{cfg.batch_size} per process ({self.info.world_size} processes)"
            )
        self.step = 0
        self.epoch = 0
        self.batch_in_epoch = 0
        self._stop_signal: int | None = None
        self._writer = None

    # ----------------------------------------------------------------- pipeline stages
    def predict_depth(self, batch: dict[str, torch.Tensor]) -> list[torch.Tensor]:
        """Disparities ``[(B, 1, H, W), (B, 1, H/2, W/2), (B, 1, H/4, W/4)]`` of the target frames."""
        with self._autocast():
            return self._run_depth_net(self._layout(batch["img_tgt"]))

    def predict_poses(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, list[torch.Tensor] | None]:
        """Pose vectors ``(B, 2, 6)`` (``T_src_tgt`` for [t-1, t+1]) and translation fields or None."""
        with self._autocast():
            poses, taus = self._run_pose_net(batch["img_tgt"], batch["img_srcs"])
        if not self.cfg.translation:
            return poses, None
        if self.step < self.cfg.translation_warmup:
            # Held at zero (X stays X) while the depth net learns the static scene; the graph keeps
            # its shape, so DDP sees every parameter.
            taus = [t * 0.0 for t in taus]
        return poses, taus

    def compute_losses(
        self,
        batch: dict[str, torch.Tensor],
        disps: list[torch.Tensor],
        poses: torch.Tensor,
        taus: list[torch.Tensor] | None,
    ) -> dict[str, torch.Tensor]:
        """The objective of docs/design.md with the run's switches; raises on a non-finite term."""

        losses = objective(
            batch["img_tgt"],
            batch["img_srcs"],
            disps,
            poses,
            taus,
            batch["K"],
            reduction=self.cfg.reduction,
            forward=self.cfg.forward,
            z_temperature=self.cfg.z_temperature,
            automask=self.cfg.automask,
            tau_weight=self.cfg.tau_weight,
            smooth_weight=self.cfg.smooth_weight,
            tau_form=self.cfg.tau_form,
            tau_sparsity=self.cfg.tau_sparsity,
            tau_smoothness=self.cfg.tau_smoothness,
            tau_gate=self.cfg.tau_gate,
            tau_gate_detach=self.cfg.tau_gate_detach,
        )
        self._check_finite(losses)
        return losses

    def compute_supervised_losses(
        self, batch: dict[str, torch.Tensor], disps: list[torch.Tensor]
    ) -> dict[str, torch.Tensor]:
        """The supervised ceiling: ``supervised_objective`` (scale-invariant log loss of every
        scale's depth against ``batch["depth_gt"]``); raises on a non-finite term."""

        if "depth_gt" not in batch:
            raise ValueError(
                "supervision='depth' needs batches with 'depth_gt' (the true depth of each target "
                "frame: KittiRawDataset(..., depth_gt=True), which build_dataset makes for it)"
            )
        losses = supervised_objective(disps, batch["depth_gt"])
        self._check_finite(losses)
        return losses

    def _check_finite(self, losses: dict[str, torch.Tensor]) -> None:
        values = {name: float(v.detach()) for name, v in losses.items()}
        # Per-scale terms first: the message should name the most specific culprit.
        for name in sorted(values, key=lambda n: ("/" not in n, n)):
            if not math.isfinite(values[name]):
                raise NonFiniteLossError(self.step + 1, name, values[name])

    def log(
        self,
        losses: dict[str, torch.Tensor],
        batch: dict[str, torch.Tensor],
        disps: list[torch.Tensor],
        poses: torch.Tensor | None,
        taus: list[torch.Tensor] | None,
    ) -> None:
        """TensorBoard: every loss term; every ``image_every`` steps disparity and warped/splatted
        images (disparity only without poses: the supervised ceiling)."""
        if not self.info.is_main:
            return
        if self._writer is None:
            # Here, not at the top: tensorboard's import costs a second and only a logging run needs it.
            from torch.utils.tensorboard import SummaryWriter

            self._writer = SummaryWriter(str(self.run_dir / "tb"))
        if self.step % self.cfg.log_every == 0:
            for name, value in losses.items():
                self._writer.add_scalar(f"loss/{name}", float(value), self.step)
        if self.cfg.image_every and self.step % self.cfg.image_every == 0:
            self._log_images(batch, disps, poses, taus)

    @torch.no_grad()
    def _log_images(
        self,
        batch: dict[str, torch.Tensor],
        disps: list[torch.Tensor],
        poses: torch.Tensor | None,
        taus: list[torch.Tensor] | None,
    ) -> None:
        w = self._writer
        disps = [d.detach() for d in disps]
        for s, disp in enumerate(disps):
            w.add_image(f"disp/{s}", colormap_disparity(disp[0, 0]), self.step)
        if poses is None:
            return
        poses = poses.detach()
        taus = [t.detach() for t in taus] if taus is not None else None
        # Scale 0, source t-1, first sample: the images the inverse and forward terms compare.
        disp0 = disps[0][:1].float()
        depth_tgt = 1.0 / mean_normalize(disp0)
        T_src_tgt = pose_vec_to_mat(poses[:1, 0].float())
        tau = taus[0][:1, 0:3].float() if taus is not None else None
        img_tgt, img_src, K = batch["img_tgt"][:1], batch["img_srcs"][:1, 0], batch["K"][:1]
        warped, valid = inverse_warp(img_src, depth_tgt, T_src_tgt, K, tau, self.cfg.tau_form)
        splat, weight = forward_warp(img_tgt, depth_tgt, T_src_tgt, K, tau, self.cfg.z_temperature, self.cfg.tau_form)
        w.add_image("img/tgt", img_tgt[0].clamp(0, 1), self.step)
        w.add_image("img/src_prev", img_src[0].clamp(0, 1), self.step)
        w.add_image("img/inverse_warped_prev", (warped[0] * valid[0]).clamp(0, 1), self.step)
        w.add_image("img/forward_splatted_tgt_into_prev", splat[0].clamp(0, 1), self.step)

    def _autocast(self) -> torch.autocast:
        """bf16 autocast around the nets when ``cfg.amp == "bf16"`` (the objective disables it
        again for its geometry and losses: ``geometry.checks.full_precision``)."""
        return torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.cfg.amp == "bf16")

    def _layout(self, img: torch.Tensor) -> torch.Tensor:
        return img.contiguous(memory_format=torch.channels_last) if self.cfg.channels_last else img

    # ----------------------------------------------------------------- one step
    def train_step(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """One optimiser step on ``batch`` followed by the EMA update; returns the loss terms."""
        self.depth_net.train()
        self.pose_net.train()
        batch = {k: v.to(self.device, non_blocking=True) if torch.is_tensor(v) else v for k, v in batch.items()}
        disps = self.predict_depth(batch)
        if self.cfg.supervision == "depth":
            poses, taus = None, None
            losses = self.compute_supervised_losses(batch, disps)
        else:
            poses, taus = self.predict_poses(batch)
            losses = self.compute_losses(batch, disps, poses, taus)
        self.optimizer.zero_grad(set_to_none=True)
        for group in self.optimizer.param_groups:
            group["lr"] = learning_rate(self.cfg, self.step)
        losses["total"].backward()
        self.optimizer.step()
        self.step += 1
        self.update_ema()
        losses = {name: value.detach() for name, value in losses.items()}
        self.log(losses, batch, disps, poses, taus)
        return losses

    @torch.no_grad()
    def update_ema(self) -> None:
        """``ema = d·ema + (1 − d)·w`` with TF's warm-up ``d = min(decay, (1 + n) / (10 + n))``."""
        decay = min(self.cfg.ema_decay, (1.0 + self.step) / (10.0 + self.step))
        for live, ema in ((_unwrap(self.depth_net), self.ema_depth), (_unwrap(self.pose_net), self.ema_pose)):
            ema_params = list(ema.parameters())
            torch._foreach_mul_(ema_params, decay)
            torch._foreach_add_(ema_params, [p.detach() for p in live.parameters()], alpha=1.0 - decay)
            ema_buffers = list(ema.buffers())
            if ema_buffers:  # the pose net has no BN
                torch._foreach_copy_(ema_buffers, list(live.buffers()))

    # ----------------------------------------------------------------- checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Everything :meth:`load_state_dict` needs to continue exactly."""
        return {
            "format": CHECKPOINT_FORMAT,
            "config": self.cfg.to_dict(),
            "step": self.step,
            "epoch": self.epoch,
            "batch_in_epoch": self.batch_in_epoch,
            "world_size": self.info.world_size,
            "depth_net": _unwrap(self.depth_net).state_dict(),
            "pose_net": _unwrap(self.pose_net).state_dict(),
            "ema_depth": self.ema_depth.state_dict(),
            "ema_pose": self.ema_pose.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "rng": _rng_state(),
        }

    def load_state_dict(self, ckpt: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict` (the run's shape must match: model, batch, world size)."""
        saved = TrainConfig.from_dict(ckpt["config"])
        for name in ("encoder", "width_mult", "height", "width", "batch_size", "seed", "translation", "supervision"):
            if getattr(saved, name) != getattr(self.cfg, name):
                raise ValueError(
                    f"cannot resume: checkpoint has {name}={getattr(saved, name)!r}, "
                    f"this run has {getattr(self.cfg, name)!r}"
                )
        if ckpt["world_size"] != self.info.world_size:
            raise ValueError(
                f"cannot resume exactly: checkpoint was written by {ckpt['world_size']} processes, "
                f"this run has {self.info.world_size}"
            )
        _unwrap(self.depth_net).load_state_dict(ckpt["depth_net"])
        _unwrap(self.pose_net).load_state_dict(ckpt["pose_net"])
        self.ema_depth.load_state_dict(ckpt["ema_depth"])
        self.ema_pose.load_state_dict(ckpt["ema_pose"])
        self.optimizer.load_state_dict(ckpt["optimizer"])
        self.step, self.epoch, self.batch_in_epoch = ckpt["step"], ckpt["epoch"], ckpt["batch_in_epoch"]
        _set_rng_state(ckpt["rng"])

    def save_checkpoint(self, name: str | None = None) -> Path | None:
        """Write ``checkpoints/<name>`` atomically (main process only); returns its path."""
        if not self.info.is_main:
            return None
        path = self.run_dir / CHECKPOINT_DIR / (name or f"step_{self.step:07d}.pt")
        save_checkpoint_file(self.state_dict(), path)
        self._last_save = time.monotonic()
        return path

    def remove_stale_temps(self) -> None:
        """Delete the temporary files that a killed run left in ``checkpoints/`` (main process)."""

        if self.info.is_main:
            removed = remove_stale_temps(self.run_dir / CHECKPOINT_DIR)
            if removed:
                print(
                    f"sfmdepth train: removed {len(removed)} temporary files of an interrupted write "
                    f"({removed[0].name} …)",
                    file=sys.stderr,
                )

    def resume(self) -> None:
        """Load ``<run_dir>/checkpoints/last.pt``."""
        self.load_state_dict(load_checkpoint_file(self.run_dir / CHECKPOINT_DIR / LAST_CHECKPOINT, "cpu"))

    def init_from(self, path: str | os.PathLike) -> None:
        """Start from another run's weights (``--init``): its EMA depth and pose nets (the exported
        model) become this run's live and EMA weights; the optimiser, step and data position stay
        fresh. The two runs must have one architecture (encoder, decoder and pose widths).

        Raises:
            FileNotFoundError: no such checkpoint.
            CheckpointError: a damaged or foreign file, or a checkpoint of another architecture
                (the differing option is named).
        """

        ckpt = load_checkpoint_file(path, "cpu")
        src = config_of(ckpt, path)

        for option, theirs, ours in (
            ("encoder", src.encoder, self.cfg.encoder),
            ("width_mult", src.width_mult, self.cfg.width_mult),
            ("pose width", pose_width(src), pose_width(self.cfg)),
        ):
            if theirs != ours:
                raise CheckpointError(
                    f"--init {path}: its {option} is {theirs!r}, this run's is {ours!r}; weights of one "
                    "architecture cannot start another (choose a checkpoint of this preset's architecture)"
                )
        for live, ema, key in (
            (self.depth_net, self.ema_depth, "ema_depth"),
            (self.pose_net, self.ema_pose, "ema_pose"),
        ):
            load_weights(_unwrap(live), ckpt, key, path)
            ema.load_state_dict(_unwrap(live).state_dict())

    # ----------------------------------------------------------------- the loop
    def _batches(self) -> Iterator[dict[str, torch.Tensor]]:
        while True:
            self.sampler.set_position(self.epoch, self.batch_in_epoch * self.cfg.batch_size)
            # ConcatDataset (CK) has no set_epoch of its own: tell each part.
            for part in getattr(self.dataset, "datasets", [self.dataset]):
                if hasattr(part, "set_epoch"):
                    part.set_epoch(self.epoch)
            generator = torch.Generator().manual_seed(self.cfg.seed * 1000 + self.epoch)
            loader = DataLoader(
                self.dataset,
                batch_size=self.cfg.batch_size,
                sampler=self.sampler,
                drop_last=True,
                num_workers=self.cfg.num_workers,
                generator=generator,
                pin_memory=self.device.type == "cuda",
                persistent_workers=False,
            )
            for batch in loader:
                # The position counts the batches handed out, so a checkpoint written after this
                # step resumes at the next one.
                self.batch_in_epoch += 1
                end_of_epoch = self.batch_in_epoch >= self.batches_per_epoch
                if end_of_epoch:
                    self.epoch += 1
                    self.batch_in_epoch = 0
                yield batch
                if end_of_epoch:
                    break

    def close(self) -> None:
        """Flush and close the TensorBoard writer (``train`` does at its end; a caller that only
        runs ``train_step``, such as ``fit``'s probe, calls this before removing the folder)."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def _on_signal(self, signum: int, frame: Any) -> None:
        self._stop_signal = signum

    def train(
        self,
        steps: int | None = None,
        bar: Any = None,
        deadline: float | None = None,
        replan: Callable[[int], int] | None = None,
    ) -> int:
        """Train until ``cfg.steps`` (or ``steps`` more steps); returns a process exit code.

        0 when done; ``128 + signum`` when SIGINT/SIGTERM stopped the run (after writing
        ``last.pt``). A non-finite loss raises :class:`NonFiniteLossError`. ``bar``: a tqdm bar
        of a larger job (``sfmdepth fit``) to advance by one per step instead of the run's own.
        ``deadline``: a ``time.monotonic()`` value after which no step starts (``fit --minutes``);
        the run then ends as if done, ``last.pt`` written, with ``self.step`` short of the target.
        ``replan``: called after every step with the step reached; returns the run's new total
        (``cfg.steps``, which the learning-rate schedule and the checkpoints follow; ``fit
        --minutes`` re-plans from the measured step time). Only with ``steps=None``.
        """
        from tqdm import tqdm  # the progress bar only; keeps `import sfmdepth.train` light

        target = self.cfg.steps if steps is None else self.step + steps
        self.remove_stale_temps()
        if self.info.is_main:
            self.cfg.save_json(self.run_dir / "config.json")
        handlers = {}
        if threading_is_main():
            for sig in (signal.SIGINT, signal.SIGTERM):
                handlers[sig] = signal.signal(sig, self._on_signal)
        own_bar = bar is None
        bar = bar or tqdm(
            total=target,
            initial=self.step,
            desc="train",
            unit="step",
            dynamic_ncols=True,
            disable=not (self.progress and self.info.is_main),
            mininterval=1.0,
            file=sys.stderr,
        )
        self._last_save = time.monotonic()
        autosave_s = 60.0 * self.cfg.autosave_minutes
        try:
            batches = self._batches()
            while self.step < target and self._stop_signal is None:
                if deadline is not None and time.monotonic() >= deadline:
                    break
                losses = self.train_step(next(batches))
                bar.update(1)
                bar.set_postfix(loss=f"{float(losses['total']):.4f}", refresh=False)
                if replan is not None:
                    planned = max(self.step, int(replan(self.step)))
                    if planned != target:
                        if bar.total is not None:
                            bar.total += planned - target  # the bar may count more than the steps (fit)
                        target = planned
                        self.cfg = dataclasses.replace(self.cfg, steps=target)
                if self.step % self.cfg.checkpoint_every == 0:
                    self.save_checkpoint()
                if autosave_s and time.monotonic() - self._last_save >= autosave_s:
                    # A SIGKILL or OOM between numbered checkpoints loses at most this much work.
                    self.save_checkpoint(LAST_CHECKPOINT)
            self.save_checkpoint(LAST_CHECKPOINT)
            if self._stop_signal is not None:
                name = signal.Signals(self._stop_signal).name
                if self.info.is_main:
                    print(
                        f"sfmdepth train: {name} received at step {self.step}; wrote "
                        f"{self.run_dir / CHECKPOINT_DIR / LAST_CHECKPOINT}",
                        file=sys.stderr,
                    )
                return EXIT_SIGNAL_BASE + self._stop_signal
            return 0
        finally:
            if own_bar:
                bar.close()
            for sig, old in handlers.items():
                signal.signal(sig, old)
            if self._writer is not None:
                self._writer.close()
                self._writer = None


def threading_is_main() -> bool:
    """Signal handlers can only be installed from the main thread."""

    return threading.current_thread() is threading.main_thread()


def run_lock(run_dir: Path) -> Any:
    """The run folder's lock (``files.lock_folder``), held by the main process of the run: two
    ``train`` on one ``--run-dir`` would otherwise both write its config and checkpoints. The
    other processes of a ``torchrun`` job share the folder with their rank 0."""

    if int(os.environ.get("RANK", "0")) != 0:
        return contextlib.nullcontext(run_dir)
    return lock_folder(run_dir, "sfmdepth train")


def run(
    cfg: TrainConfig,
    run_dir: str | os.PathLike,
    resume: bool = False,
    dataset: Dataset | None = None,
    progress: bool = True,
) -> int:
    """Build a :class:`Trainer`, optionally resume, train; the body of ``sfmdepth train``.

    The run folder is locked for the call: a second run on it is refused, naming the holder's pid.
    A run folder this call creates is removed again when the run fails before writing anything
    there (the data or the intrinsics refused as the trainer builds its dataset).
    """
    run_dir = Path(run_dir)
    with new_folder_removed_if_left_empty(run_dir), run_lock(run_dir):
        last = run_dir / CHECKPOINT_DIR / LAST_CHECKPOINT
        if not resume and last.exists():
            raise ValueError(
                f"{run_dir} already holds a run ({last}); pass --resume to continue it or choose a new --run-dir"
            )
        ckpt = load_checkpoint_file(last, "cpu") if resume else None
        return _train(cfg, run_dir, ckpt, dataset, progress)


def resume_run(
    run_dir: str | os.PathLike, overrides: dict[str, Any], dataset: Dataset | None = None, progress: bool = True
) -> int:
    """``sfmdepth train --resume``: continue ``run_dir`` from ``last.pt`` with ``overrides`` (the
    options given on the command line) applied to its config.

    The run's ``config.json`` must agree with the config inside ``last.pt`` on every field not
    overridden: a hand-edited ``config.json`` is refused rather than half applied (the checkpoint's
    weights, optimiser state and data position belong to its own config).

    Raises:
        FileNotFoundError: not a run folder.
        ValueError: ``config.json`` and the checkpoint disagree, or ``--steps`` is below the step
            the run has reached.
    """
    run_dir = Path(run_dir)
    saved = run_dir / "config.json"
    if not saved.is_file():
        raise FileNotFoundError(f"--resume: {saved} not found (is {run_dir} a run folder?)")
    with run_lock(run_dir):
        on_disk = TrainConfig.load_json(saved)
        last = run_dir / CHECKPOINT_DIR / LAST_CHECKPOINT
        ckpt = load_checkpoint_file(last, "cpu")
        in_ckpt = config_of(ckpt, last)
        differ = [
            f.name
            for f in dataclasses.fields(TrainConfig)
            if f.name not in overrides and getattr(on_disk, f.name) != getattr(in_ckpt, f.name)
        ]
        if differ:
            shown = ", ".join(f"{k}: {getattr(on_disk, k)!r} vs {getattr(in_ckpt, k)!r}" for k in differ[:4])
            raise ValueError(
                f"--resume: {saved} differs from the config inside {last} ({shown}); the run continues the "
                "checkpoint's config: give a change as an option (e.g. --steps) or restore config.json"
            )
        cfg = dataclasses.replace(in_ckpt, **overrides)
        cfg.validate()
        return _train(cfg, run_dir, ckpt, dataset, progress)


def _train(
    cfg: TrainConfig, run_dir: Path, ckpt: dict[str, Any] | None, dataset: Dataset | None, progress: bool
) -> int:
    if ckpt is not None and cfg.steps < int(ckpt["step"]):
        raise ValueError(
            f"--steps {cfg.steps} is below the step the run in {run_dir} has reached ({ckpt['step']}); "
            "a resumed run only goes forward: give a larger --steps"
        )
    trainer = Trainer(cfg, run_dir, dataset=dataset, progress=progress)
    try:
        if ckpt is not None:
            trainer.load_state_dict(ckpt)
        elif cfg.init:
            trainer.init_from(cfg.init)
        return trainer.train()
    finally:
        teardown_distributed(trainer.info)
