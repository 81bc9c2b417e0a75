import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import Bounded
from torchrl.envs import Compose, DoubleToFloat, GymEnv, InitTracker, SerialEnv, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_tdp.data import Normalizer
from torchrl_tdp.diffusion import DiffusionSchedule, LevelSampler
from torchrl_tdp.modules import InverseDynamics, TemporalUnet, ValueNetwork
from torchrl_tdp.planners import DiffuserPlanner, TemporalDiffusionPlanner

OBS, ACT, H, K, M = 11, 3, 8, 8, 4
HOPPER_ACTIONS = Bounded(low=-1.0, high=1.0, shape=(ACT,))


class Recording(nn.Module):
    """Wraps a network and records the shape and the noise levels of every call."""

    def __init__(self, net):
        super().__init__()
        self.net, self.calls, self.levels = net, [], []

    def forward(self, x, levels, *condition):
        self.calls.append(tuple(x.shape))
        self.levels.append(levels.detach().clone())
        return self.net(x, levels, *condition)


def _models(states_only=False, num_steps=K):
    d = OBS if states_only else OBS + ACT
    denoiser = Recording(TemporalUnet(d, num_steps, dim=8, dim_mults=(1, 2)))
    value = Recording(ValueNetwork(d, num_steps, dim=8, dim_mults=(1, 2), hidden_dim=16))
    norms = (Normalizer(torch.zeros(OBS), torch.ones(OBS)), Normalizer(torch.zeros(ACT), torch.ones(ACT)))
    return denoiser, value, DiffusionSchedule(num_steps), *norms


def make_tdp(num_steps=K, horizon=H, **kw):
    denoiser, value, sched, on, an = _models(kw.get("inverse_dynamics") is not None, num_steps)
    kw.setdefault("action_spec", HOPPER_ACTIONS)
    kw.setdefault("top_m", 2)
    return TemporalDiffusionPlanner(denoiser, value, sched, on, an, horizon=horizon, num_candidates=M, **kw)


def make_diffuser(states_only=False, **kw):
    denoiser, value, sched, on, an = _models(states_only)
    kw.setdefault("action_spec", HOPPER_ACTIONS)
    if states_only:
        kw["inverse_dynamics"] = InverseDynamics(OBS, ACT, hidden_dim=8)
    return DiffuserPlanner(denoiser, value, sched, on, an, horizon=H, num_candidates=M, **kw)


def hopper(planner, n_envs=None):
    def single():
        return TransformedEnv(
            GymEnv("Hopper-v5"), Compose(DoubleToFloat(), InitTracker(), StepCounter())
        )

    env = SerialEnv(n_envs, single) if n_envs else single()
    env = TransformedEnv(env, planner.make_tensordict_primer()) if n_envs else env.append_transform(planner.make_tensordict_primer())
    return env


def test_diffuser_skips_the_guidance_calls_of_steps_below_t_stopgrad_with_the_same_plans_and_values():
    """Levels <= t_stopgrad get no gradient, so Diffuser runs those steps without the guidance's
    value-and-gradient calls: the K = 8, t_stopgrad = 2 plan makes 6 x 2 guidance calls and one
    value call on the last step's input, and returns the plans and ranking J of the full loop."""
    obs = torch.randn(2, OBS)
    results = {}
    for skip in (True, False):
        torch.manual_seed(0)
        planner = make_diffuser()
        if not skip:
            planner._has_gradient = lambda top_moving_level: planner.guide is not None
        planner.value_network.levels.clear()
        planner._generator = torch.Generator().manual_seed(0)
        x = planner._noise(2 * M, H, OBS + ACT, like=obs)
        results[skip] = planner._run_stages(x, [planner.scratch], obs)
        results[skip, "calls"] = [int(lv.reshape(-1)[-1]) for lv in planner.value_network.levels]
    torch.testing.assert_close(results[True][0], results[False][0], rtol=0, atol=0)
    torch.testing.assert_close(results[True][1], results[False][1], rtol=0, atol=0)
    assert results[False, "calls"] == [level for level in range(K, 0, -1) for _ in range(2)]
    assert results[True, "calls"] == [level for level in range(K, 2, -1) for _ in range(2)] + [1]


