"""Offline datasets, segments and normalizers."""
from torchrl_tdp.data.normalizers import Normalizer

__all__ = ["Normalizer"]
