import pytest
import torch

from torchrl_tdp.diffusion import (
    DiffusionSchedule,
    GuideConfig,
    LevelSampler,
    check_temporal_layout,
    condition_first_state,
    denoising_path,
    derive_kappa,
    full_schedule,
    plan_levels,
    refinement_schedule,
    reverse_step,
    temporal_levels,
    triangular_schedule,
    uniform_levels,
)


def test_alpha_bar_strictly_decreasing():
    sched = DiffusionSchedule(20)
    abar = sched.alphas_cumprod
    assert abar[0] == 1.0
    assert bool((abar[1:] < abar[:-1]).all())
    assert 0 < abar[-1] < 1e-3


def test_q_sample_extremes():
    sched = DiffusionSchedule(50)
    x0 = torch.randn(4000, 2, 3) * 3 + 5
    noise = torch.randn_like(x0)
    assert torch.equal(sched.q_sample(x0, torch.zeros(4000, 2, dtype=torch.long), noise), x0)
    xk = sched.q_sample(x0, torch.full((4000, 2), 50), noise)
    assert abs(float(xk.mean())) < 0.05 and abs(float(xk.std()) - 1) < 0.05


def test_renoise_takes_a_sample_to_the_higher_levels_marginal():
    sched = DiffusionSchedule(20)
    torch.manual_seed(0)
    n = 20000
    x0 = torch.tensor([2.0, -1.0, 0.5]).view(1, 3, 1).expand(n, 3, 1)
    levels, new_levels = torch.tensor([0, 2, 4]).expand(n, 3), torch.tensor([4, 6, 4]).expand(n, 3)
    x = sched.q_sample(x0, levels, torch.randn(n, 3, 1))
    y = sched.renoise(x, levels, new_levels, torch.randn(n, 3, 1))
    abar = sched.alphas_cumprod[new_levels[0]]
    assert torch.allclose(y.mean(0).squeeze(-1), abar.sqrt() * x0[0, :, 0], atol=0.02)
    assert torch.allclose(y.std(0).squeeze(-1), (1 - abar).sqrt(), atol=0.02)
    # a position already at its new level is left as it is
    assert torch.equal(y[:, 2], x[:, 2])
    with pytest.raises(ValueError, match="only adds noise"):
        sched.renoise(x, new_levels, levels, torch.randn(n, 3, 1))


