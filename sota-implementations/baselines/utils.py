"""``make_*`` builders of the offline-RL baselines: torchrl's IQL, CQL, TD3+BC and BC losses on the
planners' datasets, with torchrl modules and a torchrl replay buffer."""
from __future__ import annotations

import math

import torch
from omegaconf import DictConfig
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from tensordict.nn.distributions import NormalParamExtractor
from torch import nn
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers import RandomSampler
from torchrl.envs import Compose, EnvBase, ObservationNorm, RewardScaling
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MLP, ProbabilisticActor, TanhModule, TanhNormal, ValueOperator
from torchrl.objectives import BCLoss, CQLLoss, IQLLoss, LossModule, SoftUpdate, TD3BCLoss

from torchrl_tdp.data.offline import OfflineData
from torchrl_tdp.envs import env_from_spec, make_env
from torchrl_tdp.schema import ALGO_RULES, BASELINE_RULES, STOCHASTIC_ACTOR_RULES, check_config, one_of

ALGOS = ("iql", "cql", "td3bc", "bc", "bc_nll")
ACTORS = {"iql": ("tanh_normal", "deterministic"), "cql": ("tanh_normal",), "td3bc": ("deterministic",),
          "bc": ("deterministic",), "bc_nll": ("tanh_normal",)}  # the actors each method trains
BC_ALGOS = ("bc", "bc_nll")  # actor only: torchrl's BCLoss, by mean squared error / by likelihood

def validate_config(cfg: DictConfig) -> None:
    """Refuse an unknown algo, a mismatched actor or out-of-range settings before any work
    (:data:`torchrl_tdp.schema.BASELINE_RULES` and the method's :data:`~torchrl_tdp.schema.ALGO_RULES`)."""
    check_config(cfg, {"algo.name": one_of(*ALGOS)})
    if cfg.algo.actor not in ACTORS[cfg.algo.name]:
        raise ValueError(f"config algo.actor={cfg.algo.actor!r} is invalid for {cfg.algo.name}: "
                         f"it trains a {' or a '.join(ACTORS[cfg.algo.name])} actor")
    check_config(cfg, {**BASELINE_RULES, **ALGO_RULES[cfg.algo.name],
                       **(STOCHASTIC_ACTOR_RULES if cfg.algo.actor == "tanh_normal" else {})})
    if (cfg.algo.name == "bc_nll") != (cfg.algo.loss_function is None):
        raise ValueError(f"config algo.loss_function={cfg.algo.loss_function!r} is invalid for {cfg.algo.name}: "
                         + ("bc_nll's loss is the actor's -log pi(a|s) (null)" if cfg.algo.name == "bc_nll"
                            else "expected l1, l2 or smooth_l1"))
    if (cfg.evaluate.checkpoints - 1) * cfg.evaluate.checkpoint_spacing >= cfg.train.steps:
        raise ValueError(f"config evaluate.checkpoints={cfg.evaluate.checkpoints} x evaluate.checkpoint_spacing="
                         f"{cfg.evaluate.checkpoint_spacing} reach back past step 0 of train.steps={cfg.train.steps}: "
                         "fewer or closer checkpoints")


def evaluated_steps(cfg: DictConfig) -> list[int]:
    """The training steps whose actors the final evaluation averages: the last
    ``evaluate.checkpoints``, ``evaluate.checkpoint_spacing`` apart, ending at ``train.steps``."""
    last, spacing = cfg.train.steps, cfg.evaluate.checkpoint_spacing
    return [last - i * spacing for i in reversed(range(cfg.evaluate.checkpoints))]


def observation_stats(data: OfflineData) -> tuple[torch.Tensor, torch.Tensor]:
    """The dataset's observation mean and standard deviation (floored at 1e-3) ``[obs_dim]``."""
    obs = data.transitions["observation"]
    return obs.mean(0), obs.std(0).clamp_min(1e-3)


def reward_transform(cfg: DictConfig, data: OfflineData) -> tuple[float, float]:
    """The training reward's ``(scale, bias)``: ``r' = scale r + bias``. ``returns`` normalization
    scales by ``1000 / (max - min episode return)`` (IQL's and CORL's locomotion setting), then by
    ``algo.reward_multiplier``; ``algo.reward_bias`` is added last. ``(1, 0)`` without it."""
    if cfg.algo.reward_normalization == "none":
        return 1.0, 0.0
    returns = data.episode_returns()
    spread = float(returns.max() - returns.min())
    if not spread > 0:
        raise ValueError(f"dataset {data.dataset_id}: every episode has the same return, reward_normalization=returns "
                         "cannot scale by their spread (use algo.reward_normalization=none)")
    return 1000.0 / spread * cfg.algo.reward_multiplier, float(cfg.algo.reward_bias)


