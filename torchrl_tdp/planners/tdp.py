"""The Temporal Diffusion Planner: triangular initial planning, refinement, automatic replanning."""
from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from torchrl_tdp.diffusion import (
    Stage,
    clean_estimate,
    derive_kappa,
    plan_levels,
    refinement_schedule,
    temporal_levels,
    triangular_schedule,
)
from torchrl_tdp.envs.transforms import PreviousReward
from torchrl_tdp.planners.base import DIAGNOSTIC_KEYS, DiffusionPlannerBase

REPLAN_CRITERIA = ("value", "state", "interval", "never")
RANKINGS = ("final", "guide")
INVERSE_INPUTS = ("plan", "denoised")


class TemporalDiffusionPlanner(DiffusionPlannerBase):
    """TDP (and TDP_Inv when ``inverse_dynamics`` is given) as a stateful TensorDict actor.

    Each decision refines the carried top-``m`` plans: drop the executed position, overwrite
    the first state with the observation, duplicate to ``M`` candidates, append pure noise and
    denoise ``kappa`` steps (``kappa`` network calls). Triangular initial planning (``K`` calls)
    runs at episode start and whenever the replanning criterion fires. ``K == (H / ppl) * kappa``
    is required (``kappa=None`` derives it; ``ppl`` is 2 for TDP_Inv, 1 otherwise).
    ``triangular="full"`` plans at full length with the not-yet-appended positions held at
    pure noise (inputs are full-length temporal layouts); ``"growing"`` grows the plan as the
    paper describes (the model must be trained with ``crop_prob > 0``).

    ``ranking="final"`` ranks the candidates by ``J`` of the finished plans ``x_0(tau)`` (one
    value call per decision, no gradient); ``"guide"`` by the ``J`` the last guidance step
    computed on its input (as Diffuser's code ranks; no extra call, needs a ``guide``). The
    value criterion compares the same ``J``:

    - ``"value"``: ``J(x_0(tau)) - r * reward_scale - gamma * J(x_0(tau_{t+1})) > threshold``
      (the previous plan and the refined one), with ``r`` read from ``reward_key`` (add
      :class:`~torchrl_tdp.envs.PreviousReward`);
    - ``"state"``: ``-log N(s_plan; sqrt(abar) s_obs, (1 - abar) I) > threshold``, the planned
      current state at its noise level against the observed one;
    - ``"interval"``: every ``interval`` decisions;  ``"never"``: only at episode start.

    ``refine_depth`` (not in the paper; 0 is the paper's refinement) re-noises the carried plan
    that many levels higher before each refinement, which then costs ``kappa + refine_depth``
    calls: the near future, almost clean in the carried plan, gets room to follow the observation.
    ``replan_depth`` (not in the paper; ``None`` is the paper's replanning) makes a replan after
    episode start a refinement of the carried plan re-noised that many levels instead of a
    triangular plan from noise: ``kappa + replan_depth`` calls instead of ``K``, so an env that
    replans holds a batch back less. ``replan_stride`` (not in the paper; 1 is the paper's) makes
    it a triangular plan from noise whose start level falls ``replan_stride`` levels a call
    (``ceil(K / replan_stride)`` calls, the same layouts); the episode's first plan keeps ``K``.

    ``spread_calls`` (not in the paper; ``None`` is the paper's replanning; TDP's state-action
    plans only) spreads a replan over the next decisions: the env keeps acting from its refined
    plan while a new plan from noise advances ``spread_calls`` calls a decision, shifted by one
    position each decision like a refinement and conditioned on each new observation; it replaces
    the carried plans when it reaches the finished layout, after ``ceil((K - spread_calls) /
    (spread_calls - kappa)) + 1`` decisions. An env that replans then holds a batch back by at most
    ``spread_calls`` calls a decision instead of ``K`` once.

    ``inverse_input`` (TDP_Inv with an inverse dynamics of ``context >= 2``; not in the paper):
    ``"plan"`` (the default) feeds it the finished plan's states as they are, the ones after
    ``s_{t+1}`` still at their noise levels; ``"denoised"`` replaces those with the denoiser's
    clean estimate of the finished plan, one more network call a decision.

    ``top_m`` is the candidate selection (``top_m = num_candidates`` keeps all, ``1`` the best
    only). Writes ``("planner", "replanned" | "denoise_steps" | "value")`` each step, and
    ``("planner", "criterion")``, the replanning criterion's value (NaN where none was computed),
    to calibrate ``threshold`` on rollouts.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_tdp.data import Normalizer
        >>> from torchrl_tdp.diffusion import DiffusionSchedule
        >>> from torchrl_tdp.modules import TemporalUnet, ValueNetwork
        >>> obs_dim, act_dim, H = 3, 2, 8
        >>> unit = lambda d: Normalizer(torch.zeros(d), torch.ones(d))   # the dataset's normalizers
        >>> planner = TemporalDiffusionPlanner(
        ...     TemporalUnet(obs_dim + act_dim, H, dim=8, dim_mults=(1, 2)),
        ...     ValueNetwork(obs_dim + act_dim, H, dim=8, dim_mults=(1, 2)),
        ...     DiffusionSchedule(H), unit(obs_dim), unit(act_dim),
        ...     horizon=H, num_candidates=4, top_m=2, replan="value", threshold=float("inf"))
        >>> td = TensorDict({"observation": torch.randn(2, obs_dim), "is_init": torch.ones(2, 1, dtype=torch.bool)}, [2])
        >>> out = planner(td)                               # two envs start: a triangular plan each, K calls
        >>> out["action"].shape, out["planner", "denoise_steps"].view(-1).tolist()
        (torch.Size([2, 2]), [8, 8])
        >>> out["next", "planner", "plans"].shape            # carried: [envs, top_m, H, obs + act]
        torch.Size([2, 2, 8, 5])
        >>> step = out["next"].clone().update({"observation": torch.randn(2, obs_dim),
        ...     "is_init": torch.zeros(2, 1, dtype=torch.bool), "previous_reward": torch.zeros(2, 1)})
        >>> planner(step)["planner", "denoise_steps"].view(-1).tolist()   # refinements: kappa calls
        [1, 1]
    """

    diagnostic_keys = (*DIAGNOSTIC_KEYS, "criterion")

    def __init__(
        self,
        *args,
        kappa: int | None = None,
        triangular: str = "full",
        top_m: int = 8,
        replan: str = "value",
        threshold: float = 1.0,
        interval: int = 10,
        gamma: float = 0.997,
        reward_scale: float = 1.0,
        reward_key: NestedKey = "previous_reward",
        positions_per_level: int | None = None,
        refine_depth: int = 0,
        replan_depth: int | None = None,
        replan_stride: int = 1,
        spread_calls: int | None = None,
        ranking: str = "final",
        inverse_input: str = "plan",
        **kwargs,
    ):
        if replan not in REPLAN_CRITERIA:
            raise ValueError(f"unknown replanning criterion {replan!r}: expected one of {REPLAN_CRITERIA}")
        if ranking not in RANKINGS:
            raise ValueError(f"unknown ranking {ranking!r}: expected one of {RANKINGS}")
        self.replan = replan
        self.spread_calls = spread_calls  # before the base class reads the state's shapes
        self.reward_key = reward_key
        self.ranking = ranking
        super().__init__(*args, top_m=top_m, **kwargs)
        if inverse_input not in INVERSE_INPUTS:
            raise ValueError(f"unknown inverse_input {inverse_input!r}: expected one of {INVERSE_INPUTS}")
        if inverse_input == "denoised" and self.inverse_context < 2:
            raise ValueError("inverse_input='denoised' replaces the noisy plan states the inverse dynamics reads, and "
                             f"{'there is no inverse dynamics' if not self.states_only else 'one of context 1 reads only s_t and s_t+1, both clean'}"
                             ": use inverse_input='plan'")
        self.inverse_input = inverse_input
        if ranking == "guide" and self.guide is None:
            raise ValueError("ranking='guide' ranks by the guidance step's values: it needs a guide (or use "
                             "ranking='final')")
        if math.isnan(threshold):
            raise ValueError("threshold is NaN: use a number (or inf to replan only at episode start)")
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {gamma}")
        if not math.isfinite(reward_scale):
            raise ValueError(f"reward_scale must be finite, got {reward_scale}")
        if interval < 1:
            raise ValueError(f"interval must be >= 1, got {interval}")
        if self.num_candidates % top_m:
            raise ValueError(f"num_candidates ({self.num_candidates}) must be a multiple of top_m ({top_m})")
        self.positions_per_level = positions_per_level or (2 if self.states_only else 1)
        if kappa is None:
            kappa = derive_kappa(self.horizon, self.num_steps, self.positions_per_level)
        self.kappa = kappa
        self.threshold = threshold
        self.interval = interval
        self.gamma = gamma
        self.reward_scale = reward_scale
        self.triangular_mode = triangular
        args = (self.horizon, kappa, self.num_steps, self.positions_per_level)
        self.triangular = triangular_schedule(*args, mode=triangular)
        self.refine_depth = refine_depth
        self.refinement = refinement_schedule(*args, depth=refine_depth)
        if replan_depth is not None and replan_depth < 1:
            raise ValueError(f"replan_depth must be >= 1 (or None: replan from noise), got {replan_depth}")
        if replan_stride < 1:
            raise ValueError(f"replan_stride must be >= 1 (1: the paper's K calls), got {replan_stride}")
        if replan_depth is not None and replan_stride != 1:
            raise ValueError("replan_depth (a warm replan) and replan_stride (a strided one from noise) are two "
                             "kinds of replan: set one of them")
        if spread_calls is not None:
            if spread_calls <= kappa:
                raise ValueError(f"spread_calls must exceed kappa = {kappa} (each decision shifts the new plan "
                                 f"{kappa} level(s) back up), got {spread_calls}")
            if self.positions_per_level != 1:
                raise ValueError("spread_calls is defined for TDP's state-action plans (one position a level), not "
                                 "TDP_Inv's pairs")
            if replan_depth is not None or replan_stride != 1 or replan != "value":
                raise ValueError("spread_calls spreads the paper's replan from noise on the value criterion: it "
                                 "needs replan='value' and does not combine with replan_depth or replan_stride")
        self.replan_depth = replan_depth
        self.replan_stride = replan_stride
        if replan_depth is not None:
            self.replan_stages = [refinement_schedule(*args, depth=replan_depth)]
        elif replan_stride != 1:
            self.replan_stages = triangular_schedule(*args, mode=triangular, stride=replan_stride)
        else:
            self.replan_stages = None  # the paper's: a triangular plan like the episode's first
        self.register_buffer("final_levels", plan_levels(*args), persistent=False)
        self._state_level = max(int(self.final_levels[1]), 1) if self.horizon > 1 else 1

    @property
    def _state_shapes(self) -> dict[str, tuple[int, ...]]:
        shapes = super()._state_shapes
        if self.spread_calls is None:
            return shapes
        # the new plan being spread, its M candidates, and its start level c (0: none pending)
        return {**shapes, "pending_plans": (self.num_candidates, self.horizon, self.transition_dim), "pending_level": (1,)}

    @property
    def _state_dtypes(self) -> dict[str, torch.dtype]:
        return {**super()._state_dtypes, "pending_level": torch.int64}

    def _extra_in_keys(self):
        return [self.reward_key] if self.replan == "value" else []

    def _extra_primers(self) -> list:
        return [PreviousReward(out_key=self.reward_key)] if self.replan == "value" else []

    def _stages(self):
        return [self.triangular, [self.refinement]] + ([self.replan_stages] if self.replan_stages is not None else [])

    def _ranks_by_final_value(self) -> bool:
        return self.ranking == "final"

    @property
    def triangular_calls(self) -> int:
        """Denoiser calls of a fresh (triangular) plan: ``K``."""
        return sum(len(stage.steps) for stage in self.triangular)

    @property
    def refinement_calls(self) -> int:
        """Denoiser calls of a refinement: ``kappa + refine_depth``."""
        return len(self.refinement.steps)

    @property
    def replan_calls(self) -> int:
        """Denoiser calls of a replan after the episode's first plan: ``K``, ``kappa + replan_depth``
        or ``ceil(K / replan_stride)``."""
        stages = self.triangular if self.replan_stages is None else self.replan_stages
        return sum(len(stage.steps) for stage in stages)

    def _state_criterion(self, obs: torch.Tensor, best_plan: torch.Tensor) -> torch.Tensor:
        """``-log p(s_plan | s_obs)`` of the planned next state (position 1 of the executed plan)."""
        abar = self.schedule.alphas_cumprod[self._state_level]
        planned = best_plan[:, 1, : self.obs_dim]
        var = 1 - abar
        sq = ((planned - abar.sqrt() * obs) ** 2).sum(-1)
        return 0.5 * sq / var + 0.5 * self.obs_dim * math.log(2 * math.pi * float(var))

    def _act(self, plan: torch.Tensor) -> torch.Tensor:
        if self.inverse_input == "denoised":
            clean = clean_estimate(self.denoiser, self.schedule, plan, self.final_levels.expand(plan.shape[:-1]),
                                   prediction=self.prediction, clip_denoised=self.clip_denoised, validate=False)
            plan = torch.where((self.final_levels > 0).view(1, -1, 1), clean, plan)
        return super()._act(plan)

    def _denoise_and_select(self, x: torch.Tensor, stages, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Top-``m`` plans ``[N, m, H, D]`` and the ``J`` they are ranked by ``[N, m]``, best first."""
        x, guided = self._run_stages(x, stages, obs)
        values = guided if self.ranking == "guide" else self._values(x, self.final_levels)
        return self._select(x, values, obs.shape[0])

    def _triangular(self, obs: torch.Tensor, stages: list[Stage] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """A fresh plan from noise by ``stages`` (default: the triangular schedule)."""
        x = obs.new_zeros(obs.shape[0] * self.num_candidates, 0, self.transition_dim)
        return self._denoise_and_select(x, self.triangular if stages is None else stages, obs)

    def _refine(
        self, obs: torch.Tensor, plans: torch.Tensor, stage: Stage | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The carried top-``m`` ``plans [N, m, H, D]`` refined by ``stage`` (default: the refinement)."""
        n = obs.shape[0]
        repeats = self.num_candidates // plans.shape[1]
        x = plans[:, :, 1:].repeat_interleave(repeats, dim=1).reshape(n * self.num_candidates, self.horizon - 1, -1)
        return self._denoise_and_select(x, [self.refinement if stage is None else stage], obs)

    def _spread_stage(self, start: torch.Tensor) -> Stage:
        """The next decision's walk of pending plans at temporal layouts of start level ``start [B]`` (one row a
        plan): up to ``spread_calls`` calls, each lowering every row one level until it reaches 0, fewer when
        every row gets there sooner. Its steps hold one layout a row, ``[B, H]``."""
        args = (self.horizon, self.kappa, self.num_steps, self.positions_per_level)
        end = (start - self.spread_calls).clamp(min=0)
        steps = []
        for call in range(self.spread_calls):
            levels = temporal_levels(torch.maximum(start - call, end), *args)
            next_levels = temporal_levels(torch.maximum(start - call - 1, end), *args)
            if not bool((next_levels < levels).any()):  # every plan is finished
                break
            steps.append((levels, next_levels))
        return Stage(0, steps)

    def _spread(self, obs, state, starting, is_init, plans, values, calls, replanned) -> tuple[torch.Tensor, torch.Tensor]:
        """Advance every env's pending plan (``starting [N]`` ones from noise; none at an episode start), and
        adopt the finished ones. Updates ``plans``, ``values``, ``calls``, ``replanned`` in place; returns the
        pending plans and their levels."""
        level = torch.where(is_init, 0, state["pending_level"].reshape(-1))
        pending_plans = state["pending_plans"].clone()
        idx = ((level > 0) | starting).nonzero().squeeze(-1)  # one host sync: the envs with a plan to advance
        if not idx.numel():
            return pending_plans, level
        n, m, h, d = idx.numel(), self.num_candidates, self.horizon, self.transition_dim
        x = pending_plans[idx].reshape(n * m, h, d)
        x = torch.cat([x[:, 1:], self._noise(n * m, 1, d, like=x)], dim=1)  # shifted by one, noise appended
        fresh = starting[idx]
        x = torch.where(fresh.repeat_interleave(m).view(-1, 1, 1), self._noise(n * m, h, d, like=x), x)
        start = torch.where(fresh, self.num_steps, (level[idx] + self.kappa).clamp(max=self.num_steps))
        stage = self._spread_stage(start.repeat_interleave(m).cpu())
        x, _ = self._run_stages(x, [stage], obs[idx])
        pending_plans[idx] = x.reshape(n, m, h, d)
        end = (start - self.spread_calls).clamp(min=0)
        level[idx] = end
        calls[idx] += len(stage.steps)
        done = idx[end == 0]  # one host sync: the envs whose new plan is finished
        if done.numel():
            finished = pending_plans[done].reshape(-1, h, d)
            plans[done], values[done] = self._select(finished, self._values(finished, self.final_levels), done.numel())
            replanned[done] = True
        return pending_plans, level

    def _plan(self, obs, is_init, state, tensordict: TensorDictBase):
        n = obs.shape[0]
        carried = state["plans"]
        plans, values = carried.clone(), state["plan_values"].clone()
        last_value = state["last_value"].reshape(n)
        steps_since = state["steps_since_replan"].reshape(n)
        replanned = is_init.clone()
        calls = torch.zeros(n, dtype=torch.long, device=obs.device)
        criterion = torch.full((n,), float("nan"), device=obs.device)
        if self.replan == "state":
            criterion = torch.where(is_init, criterion, self._state_criterion(obs, plans[:, 0]))
            replanned |= ~is_init & (criterion > self.threshold)
        elif self.replan == "interval":
            replanned |= steps_since + 1 >= self.interval
        idx = (~replanned).nonzero().squeeze(-1)  # one host sync decides what runs
        if idx.numel():
            new_plans, new_values = self._refine(obs[idx], plans[idx])
            plans[idx], values[idx] = new_plans, new_values
            calls[idx] += self.refinement_calls
            if self.replan == "value":
                if self.reward_key not in tensordict.keys(include_nested=True):
                    raise KeyError(
                        f"the value replanning criterion needs the last reward under {self.reward_key!r}: "
                        "add planner.make_tensordict_primer() to the env (it brings torchrl_tdp.envs.PreviousReward)"
                    )
                reward = tensordict.get(self.reward_key).reshape(n).to(obs)[idx]
                if self.validate and not bool(torch.isfinite(reward).all()):
                    raise ValueError(f"reward {self.reward_key!r} contains NaN or infinite values")
                criterion[idx] = last_value[idx] - reward * self.reward_scale - self.gamma * new_values[:, 0]
                replanned[idx] = criterion[idx] > self.threshold
        spread = {}
        if self.spread_calls is not None:  # the criterion starts a new plan; the env acts on from its refined one
            idle = state["pending_level"].reshape(n) == 0
            starting = replanned & ~is_init & idle
            replanned &= is_init
            pending_plans, pending_level = self._spread(obs, state, starting, is_init, plans, values, calls, replanned)
            spread = {"pending_plans": pending_plans, "pending_level": pending_level.unsqueeze(-1)}
        fresh = replanned if self.replan_stages is None and self.spread_calls is None else replanned & is_init
        idx = fresh.nonzero().squeeze(-1)
        if idx.numel():
            plans[idx], values[idx] = self._triangular(obs[idx])
            calls[idx] += self.triangular_calls
        if self.replan_stages is not None:  # one host sync more: the envs that replan by their own schedule
            idx = (replanned & ~is_init).nonzero().squeeze(-1)
            if idx.numel():
                if self.replan_depth is not None:
                    plans[idx], values[idx] = self._refine(obs[idx], carried[idx], self.replan_stages[0])
                else:
                    plans[idx], values[idx] = self._triangular(obs[idx], self.replan_stages)
                calls[idx] += self.replan_calls
        action = self._act(plans[:, 0])
        calls += self.inverse_input == "denoised"
        steps_since = torch.where(replanned, 0, steps_since + 1)
        new_state = {
            "plans": plans,
            "plan_values": values,
            "last_value": values[:, :1],
            "steps_since_replan": steps_since.unsqueeze(-1),
            **spread,
        }
        diagnostics = {"replanned": replanned, "denoise_steps": calls, "value": values[:, 0], "criterion": criterion}
        return action, new_state, diagnostics
