"""Shared machinery of the diffusion planners: keys, carried state, candidate denoising, acting.

Every planner is a TensorDict actor. Its state travels in the tensordict under ``"planner"``
(written to ``("next", "planner", ...)`` like torchrl's LSTMModule) and is reset where
``is_init`` is set (add :class:`~torchrl.envs.InitTracker` and the planner's
:meth:`make_tensordict_primer` to the env). A batch of ``N`` envs is planned together: each
denoising step is one network call on ``N * num_candidates`` plans.
"""
from __future__ import annotations

import math
import warnings

import torch
from tensordict import TensorDictBase
from tensordict.nn import InteractionType, TensorDictModuleBase
from tensordict.nn.probabilistic import interaction_type
from tensordict.utils import NestedKey
from torch import nn
from torchrl.data import Bounded, TensorSpec, Unbounded

from torchrl_tdp.checkpoint import TrainedOn
from torchrl_tdp.data.normalizers import Normalizer
from torchrl_tdp.diffusion import DiffusionSchedule, GuideConfig, Stage, condition_first_state, reverse_step

STATE_KEYS = ("plans", "plan_values", "last_value", "steps_since_replan")
STATE_DTYPES = {"steps_since_replan": torch.int64}  # the others are float32
DIAGNOSTIC_KEYS = ("replanned", "denoise_steps", "value")
RANDOM_TYPES = (InteractionType.RANDOM, None)


