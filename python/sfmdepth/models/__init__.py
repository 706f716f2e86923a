"""Networks of the paper: ``DepthNet`` (Table 1), ``PoseNet`` (Table 2) and the prediction fusion."""

from .depth import DepthNet, load_encoder_weights
from .build import depth_net_for, pose_net_for, pose_width
from .fusion import depth_from_disps
from .pose import PoseNet

__all__ = [
    "DepthNet",
    "PoseNet",
    "depth_from_disps",
    "depth_net_for",
    "load_encoder_weights",
    "pose_net_for",
    "pose_width",
]
