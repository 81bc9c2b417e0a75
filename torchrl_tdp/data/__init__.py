"""Offline datasets, segments and normalizers."""
from torchrl_tdp.data.normalizers import CDFNormalizer, Normalizer, fit_normalizer, normalizer_from_state
from torchrl_tdp.data.offline import OfflineData, load_offline_data
from torchrl_tdp.data.segments import SegmentDataset, SegmentSampler, discounted_returns, flat_steps, make_segment_buffer

__all__ = [
    "CDFNormalizer",
    "Normalizer",
    "OfflineData",
    "SegmentDataset",
    "SegmentSampler",
    "discounted_returns",
    "fit_normalizer",
    "flat_steps",
    "load_offline_data",
    "make_segment_buffer",
    "normalizer_from_state",
]
