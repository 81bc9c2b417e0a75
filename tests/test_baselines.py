"""The torchrl offline-RL baselines recipe (sota-implementations/baselines) on tiny Hopper data."""
import functools
import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "sota-implementations" / "baselines"
TINY = ["algo.hidden_sizes=[16,16]", "train.batch_size=16", "train.log_every=5", "train.checkpoint_every=10",
        "evaluate.episodes=2", "evaluate.num_envs=2", "evaluate.max_steps=15", "evaluate.checkpoints=2",
        "evaluate.checkpoint_spacing=3", "logger.backend=csv"]


def _utils():
    """The recipe's utils under its own module name (the TDP recipe has a ``utils`` too)."""
    spec = importlib.util.spec_from_file_location("baselines_utils", RECIPE / "utils.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _cfg(*overrides):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        return compose("baselines", overrides=list(overrides))


@functools.cache
def _recipe():
    """The recipe's ``train.py``, importing its own ``utils`` (the TDP recipe's is ``utils`` in this process)."""
    previous, path = sys.modules.pop("utils", None), list(sys.path)
    sys.modules["utils"] = _utils()
    try:
        spec = importlib.util.spec_from_file_location("baselines_train", RECIPE / "train.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    finally:
        sys.modules.pop("utils")
        if previous is not None:
            sys.modules["utils"] = previous
        sys.path[:] = path
    return module


def _run(tmp_path, algo, *overrides):
    """Train (and evaluate) ``algo`` in this process, as ``train.py algo=... <overrides>`` would."""
    run_dir = tmp_path / algo
    _recipe().train(_cfg(f"algo={algo}", f"run_dir={run_dir}", *TINY, *overrides))
    return run_dir


def _run_script(tmp_path, algo, *overrides):
    """``train.py`` as a command: the hydra entry point itself."""
    run_dir = tmp_path / algo
    subprocess.run([sys.executable, str(RECIPE / "train.py"), f"algo={algo}", f"run_dir={run_dir}", *TINY, *overrides],
                   check=True, cwd=ROOT, capture_output=True)
    return run_dir


@pytest.mark.parametrize("algo", ["iql", "cql", "td3bc", "bc", "bc_nll"])
def test_each_algo_trains_checkpoints_and_evaluates(hopper_data, tmp_path, algo):
    run_dir = _run(tmp_path, algo, "train.steps=12")
    results = json.loads((run_dir / "eval" / "results.json").read_text())
    assert results["step"] == 12 and results["dataset"] == "minari:tdp/hopper/medium-v0"
    from torchrl_tdp.data import load_offline_data
    assert results["dataset_fingerprint"] == load_offline_data("minari:tdp/hopper/medium-v0").fingerprint()
    result = results["results"][algo]
    assert result["episodes"] == 2 and len(result["returns"]) == 2
    assert "score_mean" in result and "denoise_steps_per_decision" not in result  # a policy, not a planner
    assert result["checkpoints"] == [9, 12] and sorted(result["per_checkpoint"]) == ["12", "9"]
    assert sorted(p.name for p in (run_dir / "actors").iterdir()) == ["step_12.pt", "step_9.pt"]
    bundle = torch.load(run_dir / "checkpoint.pt", weights_only=True)
    assert bundle["step"] == 12 and bundle["algo"]["name"] == algo
    assert bundle["normalizers"]["observation"]["loc"] is not None  # every reference standardizes states


def test_a_learning_curve_is_logged_without_changing_the_training(hopper_data, tmp_path):
    curve = _run(tmp_path / "curve", "cql", "train.steps=12", "train.eval_every=5", "train.eval_episodes=1")
    steps = [int(line.split(",")[0]) for line in next(curve.glob("csv/*/scalars/eval/return_mean.csv")).read_text().split()]
    assert steps == [5, 10, 12]  # two curve points, then the final evaluation
    plain = _run(tmp_path / "plain", "cql", "train.steps=12")
    trained = [torch.load(run / "checkpoint.pt", weights_only=True)["models"] for run in (curve, plain)]
    torch.testing.assert_close(trained[0], trained[1])  # the curve's episodes leave CQL's sampling noise alone
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import training_logs

    out = tmp_path / "logs" / "cql"
    series = training_logs.main(["--run", f"curve={curve}", "--run", f"plain={plain}", "--keys", "train/q_data",
                                 "train/q_policy", "eval/score_mean", "--out", str(out)])
    assert [step for step, _ in series["train/q_policy"]["curve"]] == [5, 10, 12]  # every log step, the last too
    assert series["train/q_data"]["curve"] == series["train/q_data"]["plain"]  # the same training
    assert [step for step, _ in series["eval/score_mean"]["plain"]] == [12]  # the final score only
    rows = (out.with_suffix(".csv")).read_text().splitlines()
    assert rows[0] == "run,key,step,value" and len(rows) == 1 + 2 * 3 + 2 * 3 + 3 + 1
    assert out.with_suffix(".png").stat().st_size > 0


def test_a_run_resumes_from_its_checkpoint_and_refuses_another_algo_config_or_dataset(hopper_data, tmp_path):
    run_dir = _run_script(tmp_path, "bc", "train.steps=10")
    _run(tmp_path, "bc", "train.steps=20")
    assert torch.load(run_dir / "checkpoint.pt", weights_only=True)["step"] == 20
    steps = [int(line.split(",")[0]) for line in (next(run_dir.glob("csv/*/scalars/train/loss_bc.csv"))).read_text().split()]
    assert steps == [5, 10, 15, 20]  # resumed at 10: no step was trained twice
    with pytest.raises(ValueError, match=r"other algo settings \(algo.actor_lr: 0.0003, not 0.01\)"):
        _run(tmp_path, "bc", "train.steps=30", "algo.actor_lr=1e-2")
    _run(tmp_path, "bc", "algo.steps=25")  # a longer run of the same settings trains on
    assert torch.load(run_dir / "checkpoint.pt", weights_only=True)["step"] == 25
    from torchrl_tdp.data.locomotion import generate_locomotion
    generate_locomotion("hopper", "medium", 300, seed=3, dataset_id="tdp/hopper/medium-other-v0", progress=False)
    with pytest.raises(ValueError, match="was trained on minari:tdp/hopper/medium-v0"):
        _run(tmp_path, "bc", "train.steps=30", "dataset.spec=minari:tdp/hopper/medium-other-v0")


def test_the_score_averages_the_last_checkpoints_actors(hopper_data, tmp_path):
    run_dir = _run(tmp_path, "bc", "train.steps=12", "algo.actor_lr=1e-2")
    result = json.loads((run_dir / "eval" / "results.json").read_text())["results"]["bc"]
    own = [result["per_checkpoint"][s]["return_mean"] for s in ("9", "12")]
    assert own[0] != own[1]  # each checkpoint's own actor was evaluated, not the final one twice
    assert result["return_mean"] == pytest.approx(sum(own) / 2)
    actors = [torch.load(run_dir / "actors" / f"step_{s}.pt", weights_only=True) for s in (9, 12)]
    final = torch.load(run_dir / "checkpoint.pt", weights_only=True)["models"]
    assert [a["step"] for a in actors] == [9, 12]
    for key, value in actors[1]["models"]["actor"].items():  # the last actor is the final checkpoint's
        torch.testing.assert_close(value, final[f"actor_network_params.{key}"] if f"actor_network_params.{key}" in final
                                   else final[f"actor_network.{key}"])


def test_a_finished_run_without_the_averaged_actors_is_refused(hopper_data, tmp_path):
    _run(tmp_path, "bc", "train.steps=12", "evaluate.checkpoints=1")
    with pytest.raises(ValueError, match=r"lacks the actors of steps \[6, 9\]"):
        _run(tmp_path, "bc", "train.steps=12", "evaluate.checkpoints=3")


def _built(*overrides):
    """The recipe's parts for ``overrides``, as ``train.py`` builds them: (utils, cfg, replay buffer of
    ``train.batch_size``, models, loss, target updater)."""
    from torchrl_tdp.data import load_offline_data
    from torchrl_tdp.envs import close_env

    utils, cfg = _utils(), _cfg(*overrides)
    data = load_offline_data(cfg.dataset.spec)
    loc, scale = utils.observation_stats(data)
    buffer = utils.make_replay_buffer(data, cfg.train.batch_size, loc, scale, utils.reward_transform(cfg, data))
    env = utils.make_eval_env(data, 1, loc, scale)
    spec = env.action_spec_unbatched
    close_env(env)
    models = utils.make_models(cfg, data.obs_dim, spec)
    loss, target = utils.make_loss(cfg, models, spec)
    return utils, cfg, buffer, models, loss, target


def test_bc_loss_decreases_on_the_data(hopper_data):
    utils, cfg, buffer, _, loss, target = _built("algo=bc", "algo.hidden_sizes=[32,32]", "train.batch_size=64")
    optimizer = utils.make_optimizers(cfg, loss)["actor"]
    assert target is None
    batch = buffer.sample()
    first = float(loss(batch)["loss_bc"].detach())
    for step in range(300):
        optimizer.zero_grad()
        utils.loss_terms(cfg, loss, buffer.sample(), step + 1)["loss_bc"].backward()
        optimizer.step()
    assert float(loss(batch)["loss_bc"].detach()) < 0.7 * first  # the sampled actions' noise is the floor


def test_likelihood_bc_minimizes_the_actors_negative_log_likelihood_of_the_data_actions(hopper_data):
    _, _, buffer, models, loss, _ = _built("algo=bc_nll", "algo.hidden_sizes=[16,16]", "train.batch_size=32")
    batch = buffer.sample()
    nll = -models["actor"].get_dist(batch.clone()).log_prob(batch["action"]).mean()
    torch.testing.assert_close(loss(batch)["loss_bc"], nll)  # not the MSE of a sampled action


def test_the_replay_buffer_standardizes_observations_and_scales_rewards(hopper_data):
    utils = _utils()
    from torchrl_tdp.data import load_offline_data

    cfg = _cfg("algo=iql", "algo.reward_multiplier=5.0", "algo.reward_bias=-1.0")
    data = load_offline_data(cfg.dataset.spec)
    scale, bias = utils.reward_transform(cfg, data)
    t = data.transitions
    returns = torch.zeros(int(t["episode"].max()) + 1).index_add_(0, t["episode"], t["next", "reward"].reshape(-1))
    assert scale == pytest.approx(5000.0 / float(returns.max() - returns.min())) and bias == -1.0
    loc, std = utils.observation_stats(data)
    batch = utils.make_replay_buffer(data, 64, loc, std, (scale, bias)).sample()
    raw = t[batch["index"]]  # the stored transitions stay as loaded; the sample is transformed
    torch.testing.assert_close(batch["observation"], (raw["observation"] - loc) / std)
    torch.testing.assert_close(batch["next", "observation"], (raw["next", "observation"] - loc) / std)
    torch.testing.assert_close(batch["next", "reward"], raw["next", "reward"] * scale + bias)
    torch.testing.assert_close(batch["action"], raw["action"])


@pytest.mark.parametrize("override, message", [
    ("algo.expectile=1.5", "algo.expectile"), ("algo=cql algo.actor=deterministic", "algo.actor"),
    ("algo.init=xavier", "algo.init"), ("algo.critic_hidden_sizes=[0]", "algo.critic_hidden_sizes"),
    ("algo=cql algo.alpha_lr=0", "algo.alpha_lr"), ("algo.reward_multiplier=0", "algo.reward_multiplier"),
    ("algo.hidden_sizes=[]", "algo.hidden_sizes"), ("train.steps=0", "train.steps"),
    ("algo.reward_normalization=max", "reward_normalization"), ("evaluate.checkpoints=0", "evaluate.checkpoints"),
    ("evaluate.checkpoints=41", "reach back past step 0"), ("algo=cql algo.penalty=paper", "algo.penalty"),
])
def test_bad_settings_are_refused_by_name(override, message):
    overrides = override.split() if override.startswith("algo=") else ["algo=iql", override]
    with pytest.raises(ValueError, match=message):
        _utils().validate_config(_cfg(*overrides))


@pytest.mark.parametrize("algo, loss_function", [("bc_nll", "l2"), ("bc", "null")])
def test_a_bc_loss_function_that_contradicts_the_algo_is_refused(algo, loss_function):
    with pytest.raises(ValueError, match="algo.loss_function"):
        _utils().validate_config(_cfg(f"algo={algo}", f"algo.loss_function={loss_function}"))


@pytest.mark.parametrize("overrides", [["algo=iql"], ["algo=cql"], ["algo=cql", "algo.penalty=torchrl"],
                                       ["algo=cql", "algo.with_lagrange=true"], ["algo=td3bc"]])
def test_one_backward_of_the_summed_terms_trains_each_part_on_its_own_loss(hopper_data, overrides):
    """The recipe sums the loss terms into one backward (torchrl's recipes step each part after
    its own): that is only the same update if no term reaches another part's parameters, e.g.
    CQL's penalty or the Q loss the actor through the sampled actions."""
    utils, cfg, buffer, _, loss, _ = _built(*overrides, "algo.hidden_sizes=[16,16]", "train.batch_size=32")
    algo = cfg.algo.name
    torch.manual_seed(0)
    step = max(cfg.algo.get("bc_steps", 0) + 1, cfg.algo.get("policy_update_delay", 1))  # the actor's own objective
    terms = {k: v for k, v in utils.loss_terms(cfg, loss, buffer.sample(), step).items() if k.startswith("loss_")}
    assert "loss_actor" in terms and len(terms) > 1
    actor = list(loss.actor_network_params.flatten_keys().values())
    critic = list(loss.qvalue_network_params.flatten_keys().values())
    if algo == "iql":
        critic += list(loss.value_network_params.flatten_keys().values())
    if algo == "cql" and cfg.algo.with_lagrange:  # a large Lagrange multiplier, where its term's reach into Q would show
        with torch.no_grad():
            loss.log_alpha_prime.fill_(2.0)
        terms = {k: v for k, v in utils.loss_terms(cfg, loss, buffer.sample(), step).items() if k.startswith("loss_")}

    def grads(total, params):
        return torch.autograd.grad(total, [p for p in params if p.requires_grad], retain_graph=True, allow_unused=True)

    summed = sum(terms.values())
    temperatures = ("loss_alpha", "loss_alpha_prime")  # CQL's entropy temperature and Lagrange multiplier
    critics_own = sum(v for k, v in terms.items() if k != "loss_actor" and k not in temperatures)
    for full, own in zip(grads(summed, actor), grads(terms["loss_actor"], actor)):
        torch.testing.assert_close(full, own)
    for full, own in zip(grads(summed, critic), grads(critics_own, critic)):
        torch.testing.assert_close(full, own)  # Q by its TD loss and CQL's penalty only
    if algo == "cql":
        assert ("loss_alpha_prime" in terms) == cfg.algo.with_lagrange
        for name in (t for t in temperatures if t in terms):
            param = loss.log_alpha if name == "loss_alpha" else loss.log_alpha_prime
            torch.testing.assert_close(grads(summed, [param])[0], grads(terms[name], [param])[0])


@pytest.mark.parametrize("algo", ["iql", "cql", "td3bc"])
def test_the_q_diagnostics_read_the_losses_own_critics(hopper_data, algo):
    """``q_data`` is the smaller critic's Q of the data actions, as the loss itself predicts them;
    ``q_policy`` the same at the actor's deterministic actions."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    utils, _, buffer, _, loss, _ = _built(f"algo={algo}", "algo.hidden_sizes=[16,16]", "train.batch_size=32")
    torch.manual_seed(0)
    batch = buffer.sample()
    key = loss.tensor_keys.state_action_value

    def smaller_q(data):
        inputs = data.select("observation", "action")
        if hasattr(loss, "_vmap_qvalue_networkN0"):  # torchrl's own batched forward over the critics
            q = loss._vmap_qvalue_networkN0(inputs, loss.qvalue_network_params)[key]
        else:
            stacked = inputs.expand(loss.num_qvalue_nets, *data.batch_size)
            q = loss._vmap_qvalue_network00(stacked, loss.qvalue_network_params)[key]
        return float(q.min(0).values.mean())

    diagnostics = utils.q_diagnostics(loss, batch)
    assert diagnostics["q_data"] == pytest.approx(smaller_q(batch), rel=1e-5)
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        on_policy = batch.clone().set("action", loss.actor_network(batch.select("observation"))["action"])
    assert diagnostics["q_policy"] == pytest.approx(smaller_q(on_policy), rel=1e-5)
    assert diagnostics["q_policy"] != pytest.approx(diagnostics["q_data"])
    assert diagnostics["q_policy_minus_data"] == pytest.approx(diagnostics["q_policy"] - diagnostics["q_data"])


@pytest.mark.parametrize("penalty", ["per_state", "torchrl"])
def test_the_per_state_cql_penalty_takes_each_states_log_sum_exp_over_all_its_sampled_actions(
        hopper_data, monkeypatch, penalty):
    """With Q depending on the state only, the CQL paper's gap at each state is the log-sum-exp of
    the sampled actions' log-densities alone (Q at s cancels): log(n 2^d + n e^-l_s + n e^-l_s'),
    for actions of log-density l_s from pi(.|s) and l_s' from pi(.|s'). torchrl's own penalty
    differs from it (3 actions per log-sum-exp, pi(.|s')'s actions scored at s')."""
    from tensordict import TensorDict

    utils, cfg, _, _, loss, _ = _built("algo=cql", f"algo.penalty={penalty}", "algo.hidden_sizes=[16,16]")
    with torch.no_grad():
        for name, weight in loss.qvalue_network_params.flatten_keys().items():
            if name.endswith("0.weight"):
                weight[..., 11:] = 0.0  # the first layer ignores the action (Hopper: 11 obs, 3 action dims)
    n, batch, log_density = cfg.algo.num_random, 6, {0.0: -1.0, 1.0: 2.0}  # pi's log-density at s, at s'

    def policy_actions(data, actor_params, num_actions=10):
        obs = data["observation"].repeat_interleave(num_actions, 0)
        log_prob = torch.full(obs.shape[:1], log_density[float(obs[0, 0])])
        return TensorDict({"observation": obs, "action": torch.zeros(len(obs), 3)}, [len(obs)]), log_prob

    monkeypatch.setattr(loss, "_get_policy_actions", policy_actions)
    torch.manual_seed(0)
    obs = torch.randn(batch, 11)
    obs[:, 0] = 0.0
    next_obs = torch.randn(batch, 11) * 3
    next_obs[:, 0] = 1.0
    data = TensorDict({"observation": obs, "action": torch.rand(batch, 3) * 2 - 1, "next": {
        "observation": next_obs, "reward": torch.ones(batch, 1), "done": torch.zeros(batch, 1, dtype=torch.bool),
        "terminated": torch.zeros(batch, 1, dtype=torch.bool)}}, [batch])
    loss.q_loss(data)
    penalty_value, _ = loss.cql_loss(data)
    per_state_gap = cfg.algo.min_q_weight * math.log(n * 2 ** 3 + n * math.exp(1.0) + n * math.exp(-2.0))
    if penalty == "per_state":
        torch.testing.assert_close(data["cql_q1_loss"], torch.full((batch,), per_state_gap))
        torch.testing.assert_close(penalty_value, torch.tensor(2 * per_state_gap))
    else:
        assert abs(float(penalty_value) - 2 * per_state_gap) > 1.0


def test_hydra_picks_a_references_per_dataset_settings():
    """configs/algo_task/<algo>_<task>.yaml: CORL's IQL is deterministic on Hopper medium, stochastic on
    Walker2d; CORL's CQL scales rewards on Hopper medium only."""
    assert _cfg("algo=iql", "task=hopper_medium").algo.actor == "deterministic"
    assert _cfg("algo=iql", "task=hopper_medium").algo.tau == 0.001
    assert _cfg("algo=iql", "task=walker2d_medium").algo.actor == "tanh_normal"
    assert _cfg("algo=iql", "task=hopper_medium_expert").algo.expectile == 0.5
    hopper, replay = (_cfg("algo=cql", f"task={t}").algo for t in ("hopper_medium", "hopper_medium_replay"))
    assert (hopper.reward_normalization, hopper.reward_multiplier, hopper.reward_bias) == ("returns", 5.0, -1.0)
    assert replay.reward_normalization == "none"


def test_the_deterministic_iql_actor_regresses_the_data_action_weighted_by_its_clipped_advantage(hopper_data):
    utils, cfg, buffer, _, loss, _ = _built("algo=iql", "algo.hidden_sizes=[16,16]", "train.batch_size=32")
    assert isinstance(loss, utils.DeterministicIQLLoss)
    batch = buffer.sample()
    actor_loss, _ = loss.actor_loss(batch.clone())
    with torch.no_grad():
        action = loss.actor_network(batch.select("observation").clone())["action"]
        qs = []
        for i in range(2):
            with loss.target_qvalue_network_params[i].to_module(loss.qvalue_network):
                qs.append(loss.qvalue_network(batch.select("observation", "action").clone())["state_action_value"])
        value = loss.value_network(batch.select("observation").clone())["state_value"]
    weight = torch.exp((torch.stack(qs).min(0).values - value).squeeze(-1) * cfg.algo.temperature).clamp_max(100)
    expected = (weight * (action - batch["action"]).pow(2).sum(-1)).mean()
    torch.testing.assert_close(actor_loss, expected)
    actor_loss.backward()
    assert all(p.grad is None for p in loss.qvalue_network_params.values(True, True))  # the actor's loss only


def test_corl_initialization_is_orthogonal_with_a_small_output_layer(hopper_data):
    utils, cfg, _, models, _, _ = _built("algo=cql")
    linears = [m for m in models["qvalue"].modules() if isinstance(m, torch.nn.Linear)]
    assert [layer.out_features for layer in linears] == [256, 256, 256, 1]
    hidden = linears[1].weight  # square: W W^T = gain^2 I
    torch.testing.assert_close(hidden @ hidden.T, 2.0 * torch.eye(256), atol=1e-4, rtol=0)
    assert float(linears[-1].weight.norm()) == pytest.approx(1e-2, rel=1e-4)  # a unit row at gain 1e-2
    actor_out = [m for m in models["actor"].modules() if isinstance(m, torch.nn.Linear)][-1]
    assert torch.all(actor_out.bias[3:] == cfg.algo.actor_log_std_offset) and torch.all(actor_out.bias[:3] == 0)
