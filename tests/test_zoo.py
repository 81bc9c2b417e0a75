"""The committed model zoo agrees with its manifest, and every model loads as a planner."""
import pytest

from torchrl_tdp.checkpoint import load_checkpoint
from torchrl_tdp.zoo import ZOO, check_zoo, read_manifest


def test_the_committed_zoo_matches_its_manifest():
    assert check_zoo(ZOO) == []


@pytest.mark.parametrize("name", sorted(read_manifest(ZOO)["models"]))
def test_each_zoo_model_is_the_one_its_manifest_describes(name):
    entry = read_manifest(ZOO)["models"][name]
    bundle = load_checkpoint(ZOO / entry["file"])
    assert bundle["step"] == entry["steps"] and bundle["dataset_id"] == entry["dataset_id"]
    assert bundle["dataset_fingerprint"] == entry["dataset_fingerprint"]
    assert bundle["config"]["seed"] == entry["seed"] and bundle["config"]["task"]["name"] == entry["task"]
    assert "optimizer" not in bundle and entry["scores"]


def test_tdp_evaluate_reads_planner_overrides_and_refuses_others():
    from torchrl_tdp.cli import planner_overrides

    parsed = planner_overrides(["planners.tdp.threshold=3.5", "planners.tdp.replan=interval",
                                "planners.tdp.top_m=1", "planners.tdp.threshold=inf"], "tdp")
    assert parsed == {"threshold": float("inf"), "replan": "interval", "top_m": 1}
    with pytest.raises(ValueError, match="planners.tdp"):
        planner_overrides(["planners.diffuser.stride=2"], "tdp")
