"""Training: the :class:`Trainer` (one step = predict_depth -> predict_poses -> compute_losses -> log).

With ``supervision="depth"`` (the supervised ceiling, docs/recipes.md) a step is predict_depth ->
compute_supervised_losses -> log: the pose net is neither run nor trained (it stays in the
checkpoint, so prediction and export work unchanged) and no photometric term is computed.

The maths lives elsewhere (``sfmdepth.losses.objective``, ``sfmdepth.models``); this module owns the
loop around it: data order, NAdam, the EMA of the weights (what is evaluated and exported),
signals and ``torchrun`` / DistributedDataParallel. Two jobs of the :class:`Trainer` live beside
it, as the mixins it is built from: its checkpoints with everything needed to resume exactly
(``sfmdepth.train_state``) and its TensorBoard log (``sfmdepth.train_logging``).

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
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterator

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
from .files import lock_folder, new_folder_removed_if_left_empty
from .losses import objective, supervised_objective
from .models import depth_net_for, pose_net_for
from .train_logging import TrainerLogging
from .train_state import TrainerState, _unwrap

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


class Trainer(TrainerState, TrainerLogging):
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
        #: Seconds spent in training steps over the whole run, resumes included (in the checkpoint):
        #: fetching the batch, forward, backward, optimiser, EMA, the log; not checkpoint writes.
        #: A study's --minutes budget counts these.
        self.train_seconds = 0.0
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
            tau_gate_detach_both=self.cfg.tau_gate_detach_both,
            tau_gate_both=self.cfg.tau_gate_both,
            loss_scales=self.cfg.loss_scales,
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
        ``deadline``: a ``time.monotonic()`` value after which no step starts (``fit --minutes``,
        and ``study --minutes`` per chunk);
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
                started = time.perf_counter()
                losses = self.train_step(next(batches))
                self.train_seconds += time.perf_counter() - started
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
