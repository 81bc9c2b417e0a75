import pytest
import torch

from torchrl_tdp.data.generate import generate_pointmaze


@pytest.fixture(scope="module")
def maze_data(tmp_path_factory):
    """A tiny PointMaze UMaze dataset (1000 steps), with MINARI_DATASETS_PATH pointing at it for the module."""
    root = tmp_path_factory.mktemp("minari")
    mp = pytest.MonkeyPatch()
    mp.setenv("MINARI_DATASETS_PATH", str(root))
    generate_pointmaze("umaze", total_steps=1000, episode_steps=250, ref_episodes=1, progress=False)
    yield root
    mp.undo()


@pytest.fixture(autouse=True)
def _seeded():
    """Every test starts from the same torch RNG state, whatever ran before it."""
    torch.manual_seed(0)


@pytest.fixture(scope="module")
def hopper_data(tmp_path_factory):
    """A tiny Hopper medium dataset (400 steps from the committed behaviour policy), with
    MINARI_DATASETS_PATH pointing at it for the module (also for subprocesses)."""
    from torchrl_tdp.data.locomotion import generate_locomotion

    root = tmp_path_factory.mktemp("minari")
    mp = pytest.MonkeyPatch()
    mp.setenv("MINARI_DATASETS_PATH", str(root))
    generate_locomotion("hopper", "medium", 400, seed=0, progress=False)
    yield root
    mp.undo()
