"""The committed model zoo agrees with its manifest, and every model loads as a planner."""
import json
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Unbounded
from torchrl.envs import ExplorationType, set_exploration_type

from torchrl_tdp.checkpoint import load_checkpoint
from torchrl_tdp.loading import load_planner
from torchrl_tdp.zoo import check_zoo, default_zoo, read_manifest

RECORDED = Path(__file__).with_name("zoo_decisions.json")  # python tests/test_zoo.py rewrites it


def zoo_decision(name: str) -> list[float]:
    """Zoo model ``name``'s first action (a fresh plan, deterministic noise, not clipped: no env is
    built) on the centre of its data (the observation normalizer's image of 0: the data's mean for
    the Gaussian normalizer, its per-dimension median for the CDF one). One
    candidate: with more, a near tie of their values could flip the choice with the last bits of
    the arithmetic (thread count, CPU model)."""
    entry = read_manifest()["models"][name]
    kind = {"cpu_dd": ("dd", {}), "cpu_dd_ref": ("dd", {})}.get(entry["profile"], ("tdp", {"num_candidates": 1, "top_m": 1}))
    unclipped = Unbounded(shape=(load_checkpoint(default_zoo() / entry["file"])["action_dim"],))
    planner = load_planner(default_zoo() / entry["file"], kind[0], action_spec=unclipped, **kind[1])
    obs = planner.obs_normalizer.unnormalize(torch.zeros(1, planner.obs_dim))
    td = TensorDict({"observation": obs, "is_init": torch.ones(1, 1, dtype=torch.bool)}, [1])
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        return planner(td)["action"][0].tolist()


def test_the_committed_zoo_matches_its_manifest():
    assert check_zoo() == []


@pytest.mark.parametrize("name", sorted(read_manifest()["models"]))
def test_each_zoo_model_is_the_one_its_manifest_describes(name):
    entry = read_manifest()["models"][name]
    bundle = load_checkpoint(default_zoo() / entry["file"])
    assert bundle["step"] == entry["steps"] and bundle["dataset_id"] == entry["dataset_id"]
    assert bundle["dataset_fingerprint"] == entry["dataset_fingerprint"]
    assert bundle["config"]["seed"] == entry["seed"] and bundle["config"]["task"]["name"] == entry["task"]
    assert "optimizer" not in bundle and entry["scores"]


def test_tdp_evaluate_reads_planner_overrides_and_refuses_others():
    from torchrl_tdp.zoo import planner_overrides

    parsed = planner_overrides(["planners.tdp.threshold=3.5", "planners.tdp.replan=interval",
                                "planners.tdp.top_m=1", "planners.tdp.threshold=inf"], "tdp")
    assert parsed == {"threshold": float("inf"), "replan": "interval", "top_m": 1}
    with pytest.raises(ValueError, match="planners.tdp"):
        planner_overrides(["planners.diffuser.stride=2"], "tdp")


def test_plan_fidelity_compares_the_plans_next_state_with_the_state_reached(hopper_data):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from plan_fidelity import dataset_states, distance_to_data, fidelity

    entry = read_manifest()["models"]["hopper_medium-cpu_dd-s0"]
    checkpoint = str(default_zoo() / entry["file"])
    reference, held_out = dataset_states(checkpoint)
    assert reference.shape[-1] == held_out.shape[-1] == 11 and held_out.shape[0] >= 2 * reference.shape[0]  # 1 in 4
    assert distance_to_data(reference[:5], reference).max() == 0 and distance_to_data(held_out[:5], reference).min() > 0
    row = fidelity(checkpoint, "dd", interval=2, episodes=1, seed=0, max_steps=4, reference=reference)
    assert row["steps"] == sum(row["episode_lengths"]) <= 4
    assert row["first_state_rms_all"] < 1e-5  # the plan acted on, not the one carried into the step
    assert row["fresh"]["steps"] == 2 and row["carried"]["steps"] == row["steps"] - 2  # replans at steps 0 and 2
    assert row["plan_rms_all"] < row["no_change_rms_all"]  # a trained model predicts a step better than no change
    assert len(row["plan_rms"]) == len(row["no_change_rms"]) == 11  # Hopper's observation
    assert 0 < row["plan_rms_all"] < float("inf") and 0 < row["no_change_rms_all"] < float("inf")
    # the action taken, I(s, s_plan), against I(s, s_reached): zero only if the plan reached its next state
    assert all(0 < row[group]["action_gap_rms"] < float("inf") for group in ("fresh", "carried"))
    # the planned step from the observed state: the two groups' squared steps add up to the plan's whole error budget
    fresh, carried = row["fresh"], row["carried"]
    planned = (fresh["planned_step_rms_all"] ** 2 * fresh["steps"] + carried["planned_step_rms_all"] ** 2 * carried["steps"])
    assert 0 < planned / row["steps"] <= (row["plan_rms_all"] + row["no_change_rms_all"]) ** 2  # triangle inequality
    assert 0 <= fresh["distance_to_data"] < 1  # an episode's first states lie near the data's


def test_a_loaded_planner_clips_to_its_env_and_refuses_non_finite_actions():
    import torch
    from tensordict import TensorDict

    from torchrl_tdp import load_planner
    from torchrl_tdp.zoo import zoo_checkpoint

    planner = load_planner(zoo_checkpoint("hopper_medium-cpu-s0"), "tdp")  # no action_spec: the env's bounds
    assert planner.action_low.tolist() == [-1.0] * 3 and planner.action_high.tolist() == [1.0] * 3
    td = TensorDict({"observation": torch.randn(4, 11) * 5, "is_init": torch.ones(4, 1, dtype=torch.bool),
                     "previous_reward": torch.zeros(4, 1)}, [4])
    assert float(planner(td)["action"].abs().max()) <= 1.0
    td["observation"] = torch.full((4, 11), 1e30)
    with pytest.raises(ValueError, match="non-finite actions"):
        planner(td)


@pytest.mark.parametrize("name", sorted(read_manifest()["models"]))
def test_each_zoo_model_decides_as_recorded(name):
    """The checkpoint migration and the planners leave every zoo model's decision as it was."""
    torch.testing.assert_close(torch.tensor(zoo_decision(name)), torch.tensor(json.loads(RECORDED.read_text())[name]),
                               atol=1e-3, rtol=0)


def test_the_zoo_folder_comes_from_the_environment_and_a_missing_one_says_so(tmp_path, monkeypatch):
    from torchrl_tdp.zoo import ZOO_ENV, zoo_checkpoint, zoo_planner

    monkeypatch.setenv(ZOO_ENV, str(tmp_path))
    assert default_zoo() == tmp_path
    for call in (lambda: zoo_checkpoint("hopper_medium-cpu-s0"), lambda: zoo_planner("hopper_medium-cpu-s0")):
        with pytest.raises(FileNotFoundError, match=f"no zoo at {tmp_path}.*set {ZOO_ENV}"):
            call()


if __name__ == "__main__":
    RECORDED.write_text(json.dumps({name: zoo_decision(name) for name in sorted(read_manifest()["models"])},
                                   indent=1) + "\n")
