"""Pure tensor math of temporal diffusion: schedules, level layouts, guided reverse steps."""
from torchrl_tdp.diffusion.layouts import (
    LAYOUTS,
    TRIANGULAR_MODES,
    LevelSampler,
    Stage,
    check_temporal_layout,
    denoising_path,
    derive_kappa,
    full_schedule,
    plan_levels,
    refinement_schedule,
    temporal_levels,
    triangular_schedule,
    uniform_levels,
)
from torchrl_tdp.diffusion.sampling import (
    GuideConfig,
    clean_estimate,
    condition_first_state,
    reverse_step,
    value_and_grad,
)
from torchrl_tdp.diffusion.schedule import DiffusionSchedule, cosine_beta_schedule

__all__ = [
    "DiffusionSchedule",
    "GuideConfig",
    "LAYOUTS",
    "LevelSampler",
    "Stage",
    "TRIANGULAR_MODES",
    "check_temporal_layout",
    "clean_estimate",
    "condition_first_state",
    "cosine_beta_schedule",
    "denoising_path",
    "derive_kappa",
    "full_schedule",
    "plan_levels",
    "refinement_schedule",
    "reverse_step",
    "temporal_levels",
    "triangular_schedule",
    "uniform_levels",
    "value_and_grad",
]
