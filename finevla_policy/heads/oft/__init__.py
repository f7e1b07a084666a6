"""OFT head: action queries -> MLP -> the whole chunk in parallel, L1 loss."""

from finevla_policy.heads.oft.configuration_oft import OFTConfig
from finevla_policy.heads.oft.modeling_oft import OFTHead

CONFIG_CLASS = OFTConfig
HEAD_CLASS = OFTHead
__all__ = ["CONFIG_CLASS", "HEAD_CLASS", "OFTConfig", "OFTHead"]
