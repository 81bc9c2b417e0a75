import pytest
import torch
from tensordict import TensorDict

from torchrl_tdp.diffusion import DiffusionSchedule
from torchrl_tdp.modules import InverseDynamics, TemporalUnet, ValueNetwork
from torchrl_tdp.objectives import InverseDynamicsLoss, TemporalDiffusionLoss, ValueGuideLoss

OBS, ACT, H, K = 2, 1, 8, 8


def toy_segments(n: int, generator: torch.Generator) -> TensorDict:
    """Point mass ``s' = s + 0.2 a`` with a constant action per segment.

    The value target is a function of the first state, which stays clean under every noise
    layout, so a value guide can reach it exactly.
    """
    start = torch.randn(n, 1, OBS, generator=generator) * 0.5
    action = torch.rand(n, 1, 1, generator=generator) * 2 - 1
    steps = torch.arange(H).view(1, H, 1).float()
    obs = start + 0.2 * action * steps
    mask = torch.ones(n, H, dtype=torch.bool)
    mask[: n // 4, -2:] = False
    return TensorDict(
        {"observation": obs, "action": action.expand(n, H, 1), "mask": mask, "value_target": (start[..., :1] - 0.5 * start[..., 1:]).expand(n, H, 1)},
        batch_size=[n, H],
    )


def _train(loss, data_fn, steps, lr):
    opt = torch.optim.Adam(loss.parameters(), lr=lr)
    g = torch.Generator().manual_seed(0)
    history = []
    for _ in range(steps):
        out = loss(data_fn(g))
        total = sum(v for k, v in out.items() if k.startswith("loss_"))
        opt.zero_grad()
        total.backward()
        opt.step()
        history.append(float(total.detach()))
    return history


@pytest.mark.parametrize("layout", ["temporal", "mixed"])
def test_diffusion_loss_halves(layout):
    net = TemporalUnet(OBS + ACT, K, dim=16, dim_mults=(1, 2))
    loss = TemporalDiffusionLoss(net, K, OBS, ACT, kappa=1, layout=layout)
    hist = _train(loss, lambda g: toy_segments(64, g), 150, 2e-3)
    first, last = sum(hist[:20]) / 20, sum(hist[-20:]) / 20
    assert last < 0.5 * first, (first, last)


def test_diffusion_loss_x0_prediction_states_only():
    net = TemporalUnet(OBS, K, dim=16, dim_mults=(1, 2))
    loss = TemporalDiffusionLoss(net, K, OBS, ACT, kappa=2, prediction="x0", states_only=True)
    assert loss.positions_per_level == 2
    hist = _train(loss, lambda g: toy_segments(64, g), 300, 2e-3)
    assert sum(hist[-20:]) < 0.5 * sum(hist[:20])


def test_value_loss_reaches_known_targets():
    value = ValueNetwork(OBS + ACT, K, dim=16, dim_mults=(1, 2), hidden_dim=32)
    loss = ValueGuideLoss(value, K, OBS, ACT, layout="temporal")
    hist = _train(loss, lambda g: toy_segments(64, g), 150, 2e-3)
    # targets have variance 0.25 * 1.25 ~ 0.31
    assert sum(hist[:5]) / 5 > 0.2
    assert sum(hist[-20:]) / 20 < 0.03


def test_inverse_dynamics_loss_learns_the_toy():
    inv = InverseDynamics(OBS, ACT, hidden_dim=32)
    loss = InverseDynamicsLoss(inv, OBS, ACT)
    hist = _train(loss, lambda g: toy_segments(64, g), 300, 3e-3)
    assert sum(hist[-20:]) / 20 < 0.5 * sum(hist[:20]) / 20
    assert sum(hist[-20:]) / 20 < 0.02


def test_mask_excludes_padded_steps():
    net = TemporalUnet(OBS + ACT, K, dim=8, dim_mults=(1, 2))
    loss = TemporalDiffusionLoss(net, K, OBS, ACT)
    mask = torch.ones(2, H, dtype=torch.bool)
    mask[:, 3:] = False
    levels = torch.full((2, H), 3)
    levels[1, 2] = 0  # a clean position has nothing to learn
    w = loss._weights(mask, levels)
    assert bool((w[:, 3:] == 0).all())
    assert bool((w[:, 0, :OBS] == 0).all()) and bool((w[:, 0, OBS:] == 10).all())
    assert bool((w[0, 1:3] == 1).all()) and bool((w[1, 1] == 1).all()) and bool((w[1, 2] == 0).all())


def test_set_keys_renames():
    g = torch.Generator().manual_seed(0)
    td = toy_segments(8, g)
    renamed = TensorDict(
        {"obs": td["observation"], "act": td["action"], "valid": td["mask"], "ret": td["value_target"]},
        batch_size=td.batch_size,
    )
    diff = TemporalDiffusionLoss(TemporalUnet(OBS + ACT, K, dim=8, dim_mults=(1, 2)), K, OBS, ACT)
    diff.set_keys(observation="obs", action="act", mask="valid")
    assert "loss_diffusion" in diff(renamed).keys()
    value = ValueGuideLoss(ValueNetwork(OBS + ACT, K, dim=8, dim_mults=(1, 2), hidden_dim=8), K, OBS, ACT)
    value.set_keys(observation="obs", action="act", value_target="ret")
    assert "loss_value" in value(renamed).keys()
    inv = InverseDynamicsLoss(InverseDynamics(OBS, ACT, hidden_dim=8), OBS, ACT)
    inv.set_keys(observation="obs", action="act", mask="valid")
    assert "loss_inverse_dynamics" in inv(renamed).keys()
    with pytest.raises(ValueError, match="not an accepted"):
        diff.set_keys(reward="r")
    with pytest.raises(ValueError, match="not an accepted"):
        diff.set_keys(value_target="ret")  # the diffusion loss reads no value target


def test_bad_batches_are_named():
    g = torch.Generator().manual_seed(0)
    loss = TemporalDiffusionLoss(TemporalUnet(OBS + ACT, K, dim=8, dim_mults=(1, 2)), K, OBS, ACT)
    td = toy_segments(8, g)
    wrong = td.clone()
    wrong["observation"] = torch.randn(8, H, OBS + 1)
    with pytest.raises(ValueError, match="observation.*last dimension 3, expected 2"):
        loss(wrong)
    nan = td.clone()
    nan["action"][0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="action.*NaN"):
        loss(nan)
    with pytest.raises(KeyError, match="action key 'action' is missing"):
        loss(td.exclude("action"))
    value = ValueGuideLoss(ValueNetwork(OBS + ACT, K, dim=8, dim_mults=(1, 2), hidden_dim=8), K, OBS, ACT)
    with pytest.raises(KeyError, match="value_target"):
        value(td.exclude("value_target"))
    with pytest.raises(ValueError, match="unknown layout"):
        TemporalDiffusionLoss(TemporalUnet(OBS + ACT, K, dim=8, dim_mults=(1, 2)), K, OBS, ACT, layout="bad")
    inconsistent = TemporalDiffusionLoss(TemporalUnet(OBS + ACT, 10, dim=8, dim_mults=(1, 2)), 10, OBS, ACT, kappa=1)
    with pytest.raises(ValueError, match="num_steps=8"):
        inconsistent(td)


@pytest.mark.parametrize("layout,ppl", [("mixed", 1), ("temporal", 2)])
def test_scalar_conditioning_refuses_layouts_it_cannot_tell_apart(layout, ppl):
    d = OBS if ppl == 2 else OBS + ACT
    net = TemporalUnet(d, K, dim=8, dim_mults=(1, 2), level_conditioning="scalar")
    with pytest.raises(ValueError, match="scalar level conditioning"):
        TemporalDiffusionLoss(net, K, OBS, ACT, layout=layout, states_only=ppl == 2)
    value = ValueNetwork(d, K, dim=8, dim_mults=(1, 2), hidden_dim=8, level_conditioning="scalar")
    with pytest.raises(ValueError, match="scalar level conditioning"):
        ValueGuideLoss(value, K, OBS, ACT, layout=layout, states_only=ppl == 2)
    TemporalDiffusionLoss(TemporalUnet(OBS + ACT, K, dim=8, dim_mults=(1, 2), level_conditioning="scalar"), K, OBS, ACT,
                          layout="temporal")


def test_triangular_crop_is_tied_to_the_level():
    torch.manual_seed(0)
    net = TemporalUnet(OBS + ACT, K, dim=8, dim_mults=(1, 2))
    loss = TemporalDiffusionLoss(net, K, OBS, ACT, layout="mixed", crop_prob=1.0)
    td = toy_segments(16, torch.Generator().manual_seed(0))
    for _ in range(5):
        out = loss(td)
        horizon = int(out["horizon"])
        assert horizon < H
        # K = H * kappa with kappa 1: a plan of length L starts at level K - L + 1
        assert float(out["mean_level"]) == pytest.approx(K - (horizon - 1) / 2)


def test_inverse_dynamics_loss_reductions_and_leading_dims():
    g = torch.Generator().manual_seed(0)
    td = toy_segments(8, g)
    inv = InverseDynamics(OBS, ACT, hidden_dim=8)
    mean = InverseDynamicsLoss(inv, OBS, ACT)(td)["loss_inverse_dynamics"]
    torch.testing.assert_close(InverseDynamicsLoss(inv, OBS, ACT)(td.reshape(2, 4, H))["loss_inverse_dynamics"], mean)
    per_pair = InverseDynamicsLoss(inv, OBS, ACT, reduction="none")(td.reshape(2, 4, H))["loss_inverse_dynamics"]
    assert per_pair.shape == (2, 4, H - 1, ACT)
    valid = (td["mask"][:, :-1] & td["mask"][:, 1:]).reshape(2, 4, H - 1)
    torch.testing.assert_close(per_pair.sum() / valid.sum(), mean)


def test_inverse_dynamics_loss_with_context_two_is_the_mean_over_triples_of_real_steps():
    g = torch.Generator().manual_seed(0)
    td = toy_segments(8, g)
    td["mask"][0, 5:] = False  # the first segment's triples that reach step 5 do not count
    inv = InverseDynamics(OBS, ACT, hidden_dim=8, context=2)
    per_triple = InverseDynamicsLoss(inv, OBS, ACT, reduction="none")(td)["loss_inverse_dynamics"]
    assert per_triple.shape == (8, H - 2, ACT)
    obs, act = td["observation"], td["action"]
    with torch.no_grad():
        expected = (inv(obs[:, :-2], obs[:, 1:-1], obs[:, 2:]) - act[:, :-2]) ** 2
    valid = td["mask"][:, :-2] & td["mask"][:, 1:-1] & td["mask"][:, 2:]
    assert valid[0].tolist() == [True] * 3 + [False] * (H - 5)
    torch.testing.assert_close(per_triple, expected * valid.unsqueeze(-1))
    mean = InverseDynamicsLoss(inv, OBS, ACT)(td)["loss_inverse_dynamics"]
    torch.testing.assert_close(mean, per_triple.sum() / (valid.sum() * ACT))
    with pytest.raises(ValueError, match="at least 3 steps"):
        InverseDynamicsLoss(inv, OBS, ACT)(td[:, :2])


def test_inverse_dynamics_loss_reads_each_input_at_its_noise_level():
    td = toy_segments(8, torch.Generator().manual_seed(0))
    inv = InverseDynamics(OBS, ACT, hidden_dim=8, context=2)
    schedule = DiffusionSchedule(K)
    noised = InverseDynamicsLoss(inv, OBS, ACT, reduction="none", input_levels=(0, 0, 2), schedule=schedule)
    torch.manual_seed(3)
    per_triple = noised(td)["loss_inverse_dynamics"]
    obs, act = td["observation"], td["action"]
    torch.manual_seed(3)
    noise = torch.randn_like(obs[:, 2:])
    abar = schedule.alphas_cumprod[2]
    valid = (td["mask"][:, :-2] & td["mask"][:, 1:-1] & td["mask"][:, 2:]).unsqueeze(-1)
    with torch.no_grad():  # q(s_t+2 at level 2 | s_t+2); s_t and s_t+1 clean
        expected = (inv(obs[:, :-2], obs[:, 1:-1], abar.sqrt() * obs[:, 2:] + (1 - abar).sqrt() * noise) - act[:, :-2]) ** 2
    torch.testing.assert_close(per_triple, expected * valid)
    clean = InverseDynamicsLoss(inv, OBS, ACT, reduction="none")(td)["loss_inverse_dynamics"]
    assert not torch.allclose(per_triple, clean)
    at_zero = InverseDynamicsLoss(inv, OBS, ACT, reduction="none", input_levels=(0, 0, 0), schedule=schedule)
    torch.testing.assert_close(at_zero(td)["loss_inverse_dynamics"], clean)
    with pytest.raises(ValueError, match="2 levels for an inverse dynamics reading 3 states"):
        InverseDynamicsLoss(inv, OBS, ACT, input_levels=(0, 2), schedule=schedule)
    with pytest.raises(ValueError, match="pass the diffusion schedule"):
        InverseDynamicsLoss(inv, OBS, ACT, input_levels=(0, 0, 2))
    with pytest.raises(ValueError, match="must lie in 0..8"):
        InverseDynamicsLoss(inv, OBS, ACT, input_levels=(0, 0, 9), schedule=schedule)


def test_empty_and_all_padding_batches_are_refused():
    g = torch.Generator().manual_seed(0)
    loss = TemporalDiffusionLoss(TemporalUnet(OBS + ACT, K, dim=8, dim_mults=(1, 2)), K, OBS, ACT)
    td = toy_segments(4, g)
    padding = td.clone()
    padding["mask"][:] = False
    with pytest.raises(ValueError, match="padding"):
        loss(padding)
    with pytest.raises(ValueError, match="empty"):
        loss(td[:0])


def test_the_inverse_dynamics_loss_refuses_an_empty_batch_as_the_other_losses_do():
    loss = InverseDynamicsLoss(InverseDynamics(3, 2, hidden_dim=8), obs_dim=3, action_dim=2)
    empty = TensorDict({"observation": torch.zeros(0, 4, 3), "action": torch.zeros(0, 4, 2)}, [0, 4])
    with pytest.raises(ValueError, match="the batch is empty"):
        loss(empty)
