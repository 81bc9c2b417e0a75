"""Tree-Warm-Start: the trajectory aggregation tree and the planner built on it."""
import pytest
import torch
from tensordict import TensorDict

from test_planners import ACT, HOPPER_ACTIONS, K, M, OBS, H, _models, hopper
from torchrl_tdp.planners import TrajectoryTree, TreeWarmStartPlanner
from torchrl_tdp.planners.tree import TREE_KEYS, tree_steps


def test_identical_plans_merge_into_one_weighted_chain():
    tree = TrajectoryTree.empty(capacity=20, dim=2)
    plan = torch.tensor([[1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    tree.integrate(plan.expand(3, -1, -1), tree_lambda=0.5, merge_distance=0.005)
    assert tree.size == 4  # the root and one chain of three
    chain = tree.heaviest_branch()
    torch.testing.assert_close(chain, plan)
    node, weights = 0, []
    while (node := tree.heaviest_child(node)) is not None:
        weights.append(float(tree.weights[node]))
    assert weights == pytest.approx([3 * 1.0, 3 * 0.5, 3 * 0.25])  # three plans, lambda ** (i - 1)


def test_diverging_plans_branch_and_the_heaviest_child_wins():
    tree = TrajectoryTree.empty(capacity=20, dim=2)
    common, left, right = torch.tensor([1.0, 0.0]), torch.tensor([0.0, 1.0]), torch.tensor([0.0, -1.0])
    tree.integrate(torch.stack([torch.stack([common, left]), torch.stack([common, left]), torch.stack([common, right])]),
                   tree_lambda=0.99, merge_distance=0.005)
    assert tree.size == 4  # root -> common -> {left, right}
    first = tree.heaviest_child(0)
    torch.testing.assert_close(tree.means(torch.tensor([first]))[0], common)
    second = tree.heaviest_child(first)
    torch.testing.assert_close(tree.means(torch.tensor([second]))[0], left)
    # pruning to the first step keeps its subtree, renumbered from 0
    tree.prune(first)
    assert tree.size == 3 and int(tree.parent[0]) == -1
    kids = tree.children(0)
    assert kids.numel() == 2 and torch.equal(tree.parent[kids], torch.zeros(2, dtype=torch.long))
    torch.testing.assert_close(tree.heaviest_branch(), left.unsqueeze(0))


def test_a_full_tree_cuts_new_branches():
    tree = TrajectoryTree.empty(capacity=4, dim=2)
    plans = torch.tensor([[[1.0, 0.0], [1.0, 1.0], [0.0, 1.0]], [[-1.0, 0.0], [-1.0, -1.0], [0.0, -1.0]]])
    tree.integrate(plans, tree_lambda=0.99, merge_distance=0.005)
    assert tree.size == 4 and tree.children(0).numel() == 1  # the second plan found no free node


def test_tree_steps_pair_each_state_with_the_action_that_leads_to_it():
    plans = torch.arange(2 * 3 * 3, dtype=torch.float32).reshape(2, 3, 3)  # obs_dim 2, act 1
    steps = tree_steps(plans, obs_dim=2, states_only=False)
    assert steps.shape == (2, 2, 3)
    torch.testing.assert_close(steps[0, 0], torch.tensor([3.0, 4.0, 2.0]))  # s_1 and a_0


def make_tws(**kw):
    denoiser, value, sched, on, an = _models()
    kw.setdefault("action_spec", HOPPER_ACTIONS)
    return TreeWarmStartPlanner(denoiser, value, sched, on, an, horizon=H, num_candidates=M, **kw)


def test_tws_plans_from_scratch_then_warm_starts_from_the_tree():
    planner = make_tws(warm_start_level=3)
    td, counts = None, []
    for t in range(4):
        nxt = TensorDict({"observation": torch.randn(2, OBS), "is_init": torch.full((2, 1), t == 0)}, [2])
        if td is not None:
            nxt.update(td["next"].select("planner").clone())
        before = {k: nxt["planner", k].clone() for k in TREE_KEYS} if t else {}
        planner.denoiser.calls.clear()
        td = planner(nxt)
        for k, value in before.items():  # the carried trees are read, never edited in place
            assert torch.equal(td["planner", k], value)
        counts.append((td["planner", "denoise_steps"].reshape(-1).tolist(), len(planner.denoiser.calls)))
        assert td["action"].shape == (2, ACT) and bool(td["action"].abs().le(1).all())
        assert td["next", "planner", "tree_parent"].dtype == torch.int64
    assert counts == [([K, K], K), ([3, 3], 3), ([3, 3], 3), ([3, 3], 3)]  # one call per step for both envs
    # an episode start resets the tree to a lone root
    nxt = TensorDict({"observation": torch.randn(2, OBS), "is_init": torch.tensor([[True], [False]])}, [2])
    nxt.update(td["next"].select("planner"))
    out = planner(nxt)
    assert out["planner", "denoise_steps"].reshape(-1).tolist() == [K, 3]


def test_tws_runs_in_batched_envs_with_its_primer():
    planner = make_tws(warm_start_level=2)
    env = hopper(planner, n_envs=2)
    rollout = env.rollout(5, planner, break_when_any_done=False)
    assert rollout["planner", "denoise_steps"][:, 1:].eq(2).all()
    assert rollout["next", "planner", "tree_weights"].shape == (2, 5, M * H)


def test_bad_tws_settings_are_refused():
    with pytest.raises(ValueError, match="tree_lambda"):
        make_tws(tree_lambda=0.0)
    with pytest.raises(ValueError, match="merge_distance"):
        make_tws(merge_distance=-1)
    with pytest.raises(ValueError, match="replan_interval"):
        make_tws(replan_interval=4)
    with pytest.raises(ValueError, match="tree_capacity"):
        make_tws(tree_capacity=2)
