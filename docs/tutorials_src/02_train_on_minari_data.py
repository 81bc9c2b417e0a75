"""
Train TDP on a Minari dataset
=============================

Make a small PointMaze dataset in Minari's format, train a temporal diffusion model, its value
guide and an inverse-dynamics model with the three losses on segments from a TorchRL replay
buffer, keep an exponential moving average (EMA) of the weights, and compare TDP with Diffuser
on the same model. Everything is tiny here so the page builds in seconds; the recipe
``sota-implementations/tdp/train.py`` does the same at scale.
"""
# %%
# A dataset in Minari's format
# ----------------------------
# ``generate_pointmaze`` drives PointMaze with a waypoint controller, as D4RL made maze2d, and
# writes the episodes with Minari under ``$MINARI_DATASETS_PATH``. ``load_offline_data`` reads
# any Minari id (``minari:D4RL/pointmaze/umaze-v2`` downloads the real one where there is a
# network) or a D4RL name (``d4rl:hopper-medium-v2``, through TorchRL's loader).
import os
import tempfile
import time

import torch
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

os.environ["MINARI_DATASETS_PATH"] = tempfile.mkdtemp()
from torchrl_tdp.data import SegmentDataset, load_offline_data  # noqa: E402
from torchrl_tdp.data.generate import generate_pointmaze  # noqa: E402

torch.manual_seed(0)
card = generate_pointmaze("umaze", total_steps=5_000, ref_episodes=1, progress=False,
                          dataset_id="tdp/pointmaze/umaze-tutorial-v0")
offline = load_offline_data("minari:tdp/pointmaze/umaze-tutorial-v0")
print(offline.dataset_id, len(offline.transitions), "steps in", offline.num_episodes, "episodes")

# %%
# Segments from a replay buffer
# -----------------------------
# :class:`~torchrl_tdp.data.SegmentDataset` normalizes the data, computes each step's discounted
# return-to-go (the value target) and samples ``[batch, horizon]`` segments from a TorchRL
# ``TensorDictReplayBuffer``, with a ``mask`` where a segment runs past its episode's end.
H = K = 16
data = SegmentDataset(offline, horizon=H, batch_size=32, generator=torch.Generator().manual_seed(0))
batch = data.sample()
print(batch.shape, batch["observation"].shape, batch["action"].shape, batch["value_target"].shape)

# %%
# The networks and the three losses
# ---------------------------------
# The denoiser and the value network take a noise level per position. The diffusion and value
# losses train on a mix of uniform layouts (Diffuser's) and temporal ones (TDP's), so one model
# runs both planners. The inverse-dynamics loss trains ``a_t = I(s_t, s_{t+1})``, the actor of
# the states-only variants (TDP_Inv, Decision Diffuser).
from torchrl_tdp.modules import InverseDynamics, TemporalUnet, ValueNetwork  # noqa: E402
from torchrl_tdp.objectives import InverseDynamicsLoss, TemporalDiffusionLoss, ValueGuideLoss  # noqa: E402

obs_dim, act_dim = data.obs_dim, data.action_dim
models = torch.nn.ModuleDict({
    "denoiser": TemporalUnet(obs_dim + act_dim, K, dim=16, dim_mults=(1, 2)),
    "value": ValueNetwork(obs_dim + act_dim, K, dim=16, dim_mults=(1, 2)),
    "inverse": InverseDynamics(obs_dim, act_dim, hidden_dim=64),
})
losses = {
    "loss_diffusion": TemporalDiffusionLoss(models["denoiser"], K, obs_dim, act_dim, kappa=1, layout="mixed"),
    "loss_value": ValueGuideLoss(models["value"], K, obs_dim, act_dim, kappa=1, layout="mixed"),
    "loss_inverse_dynamics": InverseDynamicsLoss(models["inverse"], obs_dim, act_dim),
}
optimizer = torch.optim.AdamW(models.parameters(), lr=1e-3)
ema = AveragedModel(models, multi_avg_fn=get_ema_multi_avg_fn(0.99), use_buffers=True)

history = []
for step in range(200):
    batch = data.sample()
    terms = {name: loss(batch)[name] for name, loss in losses.items()}
    optimizer.zero_grad()
    sum(terms.values()).backward()
    optimizer.step()
    ema.update_parameters(models)
    history.append({name: value.item() for name, value in terms.items()})
for name in losses:
    print(f"{name}: {history[0][name]:.3f} at step 1, {sum(h[name] for h in history[-20:]) / 20:.3f} over the last 20")

# %%
# TDP against Diffuser on the same model
# --------------------------------------
# Both planners are built on the EMA weights. TDP plans from scratch at an episode's start (K
# calls) and then refines its plan with kappa = 1 call a decision; Diffuser plans anew with K
# calls every decision. Here TDP replans only at the start (``replan="never"``); a real run
# calibrates the value criterion's threshold on rollouts.
from torchrl_tdp.diffusion import DiffusionSchedule  # noqa: E402
from torchrl_tdp.envs import close_env, env_from_spec, make_env  # noqa: E402
from torchrl_tdp.planners import DiffuserPlanner, TemporalDiffusionPlanner  # noqa: E402

trained = ema.module
common = dict(horizon=H, num_candidates=4)
planners = {
    "tdp": TemporalDiffusionPlanner(trained["denoiser"], trained["value"], DiffusionSchedule(K),
                                    data.obs_normalizer, data.action_normalizer, kappa=1, top_m=2, replan="never", **common),
    "diffuser": DiffuserPlanner(trained["denoiser"], trained["value"], DiffusionSchedule(K),
                                data.obs_normalizer, data.action_normalizer, **common),
}
env_id, kwargs = env_from_spec(offline.eval_env_spec)
kwargs["max_episode_steps"] = 20
for name, planner in planners.items():
    env = make_env(env_id, kwargs, num_envs=2, primer_from=planner)
    env.set_seed(0)
    start = time.perf_counter()
    rollout = env.rollout(20, planner, break_when_any_done=False)
    seconds = time.perf_counter() - start
    calls = rollout["planner", "denoise_steps"].float().mean()
    print(f"{name:8s} return {rollout['next', 'reward'].sum(-2).mean().item():6.1f}, "
          f"{rollout.numel() / seconds:6.1f} decisions/s, {calls:.2f} denoiser calls per decision")
    close_env(env)
