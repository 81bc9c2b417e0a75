"""
TDP inside a TorchRL pipeline
=============================

A planner is a stateful TensorDict module: it reads ``observation`` and ``is_init``, writes
``action``, and carries its plans in ``("planner", ...)`` from one step to the next, as TorchRL's
``LSTMModule`` carries its hidden state. So it runs wherever a TorchRL policy runs: batched and
parallel envs, collectors, exploration types, another device, an env with its own keys.
"""
# %%
# A parallel batch of envs
# ------------------------
# ``make_env(..., num_envs=n, parallel=True)`` builds a ``ParallelEnv`` (one process per env);
# the planner plans the whole batch in one network call per denoising step. Workers started by
# ``fork`` inherit this process; with ``spawn`` (torchrl's default) each imports the script again,
# so the code that starts them must sit under ``if __name__ == "__main__"``.
import torch
from torchrl.collectors import Collector
from torchrl.envs import ExplorationType, GymEnv, InitTracker, RenameTransform, TransformedEnv, set_exploration_type

from torchrl_tdp.envs import close_env, env_from_spec, make_base_env, make_env
from torchrl_tdp.zoo import zoo_planner

torch.manual_seed(0)
planner = zoo_planner("hopper_medium-cpu-s0", "tdp", num_candidates=4, top_m=2)
env_id, kwargs = env_from_spec(planner.eval_env_spec)
env = make_env(env_id, kwargs, num_envs=2, parallel=True, mp_start_method="fork", primer_from=planner)
rollout = env.rollout(10, planner)
print(rollout.batch_size, rollout["action"].shape, rollout["next", "planner", "plans"].shape)
close_env(env)

# %%
# A collector
# -----------
# TorchRL's ``Collector`` registers the planner's transforms itself (its state primer and the
# ``previous_reward`` the value criterion reads) on a plain env, from
# ``planner.make_tensordict_primer()``.
collector = Collector(lambda: make_base_env(env_id, kwargs), planner, frames_per_batch=8, total_frames=16,
                      auto_register_policy_transforms=True)
for batch in collector:
    print(batch.batch_size, batch["planner", "denoise_steps"].view(-1).tolist())
collector.shutdown()

# %%
# Exploration types
# -----------------
# Under ``RANDOM`` (the default) every decision samples fresh noise. Under ``DETERMINISTIC``
# (or ``MODE``, ``MEAN``) the noise of a decision comes from a fixed seed, so the same
# observation and state always give the same action, as a deterministic policy should.
env = make_env(env_id, kwargs, primer_from=planner)
start = env.reset()
with set_exploration_type(ExplorationType.DETERMINISTIC):
    first, second = planner(start.clone())["action"], planner(start.clone())["action"]
print("deterministic:", torch.equal(first, second))
print("random:", torch.equal(planner(start.clone())["action"], planner(start.clone())["action"]))
close_env(env)

# %%
# A device
# --------
# The planner runs on the device of its networks; observations and state are moved there and
# actions written back on the env's device, so a CPU env can drive a planner on a GPU.
device = "cuda" if torch.cuda.is_available() else "cpu"
planner.to(device)
env = make_env(env_id, kwargs, primer_from=planner)
print(planner.device, env.rollout(3, planner)["action"].device)
close_env(env)

# %%
# An env with its own observation key
# -----------------------------------
# Keys are settings of the planner (``observation_key``, ``action_key``, ``is_init_key``), as
# TorchRL modules name their ``in_keys``. Here the env calls its observation ``state``.
custom = TransformedEnv(GymEnv(env_id), RenameTransform(["observation"], ["state"], create_copy=False))
custom.append_transform(InitTracker())
state_planner = zoo_planner("hopper_medium-cpu-s0", "tdp", num_candidates=4, top_m=2, observation_key="state")
custom.append_transform(state_planner.make_tensordict_primer())
rollout = custom.rollout(5, state_planner)
print(sorted(k for k in rollout.keys() if isinstance(k, str)))
close_env(custom)
