import pytest
import torch

from torchrl_tdp.modules import InverseDynamics, TemporalUnet, ValueNetwork

H, D, K = 12, 5, 10


def _unet(**kw):
    return TemporalUnet(D, K, dim=8, dim_mults=(1, 2, 4), **kw)


@pytest.mark.parametrize("T", list(range(1, H + 1)))
def test_unet_and_value_accept_every_length(T):
    net, value = _unet(), ValueNetwork(D, K, dim=8, dim_mults=(1, 2, 4), hidden_dim=16)
    x, levels = torch.randn(2, T, D), torch.randint(0, K + 1, (2, T))
    assert net(x, levels).shape == (2, T, D)
    assert value(x, levels).shape == (2, 1)


def test_per_position_level_conditioning_is_real():
    net = _unet().eval()
    x, levels = torch.randn(1, H, D), torch.full((1, H), 5)
    other = levels.clone()
    other[0, 7] = 9
    with torch.no_grad():
        a, b = net(x, levels), net(x, other)
    assert not torch.allclose(a, b)
    # scalar conditioning only sees the first position's level
    scalar = _unet(level_conditioning="scalar").eval()
    with torch.no_grad():
        assert torch.equal(scalar(x, levels), scalar(x, other))
        first = levels.clone()
        first[0, 0] = 9
        assert not torch.allclose(scalar(x, levels), scalar(x, first))


def test_unet_deterministic_under_seed():
    torch.manual_seed(7)
    a = _unet()
    torch.manual_seed(7)
    b = _unet()
    x, levels = torch.randn(3, H, D), torch.randint(0, K + 1, (3, H))
    assert torch.equal(a(x, levels), b(x, levels))


def test_bad_network_inputs_are_named():
    net = _unet()
    with pytest.raises(ValueError, match=r"\[B, T, 5\]"):
        net(torch.randn(2, 4, D + 1), torch.zeros(2, 4, dtype=torch.long))
    with pytest.raises(ValueError, match="levels must have shape"):
        net(torch.randn(2, 4, D), torch.zeros(2, 3, dtype=torch.long))
    with pytest.raises(ValueError, match="unknown level conditioning"):
        _unet(level_conditioning="nope")
    with pytest.raises(ValueError, match="states of size 3"):
        InverseDynamics(3, 2)(torch.randn(4, 2), torch.randn(4, 2))


def test_inverse_dynamics_shapes():
    inv = InverseDynamics(3, 2, hidden_dim=16)
    assert inv(torch.randn(7, 3), torch.randn(7, 3)).shape == (7, 2)
    assert inv(torch.randn(2, 5, 3), torch.randn(2, 5, 3)).shape == (2, 5, 2)


def test_inverse_dynamics_with_the_state_after_next_reads_three_states_and_refuses_two():
    inv = InverseDynamics(3, 2, hidden_dim=16, context=2)
    assert inv.net[0].in_features == 9
    assert inv(*torch.randn(3, 7, 3)).shape == (7, 2)
    with pytest.raises(ValueError, match="expected 3 states of size 3"):
        inv(torch.randn(7, 3), torch.randn(7, 3))
    with pytest.raises(ValueError, match="context"):
        InverseDynamics(3, 2, context=0)
