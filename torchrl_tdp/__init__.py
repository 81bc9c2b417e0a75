"""torchrl_tdp: the Temporal Diffusion Planner as TorchRL components."""

__version__ = "0.1.0"