def make_replay_buffer(data: OfflineData, batch_size: int, obs_loc: torch.Tensor | None,
                       obs_scale: torch.Tensor | None, reward: tuple[float, float]) -> TensorDictReplayBuffer:
    """Every transition in a ``LazyTensorStorage``, sampled uniformly; observations standardized
    and rewards mapped to ``scale r + bias`` (``reward``) at sampling by torchrl transforms (the
    stored data stay as loaded)."""
    transforms = []
    if obs_loc is not None:
        transforms.append(ObservationNorm(loc=obs_loc, scale=obs_scale, in_keys=["observation", ("next", "observation")],
                                          standard_normal=True))
    rew_scale, rew_bias = reward
    if (rew_scale, rew_bias) != (1.0, 0.0):
        transforms.append(RewardScaling(loc=rew_bias, scale=rew_scale, in_keys=[("next", "reward")],
                                        standard_normal=False))
    transitions = data.transitions.exclude("episode", "step")
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(transitions.numel()), sampler=RandomSampler(),
                                    batch_size=batch_size, transform=Compose(*transforms) if transforms else None)
    buffer.extend(transitions)
    return buffer


def make_eval_env(data: OfflineData, num_envs: int, obs_loc: torch.Tensor | None, obs_scale: torch.Tensor | None,
                  max_steps: int | None = None) -> EnvBase:
    """The dataset's evaluation env, batched, with the training data's observation standardization."""
    if not data.eval_env_spec:
        raise ValueError(f"dataset {data.dataset_id} records no evaluation environment (no env spec): cannot evaluate")
    env_id, kwargs = env_from_spec(data.eval_env_spec)
    if max_steps:
        kwargs["max_episode_steps"] = max_steps
    env = make_env(env_id, kwargs, num_envs=num_envs, observation_keys=data.observation_keys)
    if obs_loc is not None:
        env = env.append_transform(ObservationNorm(loc=obs_loc, scale=obs_scale, in_keys=["observation"],
                                                   standard_normal=True))
    return env


def make_actor(cfg: DictConfig, obs_dim: int, action_spec) -> TensorDictModule:
    """``observation -> action``: a TanhNormal policy (IQL, CQL, bc_nll; evaluated at the tanh of its
    Normal's mean) or a deterministic tanh MLP scaled to the action bounds (TD3+BC, BC, IQL on Hopper)."""
    act_dim = action_spec.shape[-1]
    hidden = list(cfg.algo.hidden_sizes)
    if cfg.algo.actor == "deterministic":
        net = MLP(in_features=obs_dim, out_features=act_dim, num_cells=hidden, activation_class=nn.ReLU)
        return TensorDictSequential(
            TensorDictModule(net, in_keys=["observation"], out_keys=["param"]),
            TanhModule(in_keys=["param"], out_keys=["action"], spec=action_spec),
        )
    mlp = MLP(in_features=obs_dim, out_features=2 * act_dim, num_cells=hidden, activation_class=nn.ReLU)
    if cfg.algo.init == "corl":  # CORL's TanhGaussianPolicy: last layer xavier-uniform at gain 1e-2, log-std offset -1
        last = mlp[-1]
        nn.init.xavier_uniform_(last.weight, gain=1e-2)
        nn.init.zeros_(last.bias)
        with torch.no_grad():
            last.bias[act_dim:] = cfg.algo.actor_log_std_offset
    net = nn.Sequential(mlp, NormalParamExtractor(scale_mapping=cfg.algo.actor_scale_mapping,
                                                  scale_lb=cfg.algo.actor_scale_lb))
    return ProbabilisticActor(
        TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"], spec=action_spec, distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high, "tanh_loc": False},
        default_interaction_type=ExplorationType.RANDOM, return_log_prob=False,
    )


def make_models(cfg: DictConfig, obs_dim: int, action_spec) -> nn.ModuleDict:
    """The actor and, for the value-based methods, a Q network (and IQL's state-value network),
    of ``algo.critic_hidden_sizes``; ``algo.init=corl`` initializes the critics as CORL does."""
    act_dim = action_spec.shape[-1]
    hidden = list(cfg.algo.critic_hidden_sizes or cfg.algo.hidden_sizes)
    models = nn.ModuleDict({"actor": make_actor(cfg, obs_dim, action_spec)})
    if cfg.algo.name not in BC_ALGOS:
        models["qvalue"] = ValueOperator(critic_mlp(cfg, obs_dim + act_dim, hidden), in_keys=["observation", "action"])
    if cfg.algo.name == "iql":
        models["value"] = ValueOperator(critic_mlp(cfg, obs_dim, hidden), in_keys=["observation"])
    return models


