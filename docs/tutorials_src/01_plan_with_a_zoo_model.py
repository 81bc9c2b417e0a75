"""
Plan with a zoo model
=====================

Load a trained TDP planner from the model zoo, roll it out in a TorchRL environment, and look
at the noise levels of the plan it carries from one decision to the next.
"""
# %%
# Load the planner
# ----------------
# :func:`~torchrl_tdp.zoo.zoo_planner` loads a zoo checkpoint (checked against its sha256 in
# ``zoo/manifest.json``) into a ready planner, with the settings its Table 1 cell ran with
# (here the replanning threshold calibrated on rollouts). Keyword arguments override them: 8
# candidates instead of 16 keep this page fast.
import time

import matplotlib.pyplot as plt
import torch

from torchrl_tdp.envs import close_env, env_from_spec, make_env, normalized_score
from torchrl_tdp.zoo import zoo_planner

torch.manual_seed(0)
planner = zoo_planner("hopper_medium-cpu-s0", "tdp", num_candidates=8, top_m=2)
print(type(planner).__name__, "horizon", planner.horizon, "kappa", planner.kappa,
      "K", planner.num_steps, "threshold", round(planner.threshold, 2))

# %%
# Roll it out
# -----------
# The checkpoint records the env its dataset came from. ``make_env`` builds it as a TorchRL env
# and appends the planner's state primer (the carried plans) and the ``previous_reward`` its
# value criterion reads. The planner is a TensorDict module, so ``env.rollout`` runs it as is.
env_id, kwargs = env_from_spec(planner.eval_env_spec)
env = make_env(env_id, kwargs, primer_from=planner)
env.set_seed(0)
start = time.perf_counter()
rollout = env.rollout(100, planner)
elapsed = time.perf_counter() - start
episode_return = rollout["next", "reward"].sum().item()
print(f"{rollout.shape[-1]} decisions at {rollout.shape[-1] / elapsed:.1f} decisions/s, return {episode_return:.0f} "
      f"(normalized {normalized_score(episode_return, *planner.ref_scores):.1f} over these steps)")
replans = rollout["planner", "replanned"].sum().item()
calls = rollout["planner", "denoise_steps"].float().mean().item()
print(f"{replans} fresh plans, {calls:.2f} denoiser calls per decision (a fresh plan costs K = {planner.num_steps})")

# %%
# The levels of a plan
# --------------------
# TDP keeps the near future clean and the far future noisy: after every decision, position ``i``
# of the carried plan sits at noise level ``i * kappa``. A fresh (triangular) plan walks there
# from pure noise in ``K`` calls; each refinement then shifts the plan by one position, appends
# pure noise at the end and walks back in ``kappa`` calls. Below: the levels of every call of a
# fresh plan and of one refinement, and the carried plan itself (its normalized states, best
# candidate) at the end of the rollout.
from torchrl_tdp.diffusion import refinement_schedule, triangular_schedule  # noqa: E402

h, kappa, k = planner.horizon, planner.kappa, planner.num_steps
fresh = torch.stack([levels for stage in triangular_schedule(h, kappa, k) for levels, _ in stage.steps])
refine = torch.stack([levels for levels, _ in refinement_schedule(h, kappa, k).steps])
plan = rollout[-1]["next", "planner", "plans"][0, :, :planner.obs_dim]

fig, axes = plt.subplots(1, 3, figsize=(11, 3.2), constrained_layout=True)
for ax, levels, title in ((axes[0], fresh, "fresh plan: K calls"), (axes[1], refine, "refinement: kappa calls")):
    image = ax.imshow(levels, aspect="auto", cmap="magma_r", vmin=0, vmax=k)
    ax.set(title=title, xlabel="plan position", ylabel="call")
fig.colorbar(image, ax=axes[:2], label="noise level")
axes[2].imshow(plan.T, aspect="auto", cmap="coolwarm", vmin=-2, vmax=2)
axes[2].set(title="carried plan (normalized states)", xlabel="plan position", ylabel="state dimension")
plt.show()
close_env(env)
