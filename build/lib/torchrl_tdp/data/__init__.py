"""Offline datasets, segments and normalizers."""
from torchrl_tdp.data.normalizers import Normalizer
from torchrl_tdp.data.offline import OfflineData, load_offline_data
from torchrl_tdp.data.segments import SegmentDataset, SegmentSampler, discounted_returns, flat_steps, make_segment_buffer

__all__ = [
    "Normalizer",
    "OfflineData",
    "SegmentDataset",
    "SegmentSampler",
    "discounted_returns",
    "flat_steps",
    "load_offline_data",
    "make_segment_buffer",
]
