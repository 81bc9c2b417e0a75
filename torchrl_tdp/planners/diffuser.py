"""Baselines run from the same trained models: Diffuser, DDIM, warm-start, fixed-interval."""
from __future__ import annotations

import torch
from tensordict import TensorDictBase

from torchrl_tdp.diffusion import full_schedule
from torchrl_tdp.planners.base import DiffusionPlannerBase


def plan_action_steps(horizon: int, states_only: bool) -> int:
    """Steps a plan of ``horizon`` positions gives actions for: ``horizon``, or ``horizon - 1``
    when actions come from inverse dynamics (each needs the next planned state)."""
    return horizon - 1 if states_only else horizon


class DiffuserPlanner(DiffusionPlannerBase):
    """Plans a whole horizon at uniform noise levels from scratch (Diffuser, Janner et al. 2022).

    - ``stride=1, sampler="ddpm"``: Diffuser, ``K`` guided denoising calls per plan;
    - ``stride=s, sampler="ddim"``: DDIM with ``ceil(K / s)`` calls;
    - ``warm_start_level=w``: after the first plan of an episode, the previous plan shifted by
      one step is re-noised to level ``w`` and denoised from there (``w`` calls);
    - candidates are ranked by ``J`` of the last guidance step, as Diffuser does (by ``J`` of
      the finished plans when unguided);
    - ``replan_interval=n``: plan every ``n`` steps and follow the plan in between (open loop
      on the plan's actions; with inverse dynamics, ``I(s_obs, s_plan_next)``); ``n`` is at most
      the steps a plan covers (``H``, or ``H - 1`` with inverse dynamics).

    Writes the same ``("planner", ...)`` diagnostics as :class:`TemporalDiffusionPlanner`.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_tdp.data import Normalizer
        >>> from torchrl_tdp.diffusion import DiffusionSchedule
        >>> from torchrl_tdp.modules import TemporalUnet, ValueNetwork
        >>> obs_dim, act_dim, H = 3, 2, 8
        >>> unit = lambda d: Normalizer(torch.zeros(d), torch.ones(d))
        >>> denoiser = TemporalUnet(obs_dim + act_dim, H, dim=8, dim_mults=(1, 2))
        >>> value = ValueNetwork(obs_dim + act_dim, H, dim=8, dim_mults=(1, 2))
        >>> td = TensorDict({"observation": torch.randn(2, obs_dim), "is_init": torch.ones(2, 1, dtype=torch.bool)}, [2])
        >>> diffuser = DiffuserPlanner(denoiser, value, DiffusionSchedule(H), unit(obs_dim), unit(act_dim),
        ...                            horizon=H, num_candidates=4)
        >>> diffuser(td.clone())["planner", "denoise_steps"].view(-1).tolist()   # K guided calls a decision
        [8, 8]
        >>> ddim = DiffuserPlanner(denoiser, value, DiffusionSchedule(H), unit(obs_dim), unit(act_dim),
        ...                        horizon=H, num_candidates=4, sampler="ddim", stride=4)
        >>> ddim(td.clone())["planner", "denoise_steps"].view(-1).tolist()       # ceil(K / stride) calls
        [2, 2]
    """

    def __init__(self, *args, stride: int = 1, replan_interval: int = 1, warm_start_level: int | None = None, **kwargs):
        super().__init__(*args, top_m=1, **kwargs)
        if not 1 <= stride <= self.num_steps:
            raise ValueError(f"stride must be in [1, K={self.num_steps}], got {stride}")
        if replan_interval < 1:
            raise ValueError(f"replan_interval must be >= 1, got {replan_interval}")
        covered = plan_action_steps(self.horizon, self.states_only)
        if replan_interval > covered:
            raise ValueError(
                f"replan_interval={replan_interval} outruns the plan: a plan of horizon {self.horizon} gives actions "
                f"for {covered} steps{' (inverse dynamics needs a next state)' if self.states_only else ''}; "
                f"replan at most every {covered} steps or plan with a longer horizon")
        if warm_start_level is not None and not 1 <= warm_start_level <= self.num_steps:
            raise ValueError(f"warm_start_level must be in [1, {self.num_steps}], got {warm_start_level}")
        self.stride = stride
        self.replan_interval = replan_interval
        self.warm_start_level = warm_start_level
        self.scratch = full_schedule(self.horizon, self.num_steps, stride=stride)
        self.warm = (
            full_schedule(self.horizon, self.num_steps, start_level=warm_start_level, stride=stride)
            if warm_start_level is not None
            else None
        )
        self.register_buffer("final_levels", torch.zeros(self.horizon, dtype=torch.long), persistent=False)

    @staticmethod
    def _shift(plans: torch.Tensor) -> torch.Tensor:
        """Drop the executed first position and repeat the last one: ``[N, H, D]``."""
        return torch.cat([plans[:, 1:], plans[:, -1:]], dim=1)

    def _sample(self, obs: torch.Tensor, start: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor, int]:
        """Best plan ``[N, H, D]``, its value ``[N]`` and the calls spent, from noise or a warm start."""
        plans, values, calls = self._sample_candidates(obs, start, 1)
        return plans[:, 0], values[:, 0], calls

    def _sample_candidates(self, obs: torch.Tensor, start: torch.Tensor | None, keep: int
                           ) -> tuple[torch.Tensor, torch.Tensor, int]:
        """The ``keep`` best of ``M`` plans ``[N, keep, H, D]`` (best first), their values
        ``[N, keep]`` and the calls spent, from noise or a warm start ``start [N, H, D]``."""
        n, m = obs.shape[0], self.num_candidates
        if start is None:
            x, stage = self._noise(n * m, self.horizon, self.transition_dim, like=obs), self.scratch
        else:  # the warm stage re-noises the clean previous plan to warm_start_level
            x, stage = start.repeat_interleave(m, dim=0), self.warm
        x, values = self._run_stages(x, [stage], obs)
        if values is None:
            values = self._values(x, self.final_levels)
        values, idx = values.reshape(n, m).topk(keep, dim=1)
        plans = x.reshape(n, m, *x.shape[1:]).gather(1, idx.view(n, keep, 1, 1).expand(-1, -1, *x.shape[1:]))
        return plans, values, len(stage.steps)

    def _stages(self):
        return [[self.scratch]] + ([[self.warm]] if self.warm is not None else [])

    def _plan(self, obs, is_init, state, tensordict: TensorDictBase):
        n = obs.shape[0]
        prev = self._shift(state["plans"][:, 0])
        value = state["last_value"].reshape(n).clone()
        steps_since = state["steps_since_replan"].reshape(n)
        replanned = is_init | (steps_since + 1 >= self.replan_interval)
        calls = torch.zeros(n, dtype=torch.long, device=obs.device)
        plan = prev.clone()
        plan[:, 0, : self.obs_dim] = obs
        from_scratch = replanned & (is_init | (self.warm is None))
        for chosen, start in ((from_scratch, None), (replanned & ~from_scratch, prev)):
            idx = chosen.nonzero().squeeze(-1)
            if idx.numel():
                plan[idx], value[idx], n_calls = self._sample(obs[idx], None if start is None else start[idx])
                calls[idx] += n_calls
        action = self._act(plan)
        new_state = {
            "plans": plan.unsqueeze(1),
            "plan_values": value.unsqueeze(-1),
            "last_value": value.unsqueeze(-1),
            "steps_since_replan": torch.where(replanned, 0, steps_since + 1).unsqueeze(-1),
        }
        return action, new_state, {"replanned": replanned, "denoise_steps": calls, "value": value}
