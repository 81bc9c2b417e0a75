"""Decision Diffuser (Ajay et al., 2023): states-only plans sampled with classifier-free
guidance towards a target return, actions from inverse dynamics."""
from __future__ import annotations

import torch
from torch import nn

from torchrl_tdp.data.normalizers import Normalizer
from torchrl_tdp.diffusion import DiffusionSchedule
from torchrl_tdp.modules import ClassifierFreeGuidance
from torchrl_tdp.planners.diffuser import DiffuserPlanner


class DecisionDiffuserPlanner(DiffuserPlanner):
    """Decision Diffuser as a TensorDict actor, on the same machinery as :class:`DiffuserPlanner`.

    Each plan is denoised from pure noise at uniform levels (``stride`` for DDIM-style
    striding; ``replan_interval`` to follow a plan open loop), every denoising step one call of
    the conditioned and the unconditioned denoiser batched together
    (:class:`~torchrl_tdp.modules.ClassifierFreeGuidance`); no value guide. Actions are
    ``I(s_t, s_{t+1})``. State in ``("planner", ...)`` and diagnostics as the other planners.

    Args:
        denoiser: a states-only ``TemporalUnet(condition_dim=1)`` trained with condition dropout.
        schedule, obs_normalizer, action_normalizer: as for the other planners.
        inverse_dynamics: ``I(s_t, s_{t+1}) -> a_t`` (required).
        target_return: the return to condition on, in the units of the training condition
            (divided by ``condition_scale`` as the loss divides it).
        guidance_weight: ``w`` of classifier-free guidance (1.2 in Decision Diffuser).
        num_candidates: plans sampled per decision (Decision Diffuser samples one; with more,
            the first is kept, as there is no value to rank them by).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_tdp.data import Normalizer
        >>> from torchrl_tdp.diffusion import DiffusionSchedule
        >>> from torchrl_tdp.modules import InverseDynamics, TemporalUnet
        >>> obs_dim, act_dim, H = 3, 2, 8
        >>> unit = lambda d: Normalizer(torch.zeros(d), torch.ones(d))
        >>> planner = DecisionDiffuserPlanner(
        ...     TemporalUnet(obs_dim, H, dim=8, dim_mults=(1, 2), condition_dim=1),   # states only, return-conditioned
        ...     DiffusionSchedule(H), unit(obs_dim), unit(act_dim),
        ...     inverse_dynamics=InverseDynamics(obs_dim, act_dim, hidden_dim=16), target_return=0.9, horizon=H)
        >>> td = TensorDict({"observation": torch.randn(2, obs_dim), "is_init": torch.ones(2, 1, dtype=torch.bool)}, [2])
        >>> out = planner(td)
        >>> out["action"].shape, out["planner", "denoise_steps"].view(-1).tolist()
        (torch.Size([2, 2]), [8, 8])
    """

    def __init__(
        self,
        denoiser: nn.Module,
        schedule: DiffusionSchedule,
        obs_normalizer: Normalizer,
        action_normalizer: Normalizer,
        *,
        inverse_dynamics: nn.Module,
        target_return: float,
        condition_scale: float = 1.0,
        guidance_weight: float = 1.2,
        num_candidates: int = 1,
        **kwargs,
    ):
        if getattr(getattr(denoiser, "encoder", None), "condition_dim", 0) != 1:
            raise ValueError("Decision Diffuser needs a states-only denoiser conditioned on the return "
                             "(TemporalUnet(condition_dim=1)), i.e. a model trained with profile=cpu_dd or paper_dd; "
                             "this denoiser is not return-conditioned")
        if inverse_dynamics is None:
            raise ValueError("Decision Diffuser plans states only: pass its inverse_dynamics model")
        if not (condition_scale > 0 and torch.isfinite(torch.tensor(float(target_return)))):
            raise ValueError(f"need a finite target_return and condition_scale > 0, got {target_return}, {condition_scale}")
        kwargs.pop("guide", None)
        condition = torch.tensor([float(target_return) / condition_scale])
        super().__init__(
            ClassifierFreeGuidance(denoiser, condition, guidance_weight), None, schedule, obs_normalizer,
            action_normalizer, inverse_dynamics=inverse_dynamics, num_candidates=num_candidates, guide=None, **kwargs,
        )
        self.target_return = float(target_return)
        self.guidance_weight = float(guidance_weight)