def test_posterior_matches_closed_form():
    sched = DiffusionSchedule(10)
    betas, abar = sched.betas.double(), sched.alphas_cumprod.double()
    x0, xt = torch.randn(1, 5, 2), torch.randn(1, 5, 2)
    levels = torch.tensor([[1, 3, 5, 7, 10]])
    mean, var = sched.posterior(x0, xt, levels, levels - 1)
    for i, l in enumerate(levels[0].tolist()):
        c0 = betas[l] * abar[l - 1].sqrt() / (1 - abar[l])
        ct = (1 - betas[l]).sqrt() * (1 - abar[l - 1]) / (1 - abar[l])
        v = betas[l] * (1 - abar[l - 1]) / (1 - abar[l])
        torch.testing.assert_close(mean[0, i].double(), c0 * x0[0, i].double() + ct * xt[0, i].double(), rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(var[0, i, 0].double(), v, rtol=1e-5, atol=1e-7)
    # a position that does not move keeps x exactly
    mean, var = sched.posterior(x0, xt, levels, levels)
    assert torch.equal(mean, xt) and bool((var == 0).all())


def test_strided_posterior_composes_ddpm_steps():
    sched = DiffusionSchedule(10)
    abar = sched.alphas_cumprod.double()
    x0, xt = torch.randn(1, 1, 1).double(), torch.randn(1, 1, 1).double()
    mean, var = sched.posterior(x0.float(), xt.float(), torch.tensor([[6]]), torch.tensor([[2]]))
    # q(x_2 | x_6, x0) from Bayes on Gaussians
    a = abar[6] / abar[2]
    expected_var = (1 - abar[2]) * (1 - a) / (1 - abar[6])
    torch.testing.assert_close(var.double().squeeze(), expected_var, rtol=1e-4, atol=1e-7)


def test_layouts_exact_values():
    assert uniform_levels(3, 4).tolist() == [3, 3, 3, 3]
    assert temporal_levels(2, 5, 3, 10).tolist() == [2, 5, 8, 10, 10]
    assert temporal_levels(torch.tensor([0, 1]), 3, 2, 10).tolist() == [[0, 2, 4], [1, 3, 5]]
    assert temporal_levels(0, 6, 2, 10, positions_per_level=2).tolist() == [0, 0, 2, 2, 4, 4]
    assert plan_levels(4, 2, 8).tolist() == [0, 2, 4, 6]


def test_triangular_stages_end_at_i_kappa():
    H, kappa, K = 4, 2, 8
    stages = triangular_schedule(H, kappa, K, mode="growing")
    assert [s.append for s in stages] == [1, 1, 1, 1]
    assert sum(len(s.steps) for s in stages) == K
    ends = [s.steps[-1][1].tolist() for s in stages]
    assert ends == [[6], [4, 6], [2, 4, 6], [0, 2, 4, 6]]
    assert stages[0].steps[0][0].tolist() == [8]
    # each step lowers every position by one
    for s in stages:
        for lv, nxt in s.steps:
            assert bool(((lv - nxt) == 1).all())


def test_triangular_inverse_layout_grows_by_pairs():
    stages = triangular_schedule(4, 4, 8, positions_per_level=2, mode="growing")
    assert [s.append for s in stages] == [2, 2]
    assert sum(len(s.steps) for s in stages) == 8
    assert stages[-1].steps[-1][1].tolist() == [0, 0, 4, 4]


def test_full_triangular_holds_pending_positions_at_pure_noise():
    H, kappa, K = 4, 2, 8
    (stage,) = triangular_schedule(H, kappa, K)
    assert stage.append == H and len(stage.steps) == K
    inputs = [lv.tolist() for lv, _ in stage.steps]
    # every input is min(c + i * kappa, K) for c = K .. 1: the training's temporal layouts
    assert inputs == [temporal_levels(c, H, kappa, K).tolist() for c in range(K, 0, -1)]
    assert stage.steps[-1][1].tolist() == [0, 2, 4, 6]
    (inv,) = triangular_schedule(4, 4, 8, positions_per_level=2)
    assert inv.steps[0][0].tolist() == [8, 8, 8, 8] and inv.steps[4][0].tolist() == [4, 4, 8, 8]
    assert inv.steps[-1][1].tolist() == [0, 0, 4, 4]


@pytest.mark.parametrize("horizon,num_steps,kappa,ppl", [(20, 20, 1, 2), (8, 10, 1, 1), (7, 8, 2, 2), (4, 20, 4, 1)])
def test_inconsistent_layouts_are_refused_with_alternatives(horizon, num_steps, kappa, ppl):
    with pytest.raises(ValueError, match="use "):
        check_temporal_layout(horizon, kappa, num_steps, ppl)
    with pytest.raises(ValueError, match="use "):
        triangular_schedule(horizon, kappa, num_steps, ppl)
    with pytest.raises(ValueError, match="use "):
        refinement_schedule(horizon, kappa, num_steps, ppl)
    with pytest.raises(ValueError, match="use "):
        LevelSampler(horizon, num_steps, kappa, "temporal", positions_per_level=ppl)


def test_kappa_is_derived_as_k_over_groups():
    assert derive_kappa(20, 20, 1) == 1 and derive_kappa(20, 20, 2) == 2 and derive_kappa(4, 20, 1) == 5
    with pytest.raises(ValueError, match="num_steps"):
        derive_kappa(8, 10, 1)


def test_refinement_shifts_appends_and_lowers_by_kappa():
    H, kappa, K = 4, 2, 8
    stage = refinement_schedule(H, kappa, K)
    assert stage.append == 1
    assert len(stage.steps) == kappa
    assert stage.steps[0][0].tolist() == [2, 4, 6, 8]
    assert stage.steps[-1][1].tolist() == [0, 2, 4, 6]
    inv = refinement_schedule(4, 4, 8, positions_per_level=2)
    assert inv.steps[0][0].tolist() == [0, 4, 4, 8]
    assert inv.steps[-1][1].tolist() == [0, 0, 4, 4]
    assert len(inv.steps) == 4
    assert stage.renoise_from is None and inv.renoise_from is None


def test_deeper_refinement_renoises_then_walks_trained_layouts():
    deep = refinement_schedule(4, 2, 8, depth=3)
    assert deep.renoise_from.tolist() == [2, 4, 6, 8]
    assert deep.steps[0][0].tolist() == [5, 7, 8, 8]
    assert deep.steps[-1][1].tolist() == [0, 2, 4, 6]
    assert len(deep.steps) == 2 + 3
    for horizon, num_steps, kappa, ppl in [(20, 20, 1, 1), (20, 20, 2, 2), (8, 8, 2, 2), (6, 12, 2, 1)]:
        trained = LevelSampler(horizon, num_steps, kappa, "temporal", positions_per_level=ppl)
        for depth in range(num_steps - kappa + 1):
            stage = refinement_schedule(horizon, kappa, num_steps, ppl, depth=depth)
            assert len(stage.steps) == kappa + depth
            assert all(trained.contains(levels) for levels, _ in stage.steps), (horizon, ppl, depth)
    with pytest.raises(ValueError, match="depth"):
        refinement_schedule(4, 2, 8, depth=7)


def test_denoising_path_strides_and_arrives_together():
    steps = denoising_path(torch.tensor([10, 4]), torch.tensor([0, 0]), stride=3)
    assert len(steps) == 4
    assert steps[-1][1].tolist() == [0, 0]
    assert [s[1].tolist() for s in steps] == [[9, 4], [6, 4], [3, 3], [0, 0]]
    for lv, nxt in steps:
        assert bool(((lv - nxt) <= 3).all())
    assert len(full_schedule(8, 20).steps) == 20
    assert len(full_schedule(8, 20, stride=4).steps) == 5
    with pytest.raises(ValueError, match="raise"):
        denoising_path(torch.tensor([1]), torch.tensor([2]))


def test_level_sampler_draws_only_its_table():
    g = torch.Generator().manual_seed(0)
    temporal = LevelSampler(6, 12, 2, "temporal")
    lv = temporal.sample(256, generator=g)
    assert lv.shape == (256, 6) and bool((lv <= 12).all())
    diffs = lv[:, 1:] - lv[:, :-1]
    assert bool(((diffs == 2) | (lv[:, 1:] == 12)).all())
    assert temporal.contains(lv) and temporal.contains(temporal_levels(0, 6, 2, 12))
    assert not temporal.contains(uniform_levels(5, 6)) and not temporal.contains(torch.tensor([0, 1, 2, 3, 4, 5]))
    mixed = LevelSampler(6, 12, 2, "mixed", 0.5)
    lv = mixed.sample(2000, generator=g)
    uniform_rows = (lv == lv[:, :1]).all(-1).float().mean()
    assert 0.4 < float(uniform_rows) < 0.6
    assert mixed.contains(uniform_levels(5, 6)) and mixed.contains(temporal_levels(3, 6, 2, 12))
    # the denoiser's table drops layouts with nothing to denoise; the value guide's keeps them
    assert not LevelSampler(6, 12, 2, "mixed", noisy_only=True).contains(uniform_levels(0, 6))
    assert mixed.contains(uniform_levels(0, 6))
    with pytest.raises(ValueError, match="unknown layout"):
        LevelSampler(6, 12, 2, "zigzag")
    with pytest.raises(ValueError, match="uniform_prob"):
        LevelSampler(6, 12, 2, "mixed", uniform_prob=2.0)


def test_level_sampler_covers_both_pair_phases_and_refinement_steps():
    sampler = LevelSampler(8, 8, 2, "temporal", positions_per_level=2)
    phase0 = torch.tensor([1, 1, 3, 3, 5, 5, 7, 7])
    phase1 = torch.tensor([0, 2, 2, 4, 4, 6, 6, 8])
    between = torch.tensor([0, 1, 2, 3, 4, 5, 6, 7])
    assert all(sampler.contains(row) for row in (phase0, phase1, between))
    rows = sampler.sample(4000, generator=torch.Generator().manual_seed(0))
    odd_first = (rows[:, 1] > rows[:, 0]).float().mean()  # a phase-1 or intermediate layout
    assert 0.3 < float(odd_first) < 0.9


def test_triangular_batches_tie_length_to_the_start_level():
    H, K, kappa = 4, 8, 2
    sampler = LevelSampler(H, K, kappa, "mixed", crop_prob=1.0)
    assert sorted(sampler.crops) == [1, 2, 3]
    g = torch.Generator().manual_seed(0)
    for _ in range(20):
        lv = sampler.sample(16, generator=g)
        length = lv.shape[1]
        assert length < H
        # the last position is the one just appended: level in (K - kappa, K]
        assert bool((lv[:, -1] > K - kappa).all()) and bool((lv[:, -1] <= K).all())
        assert sampler.contains(lv)
    for stage in triangular_schedule(H, kappa, K, mode="growing")[:-1]:
        for levels, _ in stage.steps:
            assert sampler.contains(levels)
    assert not LevelSampler(H, K, kappa, "mixed").contains(torch.tensor([6, 8]))


class _Oracle(torch.nn.Module):
    """Perfect epsilon predictor for data concentrated at x0 = target."""

    def __init__(self, sched, target):
        super().__init__()
        self.sched, self.target = sched, target

    def forward(self, x, levels):
        return self.sched.predict_eps(x, levels, self.target.expand_as(x))


@pytest.mark.parametrize("sampler", ["ddpm", "ddim"])
def test_reverse_steps_reach_the_data(sampler):
    sched = DiffusionSchedule(20)
    target = torch.tensor([1.5, -0.5])
    x = torch.randn(8, 4, 2)
    g = torch.Generator().manual_seed(1)
    for lv, nxt in full_schedule(4, 20, stride=1 if sampler == "ddpm" else 5).steps:
        x, values = reverse_step(_Oracle(sched, target), sched, x, lv, nxt, sampler=sampler, generator=g)
        assert values is None
    torch.testing.assert_close(x, target.expand_as(x), atol=1e-4, rtol=0)


def test_reverse_step_keeps_static_positions_and_condition():
    sched = DiffusionSchedule(10)
    x = torch.randn(3, 4, 2)
    state = torch.randn(3, 1)
    cond = lambda z: condition_first_state(z, state)  # noqa: E731
    lv, nxt = torch.tensor([2, 4, 6, 6]), torch.tensor([1, 3, 5, 6])
    out, _ = reverse_step(_Oracle(sched, torch.zeros(2)), sched, x, lv, nxt, condition=cond)
    assert torch.equal(out[:, 3], x[:, 3])
    assert torch.equal(out[:, 0, :1], state)


def test_guidance_pushes_towards_higher_value():
    sched = DiffusionSchedule(10)
    value_fn = lambda x, levels: x.sum(dim=(1, 2)).unsqueeze(-1)  # noqa: E731
    x = torch.zeros(16, 3, 2)
    lv, nxt = torch.full((3,), 8), torch.full((3,), 7)
    denoiser = _Oracle(sched, torch.zeros(2))
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    plain, _ = reverse_step(denoiser, sched, x, lv, nxt, generator=g1)
    guided, values = reverse_step(denoiser, sched, x, lv, nxt, value_fn=value_fn, guide=GuideConfig(scale=1.0), generator=g2)
    assert values.shape == (16,)
    assert float(guided.sum()) > float(plain.sum())
    # below t_stopgrad no guidance is applied
    lv, nxt = torch.full((3,), 2), torch.full((3,), 1)
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    a, _ = reverse_step(denoiser, sched, x, lv, nxt, generator=g1)
    b, _ = reverse_step(denoiser, sched, x, lv, nxt, value_fn=value_fn, guide=GuideConfig(scale=1.0, t_stopgrad=2), generator=g2)
    assert torch.equal(a, b)


def test_noise_scale_multiplies_the_posterior_noise():
    sched = DiffusionSchedule(10)
    zero = lambda x, levels: torch.zeros_like(x)  # noqa: E731  an x0-denoiser that always predicts 0
    x = torch.randn(4, 3, 2)
    lv, nxt = torch.full((3,), 6), torch.full((3,), 5)
    mean, _ = sched.posterior(torch.zeros_like(x), x, lv, nxt)
    full, _ = reverse_step(zero, sched, x, lv, nxt, prediction="x0", generator=torch.Generator().manual_seed(1))
    half, _ = reverse_step(zero, sched, x, lv, nxt, prediction="x0", noise_scale=0.5,
                           generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(half - mean, 0.5 * (full - mean))


@pytest.mark.parametrize("apply_to", ["input", "mean"])
def test_guidance_shift_reaches_the_sample_as_its_closed_form(apply_to):
    """Linear J (grad = 1 everywhere), an x0-denoiser that always predicts 0: the guided sample
    differs from the unguided one (same noise) by ``n * scale * var`` added to the mean (``mean``)
    or by that shift times the posterior's coefficient on ``x_l`` (``input``)."""
    sched = DiffusionSchedule(10)
    value_fn = lambda x, levels: x.sum(dim=(1, 2)).unsqueeze(-1)  # noqa: E731
    zero = lambda x, levels: torch.zeros_like(x)  # noqa: E731
    x = torch.randn(4, 3, 2)
    lv, nxt = torch.full((3,), 6), torch.full((3,), 5)
    guide = GuideConfig(scale=0.5, n_guide_steps=3, t_stopgrad=0, apply_to=apply_to)
    plain, _ = reverse_step(zero, sched, x, lv, nxt, prediction="x0", generator=torch.Generator().manual_seed(1))
    guided, _ = reverse_step(zero, sched, x, lv, nxt, prediction="x0", value_fn=value_fn, guide=guide,
                             generator=torch.Generator().manual_seed(1))
    _, var = sched.posterior(x, x, lv, nxt)
    shift = 3 * 0.5 * var
    if apply_to == "input":
        coef_x, _ = sched.posterior(torch.zeros_like(x), torch.ones_like(x), lv, nxt)  # mean of x0=0, x=1
        shift = coef_x * shift
    torch.testing.assert_close(guided - plain, shift.expand_as(x), rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="apply_to"):
        GuideConfig(apply_to="output")