def critic_mlp(cfg: DictConfig, in_features: int, hidden: list[int]) -> MLP:
    """``[*, in_features] -> [*, 1]`` ReLU MLP. ``algo.init=corl``: CORL's critic initialization
    (orthogonal hidden layers at gain sqrt(2), the output layer orthogonal at gain 1e-2, zero biases)."""
    mlp = MLP(in_features=in_features, out_features=1, num_cells=hidden, activation_class=nn.ReLU)
    if cfg.algo.init == "corl":
        layers = [m for m in mlp.modules() if isinstance(m, nn.Linear)]
        for layer in layers:
            nn.init.orthogonal_(layer.weight, gain=1e-2 if layer is layers[-1] else math.sqrt(2))
            nn.init.zeros_(layer.bias)
    return mlp


class PerStateCQLLoss(CQLLoss):
    """torchrl's ``CQLLoss`` with the CQL paper's conservative penalty (Kumar et al. 2020, CQL(H),
    their continuous-control code): for each state ``s`` of the batch ``[B]``, the log-sum-exp over
    all ``3 num_random`` sampled actions (uniform in [-1, 1], from pi(.|s) and from pi(.|s')), each
    less its log-density and all scored by Q at ``s``, minus Q of the data action. torchrl's
    ``cql_loss`` takes the log-sum-exp over the 3 actions of each of the ``num_random`` draws
    instead (then averages the draws), and scores pi(.|s')'s actions by Q at ``s'``."""

    def cql_loss(self, tensordict: TensorDict) -> tuple[torch.Tensor, dict]:
        keys = self.tensor_keys
        if tensordict.ndim != 1:
            raise ValueError(f"PerStateCQLLoss takes a batch of transitions [B], got batch size {tensordict.batch_size}")
        pred = torch.stack([tensordict.get(keys.pred_q1), tensordict.get(keys.pred_q2)]).squeeze(-1)  # [2, B]
        batch, n = tensordict.shape[0], self.num_random
        current, current_log_prob = self._get_policy_actions(tensordict.copy(), self.actor_network_params, n)
        following, following_log_prob = self._get_policy_actions(tensordict.get("next").copy(),
                                                                 self.actor_network_params, n)
        states = current.exclude(keys.action)  # each state repeated n times [B n]
        uniform = torch.empty_like(current.get(keys.action)).uniform_(-1, 1)
        scored = torch.cat([states.clone().set(keys.action, action)
                            for action in (uniform, current.get(keys.action), following.get(keys.action))])
        q = self._vmap_qvalue_networkN0(scored, self.qvalue_network_params).get(keys.state_action_value)
        q = q.reshape(self.num_qvalue_nets, 3, batch, n)
        uniform_log_density = torch.full_like(current_log_prob, -uniform.shape[-1] * math.log(2.0))
        log_density = torch.stack([uniform_log_density, current_log_prob.detach(),
                                   following_log_prob.detach()]).reshape(1, 3, batch, n)
        weighted = (q - log_density).permute(0, 2, 1, 3).reshape(self.num_qvalue_nets, batch, 3 * n)
        soft_max = torch.logsumexp(weighted / self.temperature, dim=-1) * self.temperature
        gaps = self.min_q_weight * (soft_max - pred)  # [2, B]
        tensordict.set(keys.cql_q1_loss, gaps[0])
        tensordict.set(keys.cql_q2_loss, gaps[1])
        return self._reduce_loss(gaps.sum(0), tensordict=tensordict), {}


