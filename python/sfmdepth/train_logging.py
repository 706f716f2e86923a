"""The :class:`~sfmdepth.train.Trainer`'s TensorBoard log (``<run_dir>/tb``): every loss term every
``log_every`` steps, and every ``image_every`` steps the disparities and the images the inverse and
forward terms compare."""

from __future__ import annotations

import torch

from .geometry import forward_warp, inverse_warp, mean_normalize, pose_vec_to_mat
from .viz import colormap_disparity


class TrainerLogging:
    """The logging half of :class:`~sfmdepth.train.Trainer` (a mixin: it reads the trainer's
    ``cfg``, ``info``, ``step`` and ``run_dir`` and owns ``_writer``)."""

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

    def close(self) -> None:
        """Flush and close the TensorBoard writer (``train`` does at its end; a caller that only
        runs ``train_step``, such as ``fit``'s probe, calls this before removing the folder)."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None
