"""The networks of a :class:`~sfmdepth.config.TrainConfig`: the one place that reads the model
options (``encoder``, ``width_mult``, ``pose_width``, ``pose_scale``, ``disp_head_init``,
``weights_path``), for training, prediction, poses and ``--init``."""

from __future__ import annotations

from typing import TYPE_CHECKING

from .depth import DepthNet
from .pose import PoseNet

if TYPE_CHECKING:
    from ..config import TrainConfig


def pose_width(cfg: "TrainConfig") -> float:
    """The pose net's channel multiplier: ``pose_width``, else the depth decoder's ``width_mult``."""
    return cfg.width_mult if cfg.pose_width is None else cfg.pose_width


def depth_net_for(cfg: "TrainConfig", encoder_weights: bool = False) -> DepthNet:
    """The depth net of ``cfg``; ``encoder_weights`` loads ``cfg.weights_path`` into the encoder
    (training's start; a checkpoint's weights replace them anyway)."""
    weights = (cfg.weights_path or None) if encoder_weights else None
    return DepthNet(encoder=cfg.encoder, width=cfg.width_mult, weights_path=weights, head_init=cfg.disp_head_init)


def pose_net_for(cfg: "TrainConfig") -> PoseNet:
    """The pose net of ``cfg``."""
    return PoseNet(width=pose_width(cfg), output_scale=cfg.pose_scale)
