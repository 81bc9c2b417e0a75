"""torchrl_tdp."""