class DeterministicIQLLoss(IQLLoss):
    """torchrl's ``IQLLoss`` with a deterministic actor, as CORL's IQL runs Hopper
    (``iql_deterministic``): the actor regresses the data action weighted by the clipped
    exponentiated advantage, ``min(exp(temperature (min_j Q'_j(s, a) - V(s))), 100) ||pi(s) - a||^2``
    per transition ``[B]``; the Q and value losses are ``IQLLoss``'s. The tensordict's
    ``log_prob`` holds ``-||pi(s) - a||^2`` (a unit Gaussian's log-density up to its constant),
    so ``IQLLoss.forward``'s entropy entry reads its negation."""

    def actor_loss(self, tensordict: TensorDict) -> tuple[torch.Tensor, dict]:
        keys = self.tensor_keys
        with self.actor_network_params.to_module(self.actor_network, preserve_module_state=False):
            action = self.actor_network(tensordict.select(*self.actor_network.in_keys, strict=False).copy())[keys.action]
        with torch.no_grad():
            td_q = self._vmap_qvalue_networkN0(tensordict.select(*self.qvalue_network.in_keys, strict=False),
                                                self.target_qvalue_network_params)
            min_q = td_q.get(keys.state_action_value).min(0)[0].squeeze(-1)
            td_v = tensordict.select(*self.value_network.in_keys, strict=False).detach()
            with self.value_network_params.to_module(self.value_network, preserve_module_state=False):
                self.value_network(td_v)
            weight = torch.exp((min_q - td_v.get(keys.value).squeeze(-1)) * self.temperature).clamp_max(100)
        squared_error = (action - tensordict.get(keys.action)).pow(2).sum(-1)
        tensordict.set(keys.log_prob, -squared_error.detach())
        return self._reduce_loss(weight * squared_error, tensordict=tensordict), {}


def make_loss(cfg: DictConfig, models: nn.ModuleDict, action_spec) -> tuple[LossModule, SoftUpdate | None]:
    """torchrl's loss for ``cfg.algo`` and its target-network updater (none for BC). BCLoss without
    a loss function (bc_nll) takes the negative log-likelihood of the stochastic actor."""
    a = cfg.algo
    if a.name in BC_ALGOS:
        return BCLoss(models["actor"], loss_function=a.loss_function), None
    if a.name == "iql":
        loss_class = DeterministicIQLLoss if a.actor == "deterministic" else IQLLoss
        loss = loss_class(models["actor"], models["qvalue"], models["value"], loss_function=a.loss_function,
                       temperature=a.temperature, expectile=a.expectile)
    elif a.name == "cql":
        loss_class = {"torchrl": CQLLoss, "per_state": PerStateCQLLoss}[a.penalty]
        loss = loss_class(models["actor"], models["qvalue"], loss_function=a.loss_function,
                          temperature=a.temperature, min_q_weight=a.min_q_weight, max_q_backup=a.max_q_backup,
                          deterministic_backup=a.deterministic_backup, num_random=a.num_random,
                          with_lagrange=a.with_lagrange, lagrange_thresh=a.lagrange_thresh, action_spec=action_spec)
    else:
        loss = TD3BCLoss(models["actor"], models["qvalue"], action_spec=action_spec, alpha=a.alpha,
                         policy_noise=a.policy_noise, noise_clip=a.noise_clip, loss_function=a.loss_function)
    loss.make_value_estimator(gamma=a.gamma)
    return loss, SoftUpdate(loss, tau=a.tau)


def make_optimizers(cfg: DictConfig, loss: LossModule) -> dict[str, torch.optim.Optimizer]:
    """One Adam per trained part: ``actor`` (lr ``algo.actor_lr``), ``critic`` (Q and value
    networks, ``algo.critic_lr``) and CQL's entropy temperature ``alpha`` (``algo.alpha_lr``)."""
    parts = {"actor": list(loss.actor_network_params.flatten_keys().values())}
    if cfg.algo.name not in BC_ALGOS:
        critic = list(loss.qvalue_network_params.flatten_keys().values())
        if cfg.algo.name == "iql":
            critic += list(loss.value_network_params.flatten_keys().values())
        parts["critic"] = critic
    if cfg.algo.name == "cql":
        parts["alpha"] = [loss.log_alpha] + ([loss.log_alpha_prime] if cfg.algo.with_lagrange else [])
    lrs = {"actor": cfg.algo.actor_lr, "critic": cfg.algo.get("critic_lr"), "alpha": cfg.algo.get("alpha_lr")}
    return {name: torch.optim.Adam(params, lr=lrs[name]) for name, params in parts.items()}


def make_actor_schedule(cfg: DictConfig, optimizer: torch.optim.Optimizer):
    """IQL's cosine decay of the actor's learning rate over ``algo.actor_cosine_steps`` (null:
    ``train.steps``); ``None`` without it."""
    if not cfg.algo.actor_cosine:
        return None
    return torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=cfg.algo.actor_cosine_steps or cfg.train.steps)


