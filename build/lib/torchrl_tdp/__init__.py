"""torchrl_tdp: the Temporal Diffusion Planner as TorchRL components."""

__version__ = "0.1.0"

from torchrl_tdp.loading import load_planner, load_trained  # noqa: E402

__all__ = ["load_planner", "load_trained"]