def _decide(planner, steps, reward=0.0, n=1):
    """Call the planner ``steps`` times on random observations; returns per-step diagnostics."""
    td = None
    out = []
    for t in range(steps):
        nxt = TensorDict(
            {"observation": torch.randn(n, OBS), "is_init": torch.full((n, 1), t == 0), "previous_reward": torch.full((n, 1), reward)},
            batch_size=[n],
        )
        if td is not None:
            nxt.update(td["next"].select("planner"))
        planner.denoiser.calls.clear()
        td = planner(nxt)
        out.append(
            (bool(td["planner", "replanned"][0]), int(td["planner", "denoise_steps"][0]), list(planner.denoiser.calls))
        )
    return out


def test_call_counts_diffuser_triangular_refinement():
    planner = make_tdp(replan="never")
    steps = _decide(planner, 3)
    replanned, calls, shapes = steps[0]
    assert replanned and calls == K == len(shapes)
    # full triangular planning: K calls on full-length plans
    assert [s[1] for s in shapes] == [H] * K
    for replanned, calls, shapes in steps[1:]:
        assert not replanned and calls == 1 and [s[1] for s in shapes] == [H]
    # growing triangular planning grows the plan one position per kappa calls, 1..H
    growing = _decide(make_tdp(replan="never", triangular="growing"), 2)
    assert [s[1] for s in growing[0][2]] == list(range(1, H + 1))
    kappa2 = make_tdp(num_steps=2 * H, replan="never", kappa=2)
    assert [c for _, c, _ in _decide(kappa2, 3)] == [2 * H, 2, 2]
    diffuser = make_diffuser()
    assert [c for _, c, _ in _decide(diffuser, 3)] == [K, K, K]
    ddim = make_diffuser(stride=3, sampler="ddim")
    assert [c for _, c, _ in _decide(ddim, 2)] == [3, 3]
    warm = make_diffuser(warm_start_level=3)
    assert [c for _, c, _ in _decide(warm, 3)] == [K, 3, 3]

def test_guide_ranking_selects_by_the_guidance_values_without_a_value_call_of_its_own():
    def observation(start):
        return TensorDict({"observation": torch.randn(1, OBS), "is_init": torch.full((1, 1), start),
                           "previous_reward": torch.zeros(1, 1)}, [1])

    layouts = {}
    for ranking in ("final", "guide"):
        torch.manual_seed(0)
        planner = make_tdp(replan="never", ranking=ranking)
        first = planner(observation(True))  # the triangular plan, then one refinement
        planner.value_network.levels.clear()
        outputs = []
        hook = planner.value_network.register_forward_hook(lambda mod, args, out: outputs.append(out.detach()))
        td = planner(first["next"].clone().update(observation(False)))
        hook.remove()
        layouts[ranking] = [lv.tolist() for lv in planner.value_network.levels]
        if ranking == "guide":  # the carried values: the top-m of the last guidance call's J, best first
            top = outputs[-1].reshape(1, M).topk(2, dim=1).values
            torch.testing.assert_close(td["next", "planner", "plan_values"], top)
    finished = planner.final_levels.expand(M, H).tolist()
    assert layouts["final"] == layouts["guide"] + [finished]  # one value call more: on the finished plans
    assert len(layouts["guide"]) == 2 and finished not in layouts["guide"]  # the 2 guidance calls only
    with pytest.raises(ValueError, match="needs a guide"):
        make_tdp(ranking="guide", guide=None)
    with pytest.raises(ValueError, match="unknown ranking"):
        make_tdp(ranking="best")


def test_a_warm_replan_refines_the_carried_plan_renoised_instead_of_planning_from_noise():
    depth = 3
    always = make_tdp(threshold=float("-inf"), replan_depth=depth)
    steps = _decide(always, 4)
    assert [r for r, _, _ in steps] == [True] * 4
    assert [c for _, c, _ in steps] == [K] + [1 + 1 + depth] * 3  # the refinement, then the re-noised one
    assert [s[1] for s in steps[1][2]] == [H - 1 + 1] * (2 + depth)  # carried plans (shifted, one appended)
    shifted = always.final_levels.tolist()[1:] + [K]
    warm_start = [min(level + depth, K) for level in shifted]  # the shifted plan re-noised depth levels
    assert [lv[0].tolist() for lv in always.denoiser.levels[-(2 + depth):-depth]] == [shifted, warm_start]
    with pytest.raises(ValueError, match="replan_depth must be >= 1"):
        make_tdp(replan_depth=0)
    with pytest.raises(ValueError, match="refinement depth must be in"):
        make_tdp(replan_depth=K)