class DiffusionPlannerBase(TensorDictModuleBase):
    """Base class: subclasses implement :meth:`_plan` on normalized, flattened inputs.

    Args:
        denoiser: ``(x [B, T, D], levels [B, T]) -> [B, T, D]``, trained with
            :class:`~torchrl_tdp.objectives.TemporalDiffusionLoss`.
        value_network: ``J(x, levels) -> [B, 1]`` used for guidance and candidate selection.
        schedule: the diffusion schedule the denoiser was trained with.
        obs_normalizer, action_normalizer: the dataset's normalizers.
        horizon: plan length ``H``.
        num_candidates: ``M`` plans sampled in parallel per env.
        top_m: plans carried to the next step (state size ``[top_m, H, D]``).
        guide: value-gradient guidance (``None`` for unguided sampling).
        inverse_dynamics: when given, plans hold states only and actions are
            ``I(s_t, s_{t+1})`` (TDP_Inv, Decision Diffuser), or ``I(s_t, ..., s_{t+c})`` for one
            of ``context`` c.
        action_spec: actions are clipped to its bounds when it is :class:`Bounded`.
        noise_scale: the sampling temperature in ``(0, 1]``: every noise the planner draws (the
            pure noise plans start from, each reverse step's) is multiplied by it. 1 samples the
            model's distribution (Diffuser, TDP); below 1 draws plans nearer its mode (Decision
            Diffuser's reference code samples at 0.5).
        clip_denoised: ``c > 0`` clamps every predicted clean plan to ``[-c, c]`` (normalized
            units) before the posterior step; Decision Diffuser clamps to ``[-1, 1]``, where its
            CDF normalizer puts the data. ``None``: no clamp.
        deterministic_seed: seed of the noise under a deterministic exploration type.
        trained_on: what the model was trained on (:class:`~torchrl_tdp.checkpoint.TrainedOn`:
            dataset, its env, observation keys, reference returns), as
            :func:`~torchrl_tdp.load_planner` passes it; read back as ``eval_env_spec``,
            ``observation_keys``, ``dataset_id`` and ``ref_scores``.
        validate: check observations, carried state and rewards for NaN/inf at every call (one
            host sync each); set ``False`` on an accelerator once inputs are known to be clean.

    The planner runs on the device of its networks (``planner.to("cuda")``); inputs are moved
    there and outputs written back on the device of the input observation, so an env on the
    CPU can drive a planner on a GPU.

    Exploration types (:func:`torchrl.envs.set_exploration_type`): ``RANDOM`` (and none set)
    samples fresh noise; ``DETERMINISTIC``, ``MODE``, ``MEAN`` and ``MEDIAN`` draw every noise of a
    decision from a generator seeded with ``deterministic_seed``, so a given observation and
    state always give the same action. Fixed noise rather than zero noise keeps the ``M``
    candidates distinct and every plan a sample the model was trained to denoise.

    Examples:
        >>> from torchrl_tdp.planners import DiffusionPlannerBase, DiffuserPlanner, TemporalDiffusionPlanner
        >>> issubclass(TemporalDiffusionPlanner, DiffusionPlannerBase), issubclass(DiffuserPlanner, DiffusionPlannerBase)
        (True, True)
    """

    diagnostic_keys: tuple[str, ...] = DIAGNOSTIC_KEYS

    def __init__(
        self,
        denoiser: nn.Module,
        value_network: nn.Module | None,
        schedule: DiffusionSchedule,
        obs_normalizer: Normalizer,
        action_normalizer: Normalizer,
        *,
        horizon: int,
        num_candidates: int = 64,
        top_m: int = 1,
        guide: GuideConfig | None = GuideConfig(),
        sampler: str = "ddpm",
        eta: float = 0.0,
        prediction: str = "epsilon",
        clip_denoised: float | None = None,
        inverse_dynamics: nn.Module | None = None,
        action_spec: TensorSpec | None = None,
        noise_scale: float = 1.0,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        is_init_key: NestedKey = "is_init",
        state_key: str = "planner",
        deterministic_seed: int = 0,
        trained_on: TrainedOn | None = None,
        validate: bool = True,
    ):
        super().__init__()
        if horizon < 1 or num_candidates < 1:
            raise ValueError(f"horizon and num_candidates must be >= 1, got horizon={horizon}, num_candidates={num_candidates}")
        if not 1 <= top_m <= num_candidates:
            raise ValueError(f"top_m must be in [1, num_candidates={num_candidates}], got {top_m}")
        if not 0 < noise_scale <= 1:
            raise ValueError(f"noise_scale must be in (0, 1], got {noise_scale}")
        if clip_denoised is not None and not 0 < clip_denoised < math.inf:
            raise ValueError(f"clip_denoised must be None or a finite number > 0, got {clip_denoised}")
        for name, net in (("denoiser", denoiser), ("value_network", value_network)):
            net_steps = getattr(getattr(net, "encoder", None), "num_steps", None)
            if net_steps is not None and net_steps != schedule.num_steps:
                raise ValueError(
                    f"the {name} was built for K = {net_steps} noise levels but the schedule has K = {schedule.num_steps}"
                )
        self.denoiser = denoiser
        self.value_network = value_network
        self.schedule = schedule
        self.obs_normalizer = obs_normalizer
        self.action_normalizer = action_normalizer
        self.inverse_dynamics = inverse_dynamics
        if inverse_dynamics is not None and horizon < 1 + self.inverse_context:
            raise ValueError(f"the inverse dynamics reads {self.inverse_context} state(s) after s_t, which a plan of "
                             f"horizon {horizon} does not hold: use horizon >= {1 + self.inverse_context}")
        self.horizon = horizon
        self.num_candidates = num_candidates
        self.top_m = top_m
        self.guide = guide if value_network is not None else None
        self.sampler = sampler
        self.eta = eta
        self.prediction = prediction
        self.clip_denoised = clip_denoised
        self.noise_scale = noise_scale
        self.observation_key = observation_key
        self.action_key = action_key
        self.is_init_key = is_init_key
        self.state_key = state_key
        self.deterministic_seed = deterministic_seed
        self.trained_on = trained_on or TrainedOn()
        self.validate = validate
        self._generator: torch.Generator | None = None
        self._warned_stateless = False
        low = high = None
        if isinstance(action_spec, Bounded):
            low, high = action_spec.space.low.float(), action_spec.space.high.float()
        self.register_buffer("action_low", low)
        self.register_buffer("action_high", high)
        names = list(self._state_shapes)
        self.in_keys = [observation_key, is_init_key] + [(state_key, k) for k in names] + self._extra_in_keys()
        self.out_keys = (
            [action_key]
            + [("next", state_key, k) for k in names]
            + [(state_key, k) for k in self.diagnostic_keys]
        )

    # -- what the model was trained on ------------------------------------------------------
    @property
    def eval_env_spec(self) -> dict | None:
        """The gymnasium ``EnvSpec`` dict of the env the training data came from."""
        return self.trained_on.eval_env_spec

    @property
    def observation_keys(self) -> tuple[str, ...]:
        """The dictionary observation entries concatenated into ``observation``, in order."""
        return self.trained_on.observation_keys

    @property
    def dataset_id(self) -> str | None:
        """The id of the dataset the model was trained on."""
        return self.trained_on.dataset_id

    @property
    def ref_scores(self) -> tuple[float, float] | None:
        """The ``(min, max)`` reference returns that normalize this task's scores."""
        return self.trained_on.ref_scores

    # -- sizes ----------------------------------------------------------------------------
    @property
    def states_only(self) -> bool:
        """Whether plans hold states only (actions from the inverse-dynamics model)."""
        return self.inverse_dynamics is not None

    @property
    def inverse_context(self) -> int:
        """How many plan states after ``s_t`` the inverse dynamics reads (its ``context``; 1 without one)."""
        return getattr(self.inverse_dynamics, "context", 1)

    @property
    def obs_dim(self) -> int:
        """The observation size, from the observation normalizer."""
        return self.obs_normalizer.dim

    @property
    def action_dim(self) -> int:
        """The action size, from the action normalizer."""
        return self.action_normalizer.dim

    @property
    def transition_dim(self) -> int:
        """``D``, a plan position's size: ``obs_dim`` (states only) or ``obs_dim + action_dim``."""
        return self.obs_dim + (0 if self.states_only else self.action_dim)

    @property
    def num_steps(self) -> int:
        """``K``, the diffusion schedule's number of noise levels."""
        return self.schedule.num_steps

    def _extra_in_keys(self) -> list[NestedKey]:
        return []

    # -- state ----------------------------------------------------------------------------
    def state_specs(self) -> dict[NestedKey, TensorSpec]:
        """Specs of the carried state, per env."""
        dtypes = self._state_dtypes
        return {
            (self.state_key, name): Unbounded(shape=shape, dtype=dtypes.get(name, torch.float32))
            for name, shape in self._state_shapes.items()
        }

    @property
    def _state_shapes(self) -> dict[str, tuple[int, ...]]:
        """Per-env shape of each carried state entry (subclasses may add entries)."""
        m, h, d = self.top_m, self.horizon, self.transition_dim
        return {"plans": (m, h, d), "plan_values": (m,), "last_value": (1,), "steps_since_replan": (1,)}

    @property
    def _state_dtypes(self) -> dict[str, torch.dtype]:
        """Dtypes of the state entries that are not float32."""
        return dict(STATE_DTYPES)

    def make_tensordict_primer(self):
        """The env transforms that give the planner what it reads: a
        :class:`~torchrl.envs.TensorDictPrimer` of its state (plus :meth:`_extra_primers`).

        A :class:`~torchrl.envs.Compose` of primers when there are several, so TorchRL's
        ``get_primers_from_module`` / ``Collector(auto_register_policy_transforms=True)`` /
        ``GymEnv(policy=planner)`` wire them and skip the ones an env already has.
        """
        from torchrl.envs import Compose, TensorDictPrimer

        primers = [TensorDictPrimer(self.state_specs(), expand_specs=True), *self._extra_primers()]
        return primers[0] if len(primers) == 1 else Compose(*primers)

    def _extra_primers(self) -> list:
        return []

    @property
    def device(self) -> torch.device:
        """The device of the planner's networks, where it plans."""
        return self.schedule.alphas_cumprod.device

    def _read_state(self, tensordict: TensorDictBase, n: int) -> dict[str, torch.Tensor] | None:
        names = list(self._state_shapes)
        keys = [(self.state_key, k) for k in names]
        present = [k in tensordict.keys(include_nested=True) for k in keys]
        if not any(present):
            return None
        if not all(present):
            missing = [k for k, p in zip(keys, present) if not p]
            raise KeyError(f"planner state is incomplete, missing {missing}; use planner.make_tensordict_primer()")
        state = {}
        shapes = self._state_shapes
        for name, key in zip(names, keys):
            value = tensordict.get(key)
            spec_shape = shapes[name]
            if tuple(value.shape[-len(spec_shape):]) != tuple(spec_shape) or value.numel() != n * math.prod(spec_shape):
                raise ValueError(
                    f"planner state {key} has shape {tuple(value.shape)}, expected [{n} observations, *{tuple(spec_shape)}]"
                )
            state[name] = value.reshape(n, *spec_shape).to(self.device)
        if self.validate:
            finite = torch.stack([torch.isfinite(v).all() for v in state.values() if v.is_floating_point()])
            if not bool(finite.all()):
                bad = [(self.state_key, k) for k, v in state.items() if v.is_floating_point() and not torch.isfinite(v).all()]
                raise ValueError(f"planner state {bad} contains NaN or infinite values")
        return state

    # -- forward --------------------------------------------------------------------------
    def _read_observation(self, tensordict: TensorDictBase) -> torch.Tensor:
        if self.observation_key not in tensordict.keys(include_nested=True):
            raise KeyError(f"observation key {self.observation_key!r} is missing from the tensordict")
        obs = tensordict.get(self.observation_key)
        if obs.shape[-1] != self.obs_dim:
            raise ValueError(
                f"observation {self.observation_key!r} has size {obs.shape[-1]}, but the planner's model "
                f"was trained on observations of size {self.obs_dim}"
            )
        if self.validate and not bool(torch.isfinite(obs).all()):
            raise ValueError(f"observation {self.observation_key!r} contains NaN or infinite values")
        return obs

    def _read_is_init(self, tensordict: TensorDictBase, state, n: int, device) -> torch.Tensor:
        """``is_init [N]``; refuses a non-initial step without the carried state."""
        has_init = self.is_init_key in tensordict.keys(include_nested=True)
        is_init = tensordict.get(self.is_init_key).reshape(n).bool().to(device) if has_init else None
        if state is not None:
            if is_init is None:
                raise KeyError(
                    f"planner state is present but {self.is_init_key!r} is not: add torchrl.envs.InitTracker() to the env"
                )
            return is_init
        if is_init is None:
            if not self._warned_stateless:
                warnings.warn(
                    f"{type(self).__name__} called without its state or {self.is_init_key!r}: every such call plans "
                    "from scratch. In an env, add planner.make_tensordict_primer() and InitTracker()",
                    stacklevel=3,
                )
                self._warned_stateless = True
            return torch.ones(n, dtype=torch.bool, device=device)
        if not bool(is_init.all()):
            raise KeyError(
                f"planner state {self.state_key!r} is missing at a step that is not an episode start: "
                "add planner.make_tensordict_primer() to the env (TorchRL drops keys its specs do not declare)"
            )
        return is_init

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = self._read_observation(tensordict)
        out_device, device = obs.device, self.device
        batch_shape = obs.shape[:-1]
        n = math.prod(batch_shape)
        state = self._read_state(tensordict, n)
        is_init = self._read_is_init(tensordict, state, n, device)
        if state is None:
            dtypes = self._state_dtypes
            state = {
                name: torch.zeros(n, *shape, dtype=dtypes.get(name, torch.float32), device=device)
                for name, shape in self._state_shapes.items()
            }
        self._generator = None
        if interaction_type() not in RANDOM_TYPES:
            self._generator = torch.Generator(device=device).manual_seed(self.deterministic_seed)
        obs_n = self.obs_normalizer.normalize(obs.reshape(n, self.obs_dim).to(device, torch.float32))
        action_n, new_state, diagnostics = self._plan(obs_n, is_init, state, tensordict)
        action = self.action_normalizer.unnormalize(action_n)
        if self.validate and not bool(torch.isfinite(action).all()):
            raise ValueError(f"{type(self).__name__} planned non-finite actions (largest |normalized observation| "
                             f"{float(obs_n.abs().max()):.3g}): the observations are far outside the data the model "
                             "was trained on, or its weights are damaged")
        if self.action_low is not None:
            action = torch.maximum(torch.minimum(action, self.action_high), self.action_low)
        tensordict.set(self.action_key, action.reshape(*batch_shape, self.action_dim).to(out_device))
        for name, value in new_state.items():
            tensordict.set(("next", self.state_key, name), value.reshape(*batch_shape, *value.shape[1:]).to(out_device))
        for name, value in diagnostics.items():
            tensordict.set((self.state_key, name), value.reshape(*batch_shape, 1).to(out_device))
        return tensordict

    def _plan(
        self, obs: torch.Tensor, is_init: torch.Tensor, state: dict[str, torch.Tensor], tensordict: TensorDictBase
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor], dict[str, torch.Tensor]]:
        """``obs [N, obs]`` normalized -> normalized action ``[N, act]``, new state, diagnostics.

        ``tensordict`` is the input as given (batch shape ``[*B]`` with ``prod(B) == N``)."""
        raise NotImplementedError

    # -- candidate denoising --------------------------------------------------------------
    def _noise(self, *shape: int, like: torch.Tensor) -> torch.Tensor:
        return self.noise_scale * torch.randn(*shape, dtype=like.dtype, device=like.device, generator=self._generator)

    def _run_stages(
        self, x: torch.Tensor, stages: list[Stage], obs: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Walk ``stages`` on candidate plans ``x [N * M, T, D]`` conditioned on ``obs [N, obs]``.

        Returns the plans and ``J`` from the last guidance step ``[N * M]`` (``None`` unguided).
        A step whose every moving position is at a level ``<= t_stopgrad`` gets no gradient, so it
        runs without the guidance calls (the result is the same); when it is the last step, ``J``
        is the one value call on its input that its guidance steps would have returned.
        """
        state = obs.repeat_interleave(x.shape[0] // obs.shape[0], dim=0)
        values, unguided_input = None, None

        def condition(z: torch.Tensor) -> torch.Tensor:
            return condition_first_state(z, state)

        for stage in stages:
            if stage.append:
                x = torch.cat([x, self._noise(x.shape[0], stage.append, self.transition_dim, like=state)], dim=1)
            if stage.renoise_from is not None:
                x = self.schedule.renoise(
                    x, stage.renoise_from.to(x.device), stage.steps[0][0].to(x.device), self._noise(*x.shape, like=x),
                    validate=False,
                )
            x = condition(x)
            for (levels, next_levels), top_level in zip(stage.steps, stage.top_moving_levels):
                guide = self.guide if self._has_gradient(top_level) else None
                unguided_input = (x, levels) if self.guide is not None and guide is None else None
                x, values = reverse_step(
                    self.denoiser, self.schedule, x, levels.to(x.device), next_levels.to(x.device),
                    condition=condition, value_fn=self.value_network, guide=guide,
                    sampler=self.sampler, eta=self.eta, prediction=self.prediction,
                    clip_denoised=self.clip_denoised, noise_scale=self.noise_scale, generator=self._generator,
                    validate=False,
                )
        if unguided_input is not None:
            values = self._values(*unguided_input)
        return x, values

    def _has_gradient(self, top_moving_level: int) -> bool:
        """Whether guidance moves any position of a step whose highest moving level is ``top_moving_level``."""
        return self.guide is not None and self.guide.n_guide_steps > 0 and top_moving_level > self.guide.t_stopgrad

    # -- training support -----------------------------------------------------------------
    def _stages(self) -> list[list[Stage]]:
        """Every stage list the planner can walk (each a denoising from its start)."""
        raise NotImplementedError

    def _ranks_by_final_value(self) -> bool:
        """Whether candidates are ranked by ``J`` of the finished plans at ``final_levels``."""
        return self.guide is None

    def visited_layouts(self) -> dict[str, list[torch.Tensor]]:
        """The level layouts the planner feeds its networks: ``{"denoiser": [...], "value": [...]}``."""
        inputs = [levels for stages in self._stages() for stage in stages for levels, _ in stage.steps]
        value = list(inputs) if self.guide is not None else []
        if self.value_network is not None and self._ranks_by_final_value():
            value.append(self.final_levels.cpu())
        return {"denoiser": inputs, "value": value}

    def check_layouts(self, denoiser_layouts, value_layouts) -> None:
        """Refuse to plan with layouts the networks never saw in training.

        ``denoiser_layouts`` / ``value_layouts``: the training
        :class:`~torchrl_tdp.diffusion.LevelSampler` of each network (or anything with a
        ``contains(levels) -> bool``).
        """
        for name, sampler in (("denoiser", denoiser_layouts), ("value", value_layouts)):
            for levels in self.visited_layouts()[name]:
                if not sampler.contains(levels):
                    raise ValueError(
                        f"{type(self).__name__} would feed the {name} the noise levels {levels.tolist()}, a layout "
                        f"its training (layout={sampler.layout!r}, crop_prob={getattr(sampler, 'crop_prob', 0)}) "
                        f"never produced: {self._layout_advice(sampler)}"
                    )

    def _layout_advice(self, sampler) -> str:
        """How to get a model that the planner's layouts fit, given its training ``sampler``."""
        if sampler.layout == "mixed" and getattr(self, "triangular_mode", None) == "growing":
            return ("triangular='growing' plans on shorter segments than the model was trained on: train with "
                    "loss.crop_prob > 0 (e.g. 0.25), or plan with triangular='full'")
        return ("train with layout='mixed' to run Diffuser-style and TDP planners on one model, or pick a planner "
                "that matches")

    def _values(self, x: torch.Tensor, levels: torch.Tensor) -> torch.Tensor:
        """``J`` of plans ``x [B, T, D]`` at ``levels [T]`` -> ``[B]`` (zeros without a value net)."""
        if self.value_network is None:
            return x.new_zeros(x.shape[0])
        with torch.no_grad():
            return self.value_network(x, levels.to(x.device).expand(x.shape[:-1])).reshape(-1)

    def _select(self, plans: torch.Tensor, values: torch.Tensor, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Top-``m`` of ``plans [N * M, T, D]`` by ``values [N * M]``, best first: ``[N, m, T, D]``, ``[N, m]``."""
        plans = plans.reshape(n, -1, *plans.shape[1:])
        values = values.reshape(n, -1)
        top_values, idx = values.topk(self.top_m, dim=1)
        top_plans = plans.gather(1, idx.view(n, self.top_m, 1, 1).expand(-1, -1, *plans.shape[2:]))
        return top_plans, top_values

    def _act(self, plan: torch.Tensor) -> torch.Tensor:
        """Normalized action of plans ``[N, T, D]``: the first action, or ``I(s_0, s_1, ..., s_c)``."""
        if self.states_only:
            with torch.no_grad():
                return self.inverse_dynamics(*plan[:, : 1 + self.inverse_context].unbind(1))
        return plan[:, 0, self.obs_dim :]
