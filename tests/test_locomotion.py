import json

import pytest
import torch

from torchrl_tdp.data import load_offline_data
from torchrl_tdp.data.behavior import evaluate_behavior, load_behavior_policy, make_actor, make_behavior_env
from torchrl_tdp.data.locomotion import generate_locomotion


@pytest.fixture()
def untrained_policies(tmp_path):
    """A behaviour-policy folder with one (untrained) snapshot in the medium and expert roles."""
    env = make_behavior_env("Hopper-v5")
    actor = make_actor(env)
    folder = tmp_path / "policies" / "hopper"
    folder.mkdir(parents=True)
    norm = env.transform[1]
    torch.save({"env_id": "Hopper-v5", "frames": 0, "obs_loc": norm.loc, "obs_scale": norm.scale,
                "actor": actor.state_dict()}, folder / "snap.pt")
    roles = {"medium": {"file": "snap.pt"}, "expert": {"file": "snap.pt"}, "replay": {"files": ["snap.pt", "snap.pt"]}}
    (folder / "manifest.json").write_text(json.dumps(roles))
    return tmp_path / "policies"


def test_regenerating_with_the_same_seed_is_identical(untrained_policies, tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    cards = [generate_locomotion("hopper", "medium-replay", 300, seed=3, dataset_id=f"tdp/hopper/t{i}-v0",
                                 progress=False, policies_dir=untrained_policies) for i in range(2)]
    a, b = (load_offline_data(f"minari:tdp/hopper/t{i}-v0").transitions for i in range(2))
    assert cards[0]["steps"] == cards[1]["steps"] == 300 == a.numel()
    assert torch.equal(a["observation"], b["observation"]) and torch.equal(a["action"], b["action"])
    assert cards[0]["ref_min_score"] == -20.272305 and "v5" in cards[0]["note"]
    # a policy that falls terminates episodes early: terminations survive the round trip
    assert bool(a["next", "terminated"].any())
    assert bool((a["action"].abs() <= 1).all())


def test_snapshot_round_trip_and_evaluation(untrained_policies):
    env, actor, snapshot = load_behavior_policy(untrained_policies / "hopper" / "snap.pt")
    mean, std = evaluate_behavior(env, actor, episodes=2)
    assert snapshot["env_id"] == "Hopper-v5" and mean == mean and std >= 0
