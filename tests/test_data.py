import urllib.error

import pytest
import torch
from tensordict import TensorDict

from torchrl_tdp.data import (CDFNormalizer, Normalizer, SegmentDataset, discounted_returns, fit_normalizer, load_offline_data,
                              make_segment_buffer, normalizer_from_state)
from torchrl_tdp.data.generate import generate_pointmaze, load_or_generate, pointmaze_dataset_id
from torchrl_tdp.data.offline import OfflineData
from torchrl_tdp.data.pointmaze import (GOAL_RADIUS, WaypointController, WaypointPolicy, collect_episode,
                                       make_pointmaze)


@pytest.fixture()
def minari_root(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    return tmp_path


@pytest.fixture()
def small_umaze(minari_root):
    card = generate_pointmaze("umaze", total_steps=1200, episode_steps=500, ref_episodes=2, progress=False)
    return card


def test_generated_dataset_round_trip(small_umaze):
    assert small_umaze["episodes"] == 3 and small_umaze["steps"] == 1200
    data = load_offline_data("minari:tdp/pointmaze/umaze-dense-v0")
    t = data.transitions
    assert t.numel() == 1200 and data.num_episodes == 3
    assert data.obs_dim == 6 and data.action_dim == 2  # xy, velocity and the goal
    assert float(t["observation"].abs().sum()) > 0 and float(t["action"].abs().sum()) > 0
    assert float(t["next", "reward"].abs().sum()) > 0
    same = t["episode"][1:] == t["episode"][:-1]
    assert torch.equal(t["next", "observation"][:-1][same], t["observation"][1:][same])
    ends = ~same
    # every episode ends truncated (fixed-length data episodes), and only there
    last = torch.cat([ends, torch.ones(1, dtype=torch.bool)])
    assert torch.equal(t["next", "truncated"].squeeze(-1), last)
    assert not bool(t["next", "terminated"].any())
    assert t["step"].tolist()[:3] == [0, 1, 2] and int(t["step"][500]) == 0
    assert data.ref_min_score < data.ref_max_score
    assert data.eval_env_spec["id"] == "PointMaze_UMaze-v3"


def test_one_episode_dataset(minari_root):
    generate_pointmaze("umaze", total_steps=300, episode_steps=1000, ref_episodes=1, progress=False, dataset_id="tdp/pointmaze/one-v0")
    data = load_offline_data("minari:tdp/pointmaze/one-v0")
    assert data.num_episodes == 1 and data.transitions.numel() == 300
    seg = SegmentDataset(data, horizon=8, batch_size=4)
    assert seg.sample().batch_size == torch.Size([4, 8])


def test_regeneration_is_reproducible(minari_root):
    a = generate_pointmaze("umaze", total_steps=400, episode_steps=200, ref_episodes=1, progress=False, dataset_id="tdp/pointmaze/a-v0")
    b = generate_pointmaze("umaze", total_steps=400, episode_steps=200, ref_episodes=1, progress=False, dataset_id="tdp/pointmaze/b-v0")
    da, db = load_offline_data("minari:tdp/pointmaze/a-v0"), load_offline_data("minari:tdp/pointmaze/b-v0")
    assert torch.equal(da.transitions["observation"], db.transitions["observation"])
    assert torch.equal(da.transitions["action"], db.transitions["action"])
    assert a["return_mean"] == b["return_mean"]
    with pytest.raises(FileExistsError, match="overwrite"):
        generate_pointmaze("umaze", total_steps=10, ref_episodes=1, progress=False, dataset_id="tdp/pointmaze/a-v0")


def _toy_steps(lengths):
    ep = torch.cat([torch.full((n,), i) for i, n in enumerate(lengths)])
    step = torch.cat([torch.arange(n) for n in lengths])
    return TensorDict({"episode": ep, "step": step, "x": (100 * ep + step).float()}, [len(ep)])


def test_segments_shape_and_mask_at_episode_ends():
    buffer = make_segment_buffer(_toy_steps([3, 10, 6]), horizon=4, batch_size=64, generator=torch.Generator().manual_seed(0))
    batch = buffer.sample()
    assert batch.batch_size == torch.Size([64, 4])
    x, mask, step = batch["x"], batch["mask"], batch["step"]
    # valid steps are consecutive steps of one episode; padding repeats the last real step
    expected_valid = step == step[:, :1] + torch.arange(4)
    assert torch.equal(mask, expected_valid)
    assert bool((x[~mask] == x[:, -1:].expand_as(x)[~mask]).all())
    assert bool((~mask[:, 0]).sum() == 0)
    # short episodes (length 3 < H) are included
    assert bool(((x[:, 0] < 100)).any())


def _toy_transitions(lengths, reward=1.0):
    steps = _toy_steps(lengths)
    n = steps.numel()
    return TensorDict({"observation": torch.randn(n, 2), "action": torch.rand(n, 1), "episode": steps["episode"],
                       "next": {"reward": torch.full((n, 1), reward), "terminated": torch.zeros(n, 1, dtype=torch.bool)}},
                      [n])


@pytest.mark.parametrize("kwargs, message", [
    ({"horizon": 0, "batch_size": 4}, "horizon must be an integer >= 1"),
    ({"horizon": 4, "batch_size": 0}, "batch_size must be an integer >= 1"),
    ({"horizon": 11, "batch_size": 4}, "longer than every episode .* longest has 10 steps"),
])
def test_segment_dataset_refuses_sizes_that_give_empty_or_padded_batches(kwargs, message):
    with pytest.raises(ValueError, match=message):
        SegmentDataset(_toy_transitions([3, 10, 6]), **kwargs)
    assert SegmentDataset(_toy_transitions([3, 10, 6]), horizon=10, batch_size=2).sample().shape == (2, 10)


def test_segment_dataset_refuses_a_non_finite_reward_at_construction():
    data = _toy_transitions([3, 10, 6])
    data["next", "reward"][5] = float("nan")
    with pytest.raises(ValueError, match="1 non-finite values .first at step 5, episode 1"):
        SegmentDataset(data, horizon=4, batch_size=2)


def test_normalizers_invert_exactly():
    data = torch.randn(500, 4, dtype=torch.float64).float() * torch.tensor([1.0, 10.0, 0.1, 0.0]) + 3
    for kind in ("gaussian", "limits"):
        norm = Normalizer.fit(data, kind)
        torch.testing.assert_close(norm.unnormalize(norm.normalize(data)), data, rtol=1e-5, atol=1e-5)
    lim = Normalizer.fit(data, "limits").normalize(data)
    assert float(lim[:, :3].min()) == pytest.approx(-1, abs=1e-5) and float(lim[:, :3].max()) == pytest.approx(1, abs=1e-5)
    with pytest.raises(ValueError, match="NaN"):
        Normalizer.fit(torch.tensor([[float("nan")]]))
    with pytest.raises(ValueError, match="unknown affine normalizer"):
        Normalizer.fit(data, "minmax")
    with pytest.raises(ValueError, match="unknown normalizer 'minmax'"):
        fit_normalizer(data, "minmax")


def test_cdf_normalizer_matches_the_empirical_cdf_and_clamps():
    """Decision Diffuser's CDFNormalizer: 2 F(x) - 1 with F the share of data <= x, linear between
    the data's values; inputs clamped to the data's range; unnormalize inverts it and clamps."""
    torch.manual_seed(0)
    data = torch.stack([torch.randn(5000).exp(), torch.randint(0, 3, (5000,)).float(), torch.full((5000,), 2.0)], -1)
    norm = fit_normalizer(data, "cdf")
    assert isinstance(norm, CDFNormalizer) and norm.dim == 3
    z = norm.normalize(data)
    share_below = (data[:, :1] <= data[:, :1].T).double().mean(0)  # F at every data point of the skewed dimension
    torch.testing.assert_close(z[:, 0].double(), 2 * share_below - 1, atol=2 / 2048 + 1e-5, rtol=0)
    assert set(z[:, 1].unique().tolist()) == pytest.approx(
        [2 * float((data[:, 1] <= v).float().mean()) - 1 for v in (0.0, 1.0, 2.0)], abs=1e-5)
    assert bool((z[:, 2] == 0).all())  # a constant dimension
    torch.testing.assert_close(norm.unnormalize(z)[:, 0], data[:, 0], atol=1e-3, rtol=1e-3)
    assert bool((norm.unnormalize(z)[:, 2] == 2.0).all())
    outside = torch.tensor([[-5.0, -5.0, 2.0], [1e6, 7.0, 2.0]])
    torch.testing.assert_close(norm.unnormalize(norm.normalize(outside)), torch.stack([data.min(0).values, data.max(0).values]))
    torch.testing.assert_close(norm.unnormalize(torch.full((1, 3), 3.0)), data.max(0).values.unsqueeze(0))
    rebuilt = normalizer_from_state(norm.state())
    torch.testing.assert_close(rebuilt.normalize(data), z)
    with pytest.raises(ValueError, match="unknown kind 'minmax'"):
        normalizer_from_state({"kind": "minmax"})
    with pytest.raises(ValueError, match="3 dims got values whose last dim is 6"):  # reshaping would regroup them
        norm.normalize(torch.zeros(4, 6))


def test_value_targets_on_three_step_toy():
    reward = torch.tensor([1.0, 2.0, 3.0, 5.0, 7.0])
    episode = torch.tensor([0, 0, 0, 1, 1])
    terminated = torch.tensor([False, False, True, False, False])
    g = discounted_returns(reward, episode, terminated, 0.5)
    assert g.tolist() == pytest.approx([1 + 0.5 * 2 + 0.25 * 3, 2 + 0.5 * 3, 3, 5 + 0.5 * 7, 7])
    g = discounted_returns(reward, episode, terminated, 0.5, termination_penalty=-100)
    assert g.tolist() == pytest.approx([1 + 1 + 0.25 * -97, 2 + 0.5 * -97, -97, 8.5, 7])
    g = discounted_returns(reward, episode, terminated, 0.5, horizon=2)
    assert g.tolist() == pytest.approx([1 + 0.5 * 2, 2 + 0.5 * 3, 3, 5 + 0.5 * 7, 7])
    g = discounted_returns(reward, episode, terminated, 0.5, horizon=1)
    assert g.tolist() == pytest.approx(reward.tolist())
    with pytest.raises(ValueError, match="return horizon"):
        discounted_returns(reward, episode, terminated, 0.5, horizon=0)


@pytest.mark.parametrize("maze", ["umaze", "medium"])
def test_waypoint_controller_reaches_goals(maze):
    env = make_pointmaze(maze, continuing=False, reset_target=False)
    controller = WaypointController.for_env(env)
    reached = 0
    for seed in range(10):
        obs, _ = env.reset(seed=seed)
        while True:
            obs, _, terminated, truncated, _ = env.step(controller(obs))
            if terminated or truncated:
                break
        reached += bool(terminated)
    assert reached >= 9


def test_the_waypoint_policy_acts_as_the_controller_on_the_flattened_observation():
    env = make_pointmaze("medium", continuing=True, reset_target=False)
    controller = WaypointController.for_env(env)
    policy = WaypointPolicy.for_env_id("PointMaze_Medium-v3")
    observations, expected = [], []
    obs, _ = env.reset(seed=3)
    for _ in range(40):  # start, goal and every state in between: [x, y, vx, vy] then the goal, as make_env concatenates
        action = controller(obs)
        observations.append(torch.cat([torch.as_tensor(obs["observation"]), torch.as_tensor(obs["desired_goal"])]))
        expected.append(torch.as_tensor(action))
        obs, *_ = env.step(action)
    td = policy(TensorDict({"observation": torch.stack(observations).float().reshape(4, 10, 6)}, [4, 10]))
    assert td["action"].shape == (4, 10, 2)
    torch.testing.assert_close(td["action"].reshape(40, 2), torch.stack(expected), atol=1e-4, rtol=0)
    with pytest.raises(ValueError, match="6-dim PointMaze observation"):
        policy(TensorDict({"observation": torch.zeros(3, 4)}, [3]))


def test_the_waypoint_policys_noise_comes_from_torchs_seed():
    policy = WaypointPolicy.for_env_id("PointMaze_UMaze-v3", action_noise=0.1)
    obs = torch.tensor([[0.3, 0.1, 0.0, 0.0, 0.32, 0.12]] * 8)  # the goal in its cell: an unclipped PD action
    actions = []
    for seed in (0, 0, 1):
        torch.manual_seed(seed)
        actions.append(policy(TensorDict({"observation": obs}, [8]))["action"])
    noiseless = WaypointPolicy.for_env_id("PointMaze_UMaze-v3")(TensorDict({"observation": obs}, [8]))["action"]
    assert torch.equal(actions[0], actions[1]) and not torch.equal(actions[0], actions[2])
    assert 0.03 < (actions[0] - noiseless).std() < 0.2 and actions[0].abs().max() <= 1.0


def test_load_or_generate_makes_a_missing_task_dataset_once(minari_root):
    spec = "minari:" + pointmaze_dataset_id("umaze", "dense")
    task = {"dataset": spec, "generate": ["pointmaze-umaze", "--reward", "dense", "--steps", "300"]}
    with pytest.raises(FileNotFoundError, match="generate"):
        load_or_generate(spec)
    with pytest.raises(FileNotFoundError, match="generate"):  # not the task's own dataset: not made
        load_or_generate(spec, {**task, "dataset": "minari:tdp/pointmaze/other-v0"})
    made = load_or_generate(spec, task)
    assert made.transitions.numel() == 300
    again = load_or_generate(spec, {**task, "generate": ["pointmaze-umaze", "--reward", "dense", "--steps", "50"]})
    assert again.fingerprint() == made.fingerprint()  # loaded, not made
    other = "minari:tdp/pointmaze/other-v0"
    with pytest.raises(ValueError, match="not the dataset"):
        load_or_generate(other, {"dataset": other, "generate": ["pointmaze-umaze", "--reward", "sparse", "--steps", "50"]})


def test_bad_specs_and_missing_data(minari_root, monkeypatch):
    with pytest.raises(ValueError, match="unknown dataset spec"):
        load_offline_data("hf:foo")
    with pytest.raises(FileNotFoundError, match="generate"):
        load_offline_data("minari:tdp/pointmaze/nothing-v0")
    import minari

    def offline(*args, **kwargs):
        raise urllib.error.URLError("Name or service not known")

    monkeypatch.setattr(minari, "download_dataset", offline)
    with pytest.raises(ConnectionError, match="network"):
        load_offline_data("minari:D4RL/pointmaze/umaze-v2", download=True)
    with pytest.raises(ValueError, match="unknown D4RL dataset"):
        load_offline_data("d4rl:hoppper-medium-v2")
    monkeypatch.setattr(urllib.request, "urlretrieve", offline)
    with pytest.raises(ConnectionError, match="could not download D4RL dataset 'hopper-medium-v2'.*network"):
        load_offline_data("d4rl:hopper-medium-v2")


def test_normalized_score():
    data = OfflineData(TensorDict({}, []), "x", 10.0, 110.0)
    assert data.normalized_score(60.0) == pytest.approx(50.0)


def test_failed_or_killed_overwrite_keeps_the_old_dataset(small_umaze, minari_root, monkeypatch):
    import os
    import signal
    import subprocess
    import sys
    import time

    import torchrl_tdp.data.pointmaze as pointmaze

    before = load_offline_data("minari:tdp/pointmaze/umaze-dense-v0").transitions["observation"].clone()

    def broken(*args, **kwargs):
        raise OSError("disk full")

    with monkeypatch.context() as patched, pytest.raises(OSError, match="disk full"):
        patched.setattr(pointmaze, "reference_scores", broken)
        generate_pointmaze("umaze", total_steps=600, episode_steps=300, ref_episodes=1, progress=False, overwrite=True, seed=5)
    assert torch.equal(load_offline_data("minari:tdp/pointmaze/umaze-dense-v0").transitions["observation"], before)
    # a real kill -9 halfway through a regeneration
    proc = subprocess.Popen([sys.executable, "-m", "torchrl_tdp.data.generate", "pointmaze-umaze", "--steps", "400000",
                             "--overwrite", "--seed", "7"], env={**os.environ, "MINARI_DATASETS_PATH": str(minari_root)},
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 60
    while time.time() < deadline and not list(minari_root.glob(".staging-*")):
        time.sleep(0.2)
    time.sleep(1.0)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert torch.equal(load_offline_data("minari:tdp/pointmaze/umaze-dense-v0").transitions["observation"], before)
    # the next generation clears what the killed one left and replaces the dataset
    generate_pointmaze("umaze", total_steps=600, episode_steps=300, ref_episodes=1, progress=False, overwrite=True, seed=5)
    assert load_offline_data("minari:tdp/pointmaze/umaze-dense-v0").transitions.numel() == 600
    assert not list(minari_root.glob(".staging-*"))


def test_dwell_data_stays_on_each_goal_at_most_max_dwell_steps():
    import numpy as np

    env = make_pointmaze("umaze", continuing=True, reset_target=False, max_episode_steps=600)
    controller = WaypointController.for_env(env, action_noise=0.1)
    buffers, goals = collect_episode(env, controller, 600, seed=3, rng=np.random.default_rng(0), max_dwell=20)
    obs = buffers["observations"]
    goal, xy = obs["desired_goal"], obs["achieved_goal"]
    changes = np.flatnonzero(np.any(goal[1:] != goal[:-1], axis=1)) + 1
    assert goals >= 3 and len(changes) >= goals - 1
    near = np.linalg.norm(xy - goal, axis=1) <= GOAL_RADIUS
    start = 0
    for change in changes:
        arrival = start + int(np.argmax(near[start:change]))
        assert near[arrival], "a goal was redrawn before the agent reached it"
        assert change - arrival <= 20 + 1  # stayed 0..max_dwell steps, then the next goal
        start = change


def test_a_damaged_dataset_is_refused_with_its_path(small_umaze, minari_root):
    from minari.storage import get_dataset_path

    dataset_id = "tdp/pointmaze/umaze-dense-v0"
    folder = get_dataset_path(dataset_id)
    metadata = folder / "data" / "metadata.json"
    intact = metadata.read_bytes()
    metadata.write_bytes(intact[: len(intact) // 2])  # cut-off metadata
    with pytest.raises(ValueError, match=f"at {folder} is damaged or incomplete"):
        load_offline_data(f"minari:{dataset_id}")
    metadata.write_bytes(intact)
    (h5,) = (folder / "data").glob("*.hdf5")
    h5.write_bytes(h5.read_bytes()[:1000])  # cut off, as by a full disk or a killed copy
    with pytest.raises(ValueError, match=f"at {folder} is damaged or incomplete"):
        load_offline_data(f"minari:{dataset_id}")
    import shutil

    shutil.rmtree(folder / "data")  # the folder without its data: named, not regenerated over
    with pytest.raises(ValueError, match="holds no data/ folder"):
        load_or_generate(f"minari:{dataset_id}", {"dataset": f"minari:{dataset_id}", "generate": ["pointmaze-umaze"]})