def loss_terms(cfg: DictConfig, loss: LossModule, batch: TensorDict, step: int) -> dict[str, torch.Tensor]:
    """The loss terms optimized at ``step`` (1-based) and the values logged with them.

    IQL: actor, Q and value losses. CQL: Q plus the conservative penalty, the entropy
    temperature, and the actor by behaviour cloning for ``bc_steps`` steps, then by SAC's
    objective; the Lagrange multiplier alpha' learns from the penalty without training Q by it
    (summed into one backward, ``CQLLoss``'s ``loss_alpha_prime`` would push Q by -alpha' times the
    penalty's gradient, widening the gap it should close; torchrl's recipe drops that gradient by
    zeroing Q's before Q's own backward). TD3+BC: the Q loss at every step, the actor every
    ``policy_update_delay`` steps.
    """
    name = cfg.algo.name
    if name == "td3bc":
        q_loss, metadata = loss.qvalue_loss(batch)
        terms = {"loss_qvalue": q_loss}
        if step % cfg.algo.policy_update_delay == 0:
            terms["loss_actor"], actor_meta = loss.actor_loss(batch)
            metadata = {**metadata, **actor_meta}
        return {**terms, **{k: v.mean() for k, v in metadata.items() if k in ("bc_loss", "lmbd")}}
    out = loss(batch)
    if name == "cql":
        actor = out["loss_actor_bc"] if step <= cfg.algo.bc_steps else out["loss_actor"]
        terms = {"loss_actor": actor, "loss_qvalue": out["loss_qvalue"], "loss_cql": out["loss_cql"],
                 "loss_alpha": out["loss_alpha"], "alpha": out["alpha"]}
        if cfg.algo.with_lagrange:  # on the penalties detached: CQLLoss's own term reaches Q, as -alpha' x the penalty
            gaps = batch.select(loss.tensor_keys.cql_q1_loss, loss.tensor_keys.cql_q2_loss).detach()
            terms["loss_alpha_prime"] = loss.alpha_prime_loss(gaps)[0].mean()
        return terms
    return {k: out[k] for k in out.keys() if k.startswith("loss_")}


def q_diagnostics(loss: LossModule, batch: TensorDict) -> dict[str, float]:
    """The batch's mean Q (the smaller of the critics) at its data actions (``q_data``) and at the
    actor's deterministic actions on the same states (``q_policy``): ``q_policy`` far above
    ``q_data`` is a critic overestimating the actions the data do not hold."""
    obs = batch.select("observation")
    key = loss.tensor_keys.state_action_value
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        actions = {"q_data": batch["action"], "q_policy": loss.actor_network(obs.clone())["action"]}
        values = {}
        for name, action in actions.items():
            qs = []
            for i in range(loss.num_qvalue_nets):
                with loss.qvalue_network_params[i].to_module(loss.qvalue_network):
                    qs.append(loss.qvalue_network(obs.clone().set("action", action))[key])
            values[name] = float(torch.stack(qs).min(0).values.mean())
    return {**values, "q_policy_minus_data": values["q_policy"] - values["q_data"]}


class Update:
    """One training step of the method, in one place: its loss terms at the step (:func:`loss_terms`),
    backward through their sum, every optimizer's step, the actor's learning-rate schedule and the
    target networks' soft update (every step; TD3+BC's with its actor).

    ``update(batch, step)`` makes training step ``step`` (1-based) and returns the terms. A
    non-finite term raises ``FloatingPointError`` before any optimizer steps.
    """

    def __init__(self, cfg: DictConfig, loss: LossModule, optimizers: dict[str, torch.optim.Optimizer],
                 schedule: torch.optim.lr_scheduler.LRScheduler | None, target_update: SoftUpdate | None):
        self.cfg, self.loss, self.optimizers, self.schedule, self.target_update = (
            cfg, loss, optimizers, schedule, target_update)

    def __call__(self, batch: TensorDict, step: int) -> dict[str, torch.Tensor]:
        terms = loss_terms(self.cfg, self.loss, batch, step)
        if not all(math.isfinite(float(v.detach())) for v in terms.values()):
            raise FloatingPointError(f"training diverged at step {step}: non-finite "
                                     + ", ".join(f"{k}={float(v):.4g}" for k, v in terms.items()))
        for opt in self.optimizers.values():
            opt.zero_grad(set_to_none=True)
        sum(v for k, v in terms.items() if k.startswith("loss_")).backward()
        for opt in self.optimizers.values():
            opt.step()
        if self.schedule is not None:
            self.schedule.step()
        if self.target_update is not None and (self.cfg.algo.name != "td3bc"
                                               or step % self.cfg.algo.policy_update_delay == 0):
            self.target_update.step()
        return terms
