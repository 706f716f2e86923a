"""Networks of the paper: ``DepthNet`` (Table 1), ``PoseNet`` (Table 2) and the prediction fusion."""

from .depth import DepthNet, load_encoder_weights
from .fusion import depth_from_disps
from .pose import PoseNet

__all__ = ["DepthNet", "PoseNet", "depth_from_disps", "load_encoder_weights"]
