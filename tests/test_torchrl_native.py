"""The planners, losses and data where TorchRL's own machinery takes over."""
import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.envs import ExplorationType, GymEnv, InitTracker, TransformedEnv, set_exploration_type
from torchrl.modules.utils import get_primers_from_module

from test_objectives import ACT as T_ACT
from test_objectives import OBS as T_OBS
from test_objectives import K as T_K
from test_objectives import toy_segments
from test_planners import ACT, OBS, make_diffuser, make_tdp
from torchrl_tdp.data import SegmentDataset, flat_steps
from torchrl_tdp.envs import PreviousReward, close_env, make_env
from torchrl_tdp.modules import TemporalUnet, ValueNetwork
from torchrl_tdp.objectives import TemporalDiffusionLoss, ValueGuideLoss


def _first_step(n=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict({"observation": torch.randn(n, OBS, generator=g), "is_init": torch.ones(n, 1, dtype=torch.bool),
                       "previous_reward": torch.zeros(n, 1)}, [n])


@pytest.mark.parametrize("context", [torch.inference_mode, torch.no_grad])
@pytest.mark.parametrize("build", [make_tdp, make_diffuser], ids=["tdp", "diffuser"])
def test_guided_planning_under_inference_mode(context, build):
    planner = build()
    assert planner.guide is not None
    with context():
        td = planner(_first_step())
        nxt = _first_step(seed=1)
        nxt["is_init"][:] = False
        nxt.update(td["next"].select("planner"))
        action = planner(nxt)["action"]
    assert action.shape == (2, ACT) and bool(torch.isfinite(action).all())


@pytest.mark.parametrize("kind", [ExplorationType.DETERMINISTIC, ExplorationType.MODE, ExplorationType.MEAN])
def test_deterministic_exploration_gives_one_action(kind):
    planner = make_tdp()
    with set_exploration_type(kind):
        first = planner(_first_step())
        again = planner(_first_step())
        assert torch.equal(first["action"], again["action"])
        # a refinement from the same state is deterministic too, and its candidates stay distinct
        state = first["next"].select("planner")
        step = lambda: planner(_first_step(seed=1).update({"is_init": torch.zeros(2, 1, dtype=torch.bool)}).update(state))  # noqa: E731
        assert torch.equal(step()["action"], step()["action"])
    assert not torch.equal(first["next", "planner", "plans"][:, 0], first["next", "planner", "plans"][:, 1])
    with set_exploration_type(ExplorationType.RANDOM):
        assert not torch.equal(planner(_first_step())["action"], planner(_first_step())["action"])


def test_primer_brings_what_the_planner_reads():
    planner = make_tdp()  # replan="value": reads previous_reward
    primers = get_primers_from_module(planner)
    assert {type(t).__name__ for t in primers} == {"TensorDictPrimer", "PreviousReward"}
    assert type(make_tdp(replan="never").make_tensordict_primer()).__name__ == "TensorDictPrimer"

    env = GymEnv("Hopper-v5", policy=planner)
    td = env.rollout(6, planner)
    env.close()
    assert td["planner", "denoise_steps"].reshape(-1).tolist() == [8, 1, 1, 1, 1, 1]
    # the reward of each step reaches the next decision
    torch.testing.assert_close(td["previous_reward"][1:], td["next", "reward"][:-1].float())


def test_auto_registering_collector_wires_transforms_once():
    planner = make_tdp(threshold=float("inf"))  # reads previous_reward, never replans: one triangular plan
    collector = Collector(GymEnv("Hopper-v5"), planner, frames_per_batch=5, total_frames=10,
                          auto_register_policy_transforms=True)
    batches = [b["planner", "denoise_steps"].reshape(-1).tolist() for b in collector]
    collector.shutdown()
    assert batches == [[8, 1, 1, 1, 1], [1, 1, 1, 1, 1]]
    # an env that already has them gets nothing twice
    env = TransformedEnv(GymEnv("Hopper-v5"), InitTracker())
    env.append_transform(planner.make_tensordict_primer())
    collector = Collector(env, planner, frames_per_batch=4, total_frames=4, auto_register_policy_transforms=True)
    next(iter(collector))
    transforms = list(collector.env.transform) if hasattr(collector.env, "transform") else []
    flat = [t for tr in transforms for t in (list(tr) if hasattr(tr, "__iter__") else [tr])]
    assert sum(isinstance(t, PreviousReward) for t in flat) == 1
    collector.shutdown()


def test_env_without_primer_is_refused_not_silently_replanned():
    planner = make_tdp(replan="never")
    env = TransformedEnv(GymEnv("Hopper-v5"), InitTracker())
    with pytest.raises(KeyError, match="make_tensordict_primer"):
        env.rollout(3, planner)
    env.close()
    stateless = make_tdp(replan="never")
    with pytest.warns(UserWarning, match="plans from scratch"):
        stateless(TensorDict({"observation": torch.randn(1, OBS)}, [1]))


def _loss_and_batch(reduction=None):
    net = TemporalUnet(T_OBS + T_ACT, T_K, dim=8, dim_mults=(1, 2))
    loss = TemporalDiffusionLoss(net, T_K, T_OBS, T_ACT, reduction=reduction)
    return loss, toy_segments(8, torch.Generator().manual_seed(0))


def test_losses_take_keywords_leading_dims_reductions_and_collector_masks():
    loss, td = _loss_and_batch()
    torch.manual_seed(0)
    from_td = loss(td.clone())["loss_diffusion"]
    torch.manual_seed(0)
    from_kwargs = loss(observation=td["observation"], action=td["action"], mask=td["mask"])[0]
    torch.testing.assert_close(from_td, from_kwargs)
    torch.manual_seed(0)
    torch.testing.assert_close(loss(td.clone().reshape(2, 4, -1))["loss_diffusion"], from_td)
    # torchrl's SliceSampler(pad_output=True) mask is read when no "mask" entry is there
    collector_style = td.exclude("mask")
    collector_style["collector", "mask"] = td["mask"].unsqueeze(-1)
    torch.manual_seed(0)
    torch.testing.assert_close(loss(collector_style)["loss_diffusion"], from_td)
    per_element, _ = _loss_and_batch("none")
    per_element.load_state_dict(loss.state_dict())
    torch.manual_seed(0)
    out = per_element(td.clone().reshape(2, 4, -1))["loss_diffusion"]
    assert out.shape == (2, 4, 8, T_OBS + T_ACT)
    assert bool((out.reshape(8, 8, -1)[~td["mask"]] == 0).all())  # padded steps weigh nothing
    value = ValueGuideLoss(ValueNetwork(T_OBS + T_ACT, T_K, dim=8, dim_mults=(1, 2), hidden_dim=8), T_K, T_OBS, T_ACT,
                           reduction="none")
    assert value(td.clone().reshape(2, 4, -1))["loss_value"].shape == (2, 4, 1)
    with pytest.raises(ValueError, match="unknown reduction"):
        TemporalDiffusionLoss(TemporalUnet(T_OBS + T_ACT, T_K, dim=8, dim_mults=(1, 2)), T_K, T_OBS, T_ACT, reduction="max")


def _torchrl_layout(episodes: int = 3, length: int = 30, with_episode: bool = True) -> TensorDict:
    """Step data exactly as TorchRL's offline datasets give it: float64, [N, 1] rewards and flags."""
    n = episodes * length
    g = torch.Generator().manual_seed(0)
    done = torch.zeros(n, 1, dtype=torch.bool)
    done[length - 1 :: length] = True
    data = {
        "observation": torch.randn(n, OBS, generator=g, dtype=torch.float64),
        "action": torch.rand(n, ACT, generator=g, dtype=torch.float64) * 2 - 1,
        "done": torch.zeros(n, 1, dtype=torch.bool),
        "terminated": torch.zeros(n, 1, dtype=torch.bool),
        "next": {
            "observation": torch.randn(n, OBS, generator=g, dtype=torch.float64),
            "reward": torch.ones(n, 1, dtype=torch.float64),
            "done": done,
            "terminated": done.clone(),
            "truncated": torch.zeros(n, 1, dtype=torch.bool),
        },
    }
    if with_episode:  # MinariExperienceReplay has it; D4RLExperienceReplay does not
        data["episode"] = torch.arange(episodes).repeat_interleave(length).to(torch.int64)
    return TensorDict(data, [n])


@pytest.mark.parametrize("with_episode", [True, False], ids=["minari_layout", "d4rl_layout"])
def test_segment_dataset_reads_torchrl_dataset_layouts(with_episode):
    td = _torchrl_layout(with_episode=with_episode)
    steps = flat_steps(td)
    assert steps["episode"].tolist() == torch.arange(3).repeat_interleave(30).tolist()
    data = SegmentDataset(td, horizon=8, batch_size=16, discount=1.0)
    batch = data.sample()
    assert batch["observation"].shape == (16, 8, OBS) and batch["observation"].dtype == torch.float32
    # return-to-go of an all-ones reward is the number of steps left in the episode
    targets = data.buffer[:]["value_target"].reshape(3, 30)
    assert targets[0, :3].tolist() == [30.0, 29.0, 28.0] and targets[2, -1].item() == 1.0


class HostSyncs(torch.overrides.TorchFunctionMode):
    """Counts the calls that make the host wait for a device (a CPU proxy of CUDA's sync debug mode)."""

    SYNCS = {"__bool__", "__int__", "__float__", "__index__", "item", "tolist", "nonzero"}

    def __init__(self):
        super().__init__()
        self.count = 0

    def __torch_function__(self, func, types, args=(), kwargs=None):
        self.count += getattr(func, "__name__", "") in self.SYNCS
        return func(*args, **(kwargs or {}))


def _refinement_syncs(planner) -> int:
    td = planner(_first_step())
    nxt = _first_step(seed=1)
    nxt["is_init"][:] = False
    nxt.update(td["next"].select("planner"))
    with HostSyncs() as syncs:
        planner(nxt)
    return syncs.count


def test_host_syncs_per_decision_and_loss_step():
    # one sync picks the envs to refine, one the envs to replan; validation adds one per input and output
    assert _refinement_syncs(make_tdp(validate=False)) == 2
    assert _refinement_syncs(make_tdp(validate=False, replan_depth=2)) == 3  # + the envs that replan warm
    assert _refinement_syncs(make_tdp(validate=True)) == 6  # + observation, state, reward, the actions planned
    assert _refinement_syncs(make_diffuser(validate=False)) == 2
    loss, td = _loss_and_batch()
    loss(td)  # builds the level table once
    with HostSyncs() as syncs:
        loss(td)
    assert syncs.count == 3  # observation and action finiteness, a mask with some valid step
    fast = TemporalDiffusionLoss(loss.denoiser, T_K, T_OBS, T_ACT, validate=False)
    fast(td)
    with HostSyncs() as syncs:
        fast(td)
    assert syncs.count == 0


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_planner_on_cuda_with_env_on_cpu():
    planner = make_tdp().to("cuda")
    out = planner(_first_step())
    assert out["action"].device.type == "cpu"
    torch.cuda.set_sync_debug_mode("warn")
    _refinement_syncs(planner)
    torch.cuda.set_sync_debug_mode(0)


def test_closing_a_batched_env_keeps_the_thread_count(monkeypatch):
    """torchrl's SerialEnv.close() raises torch's thread count (up to the count at torchrl's
    import plus its workers): a one-thread job sharing cores then spins OpenMP threads."""
    import torchrl

    monkeypatch.setattr(torchrl, "_THREAD_POOL_INIT", 8)  # as on a machine with 8 cores
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        env = make_env("Pendulum-v1", num_envs=2)
        env.reset()  # starts its workers
        env.close()
        assert torch.get_num_threads() > 1  # what torchrl does; if this fails, close_env may go
        torch.set_num_threads(1)
        env = make_env("Pendulum-v1", num_envs=2)
        env.reset()
        close_env(env)
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(threads)
