"""Plain ``nn.Module`` networks: every planning network takes ``(x, levels)``."""
from torchrl_tdp.modules.guidance import ClassifierFreeGuidance
from torchrl_tdp.modules.inverse_dynamics import InverseDynamics
from torchrl_tdp.modules.temporal_unet import TemporalEncoder, TemporalUnet, ValueNetwork

__all__ = ["ClassifierFreeGuidance", "InverseDynamics", "TemporalEncoder", "TemporalUnet", "ValueNetwork"]