def test_a_strided_replan_plans_from_noise_in_k_over_stride_calls_through_the_triangular_layouts():
    stride = 3
    always = make_tdp(threshold=float("-inf"), replan_stride=stride)
    assert always.replan_calls == -(-K // stride) == 3
    steps = _decide(always, 3)
    assert [c for _, c, _ in steps] == [K] + [1 + 3] * 2  # the episode's first plan keeps K calls
    assert [s[1] for s in steps[1][2]] == [H - 1 + 1] + [H] * 3  # the refinement, then full-length plans from noise
    starts = [lv[0].tolist() for lv in always.denoiser.levels[-3:]]
    assert starts == [[K] * H, [6, 7, 8, 8, 8, 8, 8, 8], [3, 4, 5, 6, 7, 8, 8, 8]]  # start level K, K - 2, K - 5
    assert always.replan_stages[0].steps[-1][1].tolist() == always.final_levels.tolist()  # ends as a finished plan
    family = LevelSampler(H, K, 1, layout="temporal")
    assert all(family.contains(lv[0]) for lv in always.denoiser.levels)
    with pytest.raises(ValueError, match="replan_stride must be >= 1"):
        make_tdp(replan_stride=0)
    with pytest.raises(ValueError, match="set one of them"):
        make_tdp(replan_stride=2, replan_depth=2)
    with pytest.raises(ValueError, match="mode='full' only"):
        make_tdp(replan_stride=2, triangular="growing")


def test_a_spread_replan_advances_a_new_plan_a_few_calls_a_decision_and_adopts_it_when_finished():
    always = make_tdp(threshold=float("-inf"), spread_calls=5)  # K = 8: the new plan needs 2 decisions
    td, steps = None, []
    for t in range(5):
        nxt = TensorDict({"observation": torch.randn(1, OBS), "is_init": torch.full((1, 1), t == 0),
                          "previous_reward": torch.zeros(1, 1)}, [1])
        if td is not None:
            nxt.update(td["next"].select("planner"))
        always.denoiser.levels.clear()
        td = always(nxt)
        steps.append((bool(td["planner", "replanned"]), int(td["planner", "denoise_steps"]),
                      int(td["next", "planner", "pending_level"]), [lv[0].tolist() for lv in always.denoiser.levels]))
        if steps[-1][0]:  # an adopted plan starts from the observation it was last conditioned on
            torch.testing.assert_close(td["next", "planner", "plans"][0, :, 0, :OBS], nxt["observation"].expand(2, OBS))
    assert [(r, c, lv) for r, c, lv, _ in steps] == [(True, K, 0), (False, 1 + 5, 3), (True, 1 + 4, 0),
                                                     (False, 1 + 5, 3), (True, 1 + 4, 0)]
    started, finished = steps[1][3][1:], steps[2][3][1:]  # after the refinement's call
    assert started == [[min(c + i, K) for i in range(H)] for c in (8, 7, 6, 5, 4)]  # from noise down to start level 3
    assert finished == [[min(c + i, K) for i in range(H)] for c in (4, 3, 2, 1)]  # shifted up to 4, down to 0: 4 calls
    family = LevelSampler(H, K, 1, layout="temporal")
    assert all(family.contains(torch.tensor(lv)) for _, _, _, levels in steps for lv in levels)
    with pytest.raises(ValueError, match="spread_calls must exceed kappa"):
        make_tdp(spread_calls=1)
    with pytest.raises(ValueError, match="needs replan='value'"):
        make_tdp(spread_calls=3, replan="interval")
    with pytest.raises(ValueError, match="TDP_Inv"):
        make_tdp(spread_calls=3, inverse_dynamics=InverseDynamics(OBS, ACT, hidden_dim=8), kappa=2)


def test_replanning_thresholds_and_interval():
    always = _decide(make_tdp(threshold=float("-inf")), 5)
    assert all(r for r, _, _ in always)
    assert [c for _, c, _ in always] == [K] + [K + 1] * 4  # refinement, then the replan
    never = _decide(make_tdp(threshold=float("inf")), 5)
    assert [r for r, _, _ in never] == [True, False, False, False, False]
    every3 = _decide(make_tdp(replan="interval", interval=3), 10)
    assert [r for r, _, _ in every3] == [t % 3 == 0 for t in range(10)]
    fixed = _decide(make_diffuser(replan_interval=4), 9)
    assert [c for _, c, _ in fixed] == [K if t % 4 == 0 else 0 for t in range(9)]
    state = _decide(make_tdp(replan="state", threshold=float("-inf")), 3)
    assert all(r for r, _, _ in state)


@pytest.mark.parametrize("make", [make_tdp, make_diffuser])
def test_noise_scale_multiplies_the_noise_plans_start_from(make):
    """Under a deterministic exploration type the noise is the same draw: at noise_scale 0.5 the
    denoiser's first input (pure noise but for the inpainted state) is half that at 1."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    first_inputs = {}
    for scale in (1.0, 0.5):
        planner = make(guide=None, noise_scale=scale)
        seen = []
        planner.denoiser.register_forward_pre_hook(lambda module, args: seen.append(args[0].clone()))
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            planner(TensorDict({"observation": torch.randn(2, OBS), "is_init": torch.ones(2, 1, dtype=torch.bool)}, [2]))
        first_inputs[scale] = seen[0]
    torch.testing.assert_close(first_inputs[0.5][:, 1:], 0.5 * first_inputs[1.0][:, 1:])
    for bad in (0.0, 1.5):
        with pytest.raises(ValueError, match="noise_scale must be in"):
            make(noise_scale=bad)


def test_a_fixed_interval_longer_than_the_plan_is_refused():
    make_diffuser(replan_interval=H)  # the plan's last action is the H-th step's
    with pytest.raises(ValueError, match=f"replan_interval={H + 1} outruns the plan"):
        make_diffuser(replan_interval=H + 1)  # would repeat the last action, silently
    make_diffuser(states_only=True, replan_interval=H - 1)
    with pytest.raises(ValueError, match="inverse dynamics needs a next state"):
        make_diffuser(states_only=True, replan_interval=H)


def test_value_criterion_needs_the_reward():
    planner = make_tdp()
    td = planner(TensorDict({"observation": torch.randn(1, OBS), "is_init": torch.ones(1, 1, dtype=torch.bool)}, [1]))
    nxt = TensorDict({"observation": torch.randn(1, OBS), "is_init": torch.zeros(1, 1, dtype=torch.bool)}, [1])
    nxt.update(td["next"])
    with pytest.raises(KeyError, match="PreviousReward"):
        planner(nxt)


def test_tdp_inverse_dynamics_layout_and_actions():
    inv = InverseDynamics(OBS, ACT, hidden_dim=8)
    planner = make_tdp(inverse_dynamics=inv, kappa=2, replan="never")
    assert planner.transition_dim == OBS
    assert planner.final_levels.tolist() == [0, 0, 2, 2, 4, 4, 6, 6]
    steps = _decide(planner, 3)
    assert [c for _, c, _ in steps] == [K, 2, 2]
    growing = make_tdp(inverse_dynamics=inv, kappa=2, replan="never", triangular="growing")
    assert [s[1] for s in _decide(growing, 1)[0][2]] == [2, 2, 4, 4, 6, 6, 8, 8]
    with pytest.raises(ValueError, match="kappa=2"):
        make_tdp(inverse_dynamics=inv, kappa=1)  # K = 8 needs kappa = 2 when states come in pairs
    assert make_tdp(inverse_dynamics=inv).kappa == 2  # derived


def test_tdp_inv_with_the_state_after_next_acts_on_the_plan_first_three_states():
    inv = InverseDynamics(OBS, ACT, hidden_dim=8, context=2)
    planner = make_tdp(inverse_dynamics=inv, kappa=2, replan="never")
    td = planner(TensorDict({"observation": torch.randn(2, OBS), "is_init": torch.ones(2, 1, dtype=torch.bool)}, [2]))
    plan = td["next", "planner", "plans"][:, 0]  # the best carried plan; the normalizers are the identity
    with torch.no_grad():
        expected = inv(plan[:, 0], plan[:, 1], plan[:, 2]).clamp(-1, 1)  # HOPPER_ACTIONS' bounds
    torch.testing.assert_close(td["action"], expected)
    with pytest.raises(ValueError, match="horizon >= 3"):
        make_tdp(inverse_dynamics=InverseDynamics(OBS, ACT, hidden_dim=8, context=2), horizon=2, num_steps=2, kappa=2,
                 replan="never")


def test_tdp_inv_on_the_denoised_plan_feeds_the_inverse_dynamics_the_denoisers_clean_estimate():
    inv = InverseDynamics(OBS, ACT, hidden_dim=8, context=2)
    planner = make_tdp(inverse_dynamics=inv, kappa=2, replan="never", inverse_input="denoised", prediction="x0")
    td = planner(TensorDict({"observation": torch.randn(2, OBS), "is_init": torch.ones(2, 1, dtype=torch.bool)}, [2]))
    plan = td["next", "planner", "plans"][:, 0]
    assert planner.denoiser.levels[-1][0].tolist() == planner.final_levels.tolist()  # one call on the finished plan
    assert td["planner", "denoise_steps"].view(-1).tolist() == [K + 1] * 2
    with torch.no_grad():
        clean = planner.denoiser.net(plan, planner.final_levels.expand(2, H))  # x0 prediction: the clean estimate
        expected = inv(plan[:, 0], plan[:, 1], clean[:, 2]).clamp(-1, 1)  # s_t, s_t+1 at level 0 as planned
    torch.testing.assert_close(td["action"], expected)
    with pytest.raises(ValueError, match="context 1 reads only s_t and s_t"):
        make_tdp(inverse_dynamics=InverseDynamics(OBS, ACT, hidden_dim=8), kappa=2, inverse_input="denoised")
    with pytest.raises(ValueError, match="there is no inverse dynamics"):
        make_tdp(inverse_input="denoised")
    with pytest.raises(ValueError, match="unknown inverse_input"):
        make_tdp(inverse_input="clean")


GRID = [(8, 8, 1, 1), (4, 8, 2, 1), (8, 16, 2, 1), (8, 8, 2, 2), (8, 4, 1, 2), (4, 12, 6, 2), (12, 18, 3, 2)]


@pytest.mark.parametrize("triangular", ["full", "growing"])
@pytest.mark.parametrize("horizon,num_steps,kappa,ppl", GRID)
def test_call_counts_over_layout_grid(horizon, num_steps, kappa, ppl, triangular):
    """Triangular planning costs K network calls and a refinement kappa, counted by a recording network."""
    inv = InverseDynamics(OBS, ACT, hidden_dim=8) if ppl == 2 else None
    planner = make_tdp(num_steps=num_steps, horizon=horizon, kappa=kappa, inverse_dynamics=inv, replan="interval",
                       interval=3, triangular=triangular)
    steps = _decide(planner, 5)
    assert [len(shapes) for _, _, shapes in steps] == [num_steps, kappa, kappa, num_steps, kappa]
    assert [calls for _, calls, _ in steps] == [num_steps, kappa, kappa, num_steps, kappa]
    assert all(shape[1] == horizon for _, _, shapes in steps[1:3] for shape in shapes)


@pytest.mark.parametrize("ppl", [1, 2])
def test_deeper_refinement_costs_kappa_plus_depth(ppl):
    inv = InverseDynamics(OBS, ACT, hidden_dim=8) if ppl == 2 else None
    planner = make_tdp(num_steps=K, kappa=ppl, inverse_dynamics=inv, replan="never", refine_depth=3)
    assert [calls for _, calls, _ in _decide(planner, 3)] == [K, ppl + 3, ppl + 3]


def test_deeper_refinement_renoises_the_carried_plan_once_per_refinement():
    planner = make_tdp(replan="never", refine_depth=3)
    seen, renoise = [], planner.schedule.renoise

    def recording(x, levels, new_levels, noise, validate=True):
        seen.append((levels.tolist(), new_levels.tolist()))
        return renoise(x, levels, new_levels, noise, validate)

    planner.schedule.renoise = recording
    _decide(planner, 3)
    # the shifted plan's levels [1, ..., 7, K] raised by 3 and capped at K, before each of the two refinements
    assert seen == [(list(range(1, H)) + [K], [4, 5, 6, 7, 8, 8, 8, 8])] * 2


def _planners_and_layouts():
    inv = lambda: InverseDynamics(OBS, ACT, hidden_dim=8)  # noqa: E731
    return [
        ("tdp", lambda: make_tdp(replan="interval", interval=3), {}),
        ("tdp_growing", lambda: make_tdp(replan="interval", interval=3, triangular="growing"), {"crop_prob": 0.25}),
        ("tdp_kappa2", lambda: make_tdp(num_steps=2 * H, kappa=2, replan="interval", interval=3), {"num_steps": 2 * H, "kappa": 2}),
        ("tdp_inv", lambda: make_tdp(inverse_dynamics=inv(), kappa=2, replan="interval", interval=3), {"ppl": 2, "kappa": 2}),
        ("tdp_inv_growing", lambda: make_tdp(inverse_dynamics=inv(), kappa=2, replan="interval", interval=3,
                                             triangular="growing"), {"ppl": 2, "kappa": 2, "crop_prob": 0.25}),
        ("tdp_value_criterion", lambda: make_tdp(threshold=float("-inf")), {}),
        ("tdp_deeper_refinement", lambda: make_tdp(replan="never", refine_depth=3), {}),
        ("tdp_inv_deeper_refinement", lambda: make_tdp(inverse_dynamics=inv(), kappa=2, replan="never", refine_depth=3),
         {"ppl": 2, "kappa": 2}),
        ("tdp_warm_replan", lambda: make_tdp(threshold=float("-inf"), replan_depth=3), {}),
        ("tdp_inv_warm_replan", lambda: make_tdp(inverse_dynamics=inv(), kappa=2, threshold=float("-inf"), replan_depth=4),
         {"ppl": 2, "kappa": 2}),
        ("diffuser", make_diffuser, {}),
        ("diffuser_unguided", lambda: make_diffuser(guide=None), {}),
        ("ddim", lambda: make_diffuser(stride=3, sampler="ddim"), {}),
        ("warm_start", lambda: make_diffuser(warm_start_level=3), {}),
        ("diffuser_interval", lambda: make_diffuser(replan_interval=2), {}),
        ("diffuser_states_only", lambda: make_diffuser(states_only=True), {"ppl": 2, "kappa": 2}),
    ]


@pytest.mark.parametrize("name,build,training", _planners_and_layouts(), ids=[p[0] for p in _planners_and_layouts()])
def test_every_planner_feeds_only_trained_layouts(name, build, training):
    """Every level array a planner feeds the denoiser and the value net is one the training sampler draws."""
    planner = build()
    _decide(planner, 6)
    args = (H, training.get("num_steps", K), training.get("kappa", 1), "mixed", 0.5, training.get("ppl", 1),
            training.get("crop_prob", 0.0))
    denoiser_support, value_support = LevelSampler(*args, noisy_only=True), LevelSampler(*args, noisy_only=False)
    assert planner.denoiser.levels and planner.value_network.levels
    for levels in planner.denoiser.levels:
        assert denoiser_support.contains(levels), (name, "denoiser", levels[0].tolist())
    for levels in planner.value_network.levels:
        assert value_support.contains(levels), (name, "value", levels[0].tolist())
    # the static check agrees with what the networks were fed
    planner.check_layouts(denoiser_support, value_support)


def test_planners_refuse_models_trained_on_other_layouts():
    temporal_only = LevelSampler(H, K, 1, "temporal", noisy_only=True), LevelSampler(H, K, 1, "temporal")
    with pytest.raises(ValueError, match="never produced: train with layout='mixed'"):
        make_diffuser().check_layouts(*temporal_only)
    no_crops = LevelSampler(H, K, 1, "mixed", noisy_only=True), LevelSampler(H, K, 1, "mixed")
    with pytest.raises(ValueError, match="never produced: .*train with loss.crop_prob > 0"):  # not "layout='mixed'": it was
        make_tdp(triangular="growing").check_layouts(*no_crops)
    make_tdp().check_layouts(*temporal_only)


def test_bad_observations_are_refused():
    planner = make_tdp()
    with pytest.raises(ValueError, match="size 5.*size 11"):
        planner(TensorDict({"observation": torch.randn(1, 5)}, [1]))
    bad = torch.randn(1, OBS)
    bad[0, 3] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        planner(TensorDict({"observation": bad}, [1]))
    with pytest.raises(KeyError, match="observation"):
        planner(TensorDict({"obs": bad}, [1]))


def test_rollout_on_hopper_resets_state_at_episode_start():
    planner = make_tdp(threshold=float("inf"))
    env = hopper(planner)
    check_env_specs(env)
    env.set_seed(0)
    td = env.rollout(60, planner, break_when_any_done=False)
    assert td.shape == (60,)
    is_init = td["is_init"].squeeze(-1)
    assert int(is_init.sum()) >= 2  # random tiny models fall: several episodes
    assert torch.equal(td["planner", "replanned"].squeeze(-1), is_init)
    assert bool((td["planner", "steps_since_replan"].squeeze(-1)[is_init] == 0).all())
    # PreviousReward hands each decision the reward of the step before it (0 after a reset)
    prev = td["previous_reward"].squeeze(-1)
    assert bool((prev[is_init] == 0).all())
    assert torch.equal(prev[1:][~is_init[1:]], td["next", "reward"].squeeze(-1)[:-1][~is_init[1:]])
    low, high = env.action_spec.space.low, env.action_spec.space.high
    assert bool(((td["action"] >= low) & (td["action"] <= high)).all())


def test_serial_env_batches_one_call_per_denoising_step():
    planner = make_tdp(threshold=float("inf"))
    env = hopper(planner, n_envs=4)
    check_env_specs(env)
    env.set_seed(0)
    planner.denoiser.calls.clear()
    td = env.rollout(3, planner, break_when_any_done=False)
    assert td.shape == (4, 3)
    # first step: K triangular calls on 4 * M plans; then one refinement call per step
    assert [c[0] for c in planner.denoiser.calls] == [4 * M] * (K + 2)


def test_collector_runs_the_planner():
    planner = make_diffuser(replan_interval=2)
    env = hopper(planner)
    collector = Collector(env, planner, frames_per_batch=10, total_frames=20)
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 2 and batches[0].numel() == 10
    assert "denoise_steps" in batches[0]["planner"].keys()


@pytest.mark.parametrize("kwargs,match", [
    ({"threshold": float("nan")}, "threshold is NaN"),
    ({"gamma": float("nan")}, "gamma"),
    ({"gamma": 1.5}, "gamma"),
    ({"interval": 0}, "interval"),
    ({"reward_scale": float("inf")}, "reward_scale"),
    ({"kappa": 9}, "num_steps"),
    ({"triangular": "zigzag"}, "triangular"),
])
def test_bad_tdp_settings_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_tdp(**kwargs)


def test_bad_guide_and_diffuser_settings_are_refused():
    from torchrl_tdp.diffusion import GuideConfig

    for bad, match in (({"scale": float("nan")}, "scale"), ({"scale": -1.0}, "scale"), ({"n_guide_steps": -1}, "n_guide"),
                       ({"t_stopgrad": 1.5}, "t_stopgrad")):
        with pytest.raises(ValueError, match=match):
            GuideConfig(**bad)
    with pytest.raises(ValueError, match="stride"):
        make_diffuser(stride=K + 1)
    with pytest.raises(ValueError, match="stride"):
        make_diffuser(stride=0)
    denoiser, value, _, on, an = _models()
    with pytest.raises(ValueError, match="built for K = 8"):
        DiffuserPlanner(denoiser.net, value.net, DiffusionSchedule(2 * K), on, an, horizon=H, num_candidates=M)


def test_state_of_another_batch_size_is_refused():
    planner = make_tdp()
    first = planner(TensorDict({"observation": torch.randn(2, OBS), "is_init": torch.ones(2, 1, dtype=torch.bool),
                                "previous_reward": torch.zeros(2, 1)}, [2]))
    state_of_two = first["next"].select("planner")
    step = TensorDict({"observation": torch.randn(3, OBS), "is_init": torch.zeros(3, 1, dtype=torch.bool),
                       "previous_reward": torch.zeros(3, 1)}, [3])
    with pytest.raises(ValueError, match="expected \\[3 observations"):
        planner._read_state(state_of_two, 3)
    step.update(TensorDict({"planner": torch.cat([state_of_two["planner"], state_of_two["planner"][:1]])}, [3]))
    assert planner(step)["action"].shape == (3, ACT)  # a consistent batch of 3 is fine
