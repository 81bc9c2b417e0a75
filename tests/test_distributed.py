"""Data-parallel training on torch.distributed (gloo on CPUs), as torchrun runs it."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDict

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "sota-implementations" / "tdp"))

import evaluate as evaluate_recipe  # noqa: E402
import train as train_recipe  # noqa: E402
from utils import LossSum  # noqa: E402

from torchrl_tdp.checkpoint import load_checkpoint  # noqa: E402
from torchrl_tdp.modules import InverseDynamics  # noqa: E402
from torchrl_tdp.objectives import InverseDynamicsLoss  # noqa: E402

OBS, ACT, H, B = 3, 2, 6, 8


def _batch() -> TensorDict:
    g = torch.Generator().manual_seed(0)
    return TensorDict({"observation": torch.randn(B, H, OBS, generator=g), "action": torch.randn(B, H, ACT, generator=g)},
                      [B, H])


def _loss_sum() -> LossSum:
    torch.manual_seed(0)
    return LossSum(torch.nn.ModuleDict({"inv": InverseDynamicsLoss(InverseDynamics(OBS, ACT, hidden_dim=16), OBS, ACT)}))


GRADIENT_SCRIPT = """
import sys
from datetime import timedelta

import torch
import torch.distributed as dist

sys.path.insert(0, {tests!r})
from test_distributed import B, InverseDynamics, InverseDynamicsLoss, LossSum, _batch, _loss_sum, ACT, OBS

def main():
    rank, world = dist.get_rank(), dist.get_world_size()
    torch.manual_seed(100 + rank)  # the ranks' own weights differ: DDP must broadcast rank 0's
    module = LossSum(torch.nn.ModuleDict({{"inv": InverseDynamicsLoss(InverseDynamics(OBS, ACT, hidden_dim=16), OBS, ACT)}}))
    if rank == 0:
        module.load_state_dict(_loss_sum().state_dict())
    ddp = torch.nn.parallel.DistributedDataParallel(module, broadcast_buffers=False)
    total, _ = ddp(_batch()[rank * B // world : (rank + 1) * B // world])
    total.backward()
    if rank == 0:
        torch.save({{k: p.grad for k, p in module.named_parameters()}}, sys.argv[1])
    dist.barrier()


dist.init_process_group("gloo", timeout=timedelta(seconds=120))
main()  # DDP's reducer holds the process group: it must be freed before the group is destroyed, not at exit
dist.destroy_process_group()
"""


def test_two_process_gradient_equals_the_full_batch_gradient(tmp_path):
    script = tmp_path / "gradient.py"
    script.write_text(GRADIENT_SCRIPT.format(tests=str(Path(__file__).parent)))
    out = tmp_path / "grads.pt"
    run = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
                          str(script), str(out)], env={**os.environ, "OMP_NUM_THREADS": "1"},
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]
    averaged = torch.load(out)
    single = _loss_sum()
    total, _ = single(_batch())
    total.backward()
    for name, param in single.named_parameters():
        torch.testing.assert_close(averaged[name], param.grad, rtol=1e-5, atol=1e-6)


TINY = ["logger.backend=none", "device=cpu", "train.threads=1", "profile.horizon=8", "profile.num_steps=8"]


def _recipe(script: str, run_dir: Path, minari: Path, nproc: int, *overrides: str) -> subprocess.CompletedProcess:
    """``torchrun --nproc_per_node nproc`` of a recipe on the tiny profile, in its own process."""
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={nproc}",
           str(ROOT / "sota-implementations" / "tdp" / script), f"run_dir={run_dir}", *TINY, *overrides]
    env = {**os.environ, "MINARI_DATASETS_PATH": str(minari), "OMP_NUM_THREADS": "1"}
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)


TINY_TRAIN = ["profile.dim=8", "profile.dim_mults=[1,2]", "profile.value_hidden=16", "train.batch_size=4",
              "train.checkpoint_every=2", "train.log_every=1"]
TINY_EVALUATE = ["profile.num_candidates=2", "profile.top_m=1", "evaluate.episodes=3", "evaluate.num_envs=1",
                 "evaluate.max_steps=6", "evaluate.planners=[tdp,diffuser]", "evaluate.plot_steps=[0]"]


def _config(run_dir: Path, *overrides: str):
    """The recipe's config for one process (no torchrun), as ``_recipe`` would give it."""
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        return compose("config", overrides=[f"run_dir={run_dir}", *TINY, *overrides])


def _torchrun(run_dir: Path, minari: Path, nproc: int, *overrides: str) -> subprocess.CompletedProcess:
    return _recipe("train.py", run_dir, minari, nproc, *TINY_TRAIN, *overrides)


def test_torchrun_training_checkpoints_resumes_and_refuses_another_world_size(tmp_path, maze_data):
    run = tmp_path / "run"
    first = _torchrun(run, maze_data, 2, "train.steps=2")
    assert first.returncode == 0, first.stderr[-3000:]
    bundle = load_checkpoint(run / "checkpoint.pt")
    assert bundle["step"] == 2 and bundle["world_size"] == 2 and len(bundle["rng_states"]) == 2
    # the ranks sampled different segments, so their RNG streams differ
    assert not torch.equal(bundle["rng_states"][0], bundle["rng_states"][1])
    resumed = _torchrun(run, maze_data, 2, "train.steps=4")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert load_checkpoint(run / "checkpoint.pt")["step"] == 4
    with pytest.raises(ValueError, match="trained by 2 processes, this run has 1"):
        train_recipe.train(_config(run, *TINY_TRAIN, "train.steps=6"))


def test_two_process_evaluation_equals_the_single_process_one(tmp_path, maze_data):
    run = tmp_path / "run"
    train_recipe.train(_config(run, *TINY_TRAIN, "train.steps=2"))
    evaluate_recipe.evaluate(_config(run, *TINY_EVALUATE, f"evaluate.out_dir={tmp_path / 'single'}"))
    sharded = _recipe("evaluate.py", run, maze_data, 2, *TINY_EVALUATE, f"evaluate.out_dir={tmp_path / 'sharded'}")
    assert sharded.returncode == 0, sharded.stderr[-3000:]
    one, two = (json.loads((tmp_path / d / "results.json").read_text()) for d in ("single", "sharded"))
    assert one.keys() == two.keys() and one["results"].keys() == two["results"].keys() == {"tdp", "diffuser"}
    for name in one["results"]:
        a, b = one["results"][name], two["results"][name]
        assert a.keys() == b.keys()
        assert len(a["returns"]) == 3 and a["returns"] == b["returns"]  # 3 rounds: rank 0 ran two, rank 1 one
        assert a["denoise_steps_per_decision"] == b["denoise_steps_per_decision"]
    assert (tmp_path / "sharded" / "table.md").exists()
