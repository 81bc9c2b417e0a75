"""Pure tensor math of temporal diffusion: schedules, level layouts, guided reverse steps."""
from torchrl_tdp.diffusion.layouts import (
    Stage,
    denoising_path,
    full_schedule,
    plan_levels,
    refinement_schedule,
    sample_training_levels,
    temporal_levels,
    triangular_schedule,
    uniform_levels,
)
from torchrl_tdp.diffusion.sampling import (
    GuideConfig,
    condition_first_state,
    reverse_step,
    value_and_grad,
)
from torchrl_tdp.diffusion.schedule import DiffusionSchedule, cosine_beta_schedule

__all__ = [
    "DiffusionSchedule",
    "GuideConfig",
    "Stage",
    "condition_first_state",
    "cosine_beta_schedule",
    "denoising_path",
    "full_schedule",
    "plan_levels",
    "refinement_schedule",
    "reverse_step",
    "sample_training_levels",
    "temporal_levels",
    "triangular_schedule",
    "uniform_levels",
    "value_and_grad",
]
