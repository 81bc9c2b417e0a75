"""Decision Diffuser: classifier-free guidance, its planner, its loss and its recipe."""
import pytest
import torch
from torch import nn

from test_planners import ACT, H, HOPPER_ACTIONS, K, OBS, Recording, _decide, hopper
from torchrl_tdp.data import Normalizer
from torchrl_tdp.diffusion import DiffusionSchedule
from torchrl_tdp.modules import ClassifierFreeGuidance, InverseDynamics, TemporalUnet
from torchrl_tdp.objectives import TemporalDiffusionLoss
from torchrl_tdp.planners import DecisionDiffuserPlanner, TemporalDiffusionPlanner


class ToyConditioned(nn.Module):
    """out = condition where conditioned, -1 where null (broadcast over the plan)."""

    def forward(self, x, levels, condition=None, condition_mask=None):
        value = torch.where(condition_mask.unsqueeze(-1), condition, torch.full_like(condition, -1.0))
        return value.unsqueeze(1).expand(x.shape[0], x.shape[1], 1).expand_as(x)


@pytest.mark.parametrize("weight", [0.0, 1.0, 1.2, 3.0])
def test_classifier_free_guidance_closed_form(weight):
    cfg = ClassifierFreeGuidance(ToyConditioned(), torch.tensor([2.0]), weight)
    out = cfg(torch.zeros(5, 4, 3), torch.zeros(5, 4, dtype=torch.long))
    # w = 0: the unconditional model (-1); w = 1: the conditional one (2); else -1 + w * 3
    torch.testing.assert_close(out, torch.full((5, 4, 3), -1.0 + weight * 3.0))


def _dd(num_candidates=2, **kw):
    denoiser = Recording(TemporalUnet(OBS, K, dim=8, dim_mults=(1, 2), condition_dim=1))
    denoiser.encoder = denoiser.net.encoder
    norms = Normalizer(torch.zeros(OBS), torch.ones(OBS)), Normalizer(torch.zeros(ACT), torch.ones(ACT))
    planner = DecisionDiffuserPlanner(denoiser, DiffusionSchedule(K), *norms, inverse_dynamics=InverseDynamics(OBS, ACT, 8),
                                      target_return=30.0, condition_scale=40.0, horizon=H, num_candidates=num_candidates,
                                      action_spec=HOPPER_ACTIONS, **kw)
    planner.denoiser.calls = denoiser.calls  # the recording inside the guidance wrapper
    return planner


def test_decision_diffuser_batches_both_passes_into_one_call():
    planner = _dd()
    steps = _decide(planner, 3)
    assert [calls for _, calls, _ in steps] == [K, K, K]
    # one call per denoising step, on the conditioned and the null copy of the 2 plans together
    assert all(shape == (2 * 2, H, OBS) for _, _, shapes in steps for shape in shapes)
    every2 = _decide(_dd(replan_interval=2), 4)
    assert [calls for _, calls, _ in every2] == [K, 0, K, 0]
    ddim = _decide(_dd(stride=4, sampler="ddim"), 2)
    assert [calls for _, calls, _ in ddim] == [2, 2]


def test_decision_diffuser_refuses_models_it_cannot_run():
    norms = Normalizer(torch.zeros(OBS), torch.ones(OBS)), Normalizer(torch.zeros(ACT), torch.ones(ACT))
    with pytest.raises(ValueError, match="conditioned"):
        DecisionDiffuserPlanner(TemporalUnet(OBS, K, dim=8, dim_mults=(1, 2)), DiffusionSchedule(K), *norms,
                                inverse_dynamics=InverseDynamics(OBS, ACT, 8), target_return=1.0, horizon=H)
    with pytest.raises(ValueError, match="inverse_dynamics"):
        DecisionDiffuserPlanner(TemporalUnet(OBS, K, dim=8, dim_mults=(1, 2), condition_dim=1), DiffusionSchedule(K), *norms,
                                inverse_dynamics=None, target_return=1.0, horizon=H)


def test_decision_diffuser_in_batched_envs_resets_on_episode_start():
    planner = _dd(num_candidates=1, replan_interval=3)
    env = hopper(planner, n_envs=2)
    env.set_seed(0)
    planner.denoiser.calls.clear()
    td = env.rollout(4, planner, break_when_any_done=False)
    assert td.shape == (2, 4)
    assert td["planner", "denoise_steps"][..., 0].tolist() == [[K, 0, 0, K]] * 2
    assert {c[0] for c in planner.denoiser.calls} == {2 * 2}  # 2 envs x 1 plan, conditioned and null
    assert bool(td["planner", "replanned"][:, 0].all())


def _direction_segments(n: int, generator: torch.Generator):
    """Plans that go up or down from 0; only the condition (the return) says which."""
    from tensordict import TensorDict

    direction = torch.randint(0, 2, (n, 1, 1), generator=generator).float() * 2 - 1
    obs = direction * 0.3 * torch.arange(H).view(1, H, 1).expand(n, H, OBS)
    return TensorDict({"observation": obs, "value_target": (direction * 10).expand(n, H, 1)}, [n, H])


def test_conditioned_loss_learns_to_use_the_condition():
    torch.manual_seed(0)
    net = TemporalUnet(OBS, K, dim=8, dim_mults=(1, 2), condition_dim=1)
    loss = TemporalDiffusionLoss(net, K, OBS, ACT, states_only=True, prediction="x0", condition_dropout=0.25,
                                 condition_scale=10.0)
    loss.set_keys(condition="value_target")
    assert "value_target" in loss.in_keys
    g = torch.Generator().manual_seed(0)
    batch = _direction_segments(64, g)
    cond, keep = loss._condition(batch, 64, H, torch.device("cpu"))
    torch.testing.assert_close(cond, batch["value_target"][:, 0] / 10)
    assert 0.1 < 1 - keep.float().mean() < 0.45
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    for _ in range(100):
        value = loss(_direction_segments(64, g))["loss_diffusion"]
        opt.zero_grad()
        value.backward()
        opt.step()
    test = _direction_segments(256, g)
    errors = {}
    for dropout in (0.0, 1.0):
        loss.condition_dropout = dropout
        torch.manual_seed(1)
        errors[dropout] = float(loss(test)["loss_diffusion"].detach())
    # told the direction, the model denoises far better than with the condition dropped
    assert errors[0.0] < 0.5 * errors[1.0], errors
    with pytest.raises(KeyError, match="condition"):
        loss(test.exclude("value_target"))


def test_tdp_runs_a_classifier_free_guided_model():
    """TDP driven by the return (no value gradient): the guided denoiser is just a network to it."""
    cfg = ClassifierFreeGuidance(Recording(TemporalUnet(OBS, K, dim=8, dim_mults=(1, 2), condition_dim=1)), torch.tensor([0.8]))
    norms = Normalizer(torch.zeros(OBS), torch.ones(OBS)), Normalizer(torch.zeros(ACT), torch.ones(ACT))
    planner = TemporalDiffusionPlanner(cfg, None, DiffusionSchedule(K), *norms, horizon=H, num_candidates=2, top_m=1,
                                       inverse_dynamics=InverseDynamics(OBS, ACT, 8), replan="interval", interval=4,
                                       guide=None)
    planner.denoiser.calls = planner.denoiser.denoiser.calls
    steps = _decide(planner, 5)
    assert [calls for _, calls, _ in steps] == [K, 2, 2, 2, K]
