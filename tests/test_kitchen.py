"""The kitchen path (task=kitchen_mixed / kitchen_partial) end to end on data in Minari's D4RL
kitchen format: the loader, training, FrankaKitchen-v1 evaluation and D4RL's task-completion score."""
import sys
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir

from torchrl_tdp.data import load_offline_data
from torchrl_tdp.data.kitchen import KITCHEN_TASKS, generate_kitchen

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "sota-implementations" / "tdp"))

import evaluate as evaluate_recipe  # noqa: E402
import train as train_recipe  # noqa: E402

from test_recipes import TINY  # noqa: E402


@pytest.fixture(scope="module")
def kitchen_data(tmp_path_factory):
    root = tmp_path_factory.mktemp("minari")
    mp = pytest.MonkeyPatch()
    mp.setenv("MINARI_DATASETS_PATH", str(root))
    generate_kitchen("partial", episodes=3, episode_steps=25, seed=0)
    yield root
    mp.undo()


def test_the_dataset_has_the_format_of_minaris_d4rl_kitchen(kitchen_data):
    import minari

    dataset = minari.load_dataset("tdp/kitchen/partial-random-v0")
    episode = next(dataset.iterate_episodes())
    obs = episode.observations
    assert set(obs) == {"observation", "achieved_goal", "desired_goal"}
    assert obs["observation"].shape == (len(episode.actions) + 1, 59) and episode.actions.shape[1] == 9
    assert set(obs["desired_goal"]) == set(KITCHEN_TASKS["partial"]) == set(obs["achieved_goal"])
    spec = dataset.storage.metadata["env_spec"]
    assert '"FrankaKitchen-v1"' in spec and all(task in spec for task in KITCHEN_TASKS["partial"])
    data = load_offline_data("minari:tdp/kitchen/partial-random-v0")
    # the per-task goal dictionaries (fixed for a dataset) are left out of the planner's observation
    assert (data.obs_dim, data.action_dim, data.observation_keys) == (59, 9, ("observation",))
    assert (data.ref_min_score, data.ref_max_score) == (0.0, 4.0)
    assert data.transitions.numel() == 75


def test_a_planner_trains_and_is_scored_by_tasks_completed_on_franka_kitchen(kitchen_data, tmp_path):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        cfg = compose("config", overrides=[*TINY, f"run_dir={tmp_path}", "task=kitchen_partial",
                                           "dataset.spec=minari:tdp/kitchen/partial-random-v0", "train.steps=3",
                                           "evaluate.planners=[tdp]", "evaluate.episodes=1", "evaluate.num_envs=1",
                                           "evaluate.max_steps=6"])
    train_recipe.train(cfg)
    result = evaluate_recipe.evaluate(cfg)["tdp"]
    assert result["ref_scores"] == [0.0, 4.0] and result["episode_length_mean"] <= 6
    # D4RL's kitchen score: 25 points per task completed (the env's reward counts completions)
    assert result["score_mean"] == pytest.approx(25.0 * result["return_mean"])
    assert np.isclose(result["return_mean"], round(result["return_mean"]))
