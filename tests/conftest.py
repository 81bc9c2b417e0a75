import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # before torch: also the default of every subprocess a test starts

import pytest  # noqa: E402
import torch  # noqa: E402

from torchrl_tdp.data.generate import generate_pointmaze  # noqa: E402

# One intra-op thread per test process: the models are tiny, and the suite runs one process per
# core (pytest -n auto), so more threads only contend (a 60-step Hopper rollout: 43 s at two threads
# beside two busy processes, 6 s at one).
torch.set_num_threads(1)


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
