"""Flow-matching head: a small DiT denoises the chunk conditioned on the trunk."""

from finevla_policy.heads.flow.configuration_flow import FlowConfig
from finevla_policy.heads.flow.modeling_flow import FlowHead, interpolate, sample_time

CONFIG_CLASS = FlowConfig
HEAD_CLASS = FlowHead
__all__ = [
           "CONFIG_CLASS",
           "HEAD_CLASS",
           "FlowConfig",
           "FlowHead",
           "interpolate",
           "sample_time",
]
