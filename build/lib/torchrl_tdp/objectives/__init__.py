"""TorchRL loss modules of the Temporal Diffusion Planner."""
from torchrl_tdp.objectives.diffusion import TemporalDiffusionLoss, ValueGuideLoss
from torchrl_tdp.objectives.inverse_dynamics import InverseDynamicsLoss

__all__ = ["InverseDynamicsLoss", "TemporalDiffusionLoss", "ValueGuideLoss"]
