"""Tree-Warm-Start: Diffuser's warm start drawn from a Trajectory Aggregation Tree (Feng et al., 2024).

The tree aggregates the plans of past decisions (Feng et al.'s TAT): a node is one planned step
``[s_i, a_{i-1}]`` (the state and the action that leads to it) holding the weighted mean of
the plan steps merged into it and their total weight. Each new plan walks down from the root,
merging its step ``i`` into the child whose mean is within cosine distance ``merge_distance``
(weight ``tree_lambda ** (i - 1)``), and grows a new branch from the first step that matches no
child. The agent acts with the action of the root's heaviest child and the tree is pruned to
that child's subtree. The next plan is warm-started from the tree's heaviest branch (padded with
the previous plan's tail), re-noised to ``warm_start_level`` and denoised from there.

The tree of each env is carried in the tensordict as fixed-capacity arrays (``tree_sums
[C, D]``, ``tree_weights [C]``, ``tree_parent [C]``, node 0 the root), so the planner stays a
stateless module like the others; a plan whose branch would not fit in ``C`` nodes is cut there.

Taken from Feng et al.'s code (langfengQ/tree-diffusion-planner): the node content ``[s_i,
a_{i-1}]``, merging by cosine distance to the closest child with weights ``lambda ** (i - 1)``,
acting from and pruning to the heaviest root child, the warm start rolled out along the heaviest
children and padded with the previous plan. Chosen here: the tree lives in fixed-capacity
arrays (theirs is unbounded Python objects); all ``M`` candidates are merged (theirs takes a
configurable top batch); the padding is the previous *best* plan for every candidate (theirs
pads candidate ``j`` with its own previous plan); the warm start is re-noised to level
``warm_start_level`` and denoised ``warm_start_level`` steps, as this project's warm start does.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase

from torchrl_tdp.planners.diffuser import DiffuserPlanner

TREE_KEYS = ("tree_sums", "tree_weights", "tree_parent")


def tree_steps(plans: torch.Tensor, obs_dim: int, states_only: bool) -> torch.Tensor:
    """Plans ``[M, H, D]`` (``[s_i, a_i]`` per position) in tree coordinates ``[M, H - 1, D]``:
    step ``i`` (``i >= 1``) is ``[s_i, a_{i-1}]``."""
    if states_only:
        return plans[:, 1:]
    return torch.cat([plans[:, 1:, :obs_dim], plans[:, :-1, obs_dim:]], dim=-1)


class TrajectoryTree:
    """One env's aggregation tree on fixed-capacity arrays (node 0 is the root; parent -1 marks
    the root and free nodes). Operates in place on the given tensors.

    Examples:
        >>> import torch
        >>> from torchrl_tdp.planners import TrajectoryTree
        >>> tree = TrajectoryTree.empty(capacity=8, dim=2)
        >>> plans = torch.tensor([[[1.0, 0.0], [1.0, 1.0]], [[1.0, 0.001], [0.0, 1.0]]])   # 2 plans of 2 steps
        >>> tree.integrate(plans, tree_lambda=0.99, merge_distance=0.005)
        >>> tree.size, tree.children(0).tolist()             # the first steps merged, the second ones branch
        (4, [1])
        >>> tree.children(tree.heaviest_child()).tolist()
        [2, 3]
    """

    def __init__(self, sums: torch.Tensor, weights: torch.Tensor, parent: torch.Tensor):
        self.sums, self.weights, self.parent = sums, weights, parent
        self.capacity = sums.shape[0]

    @classmethod
    def empty(cls, capacity: int, dim: int) -> "TrajectoryTree":
        """A tree of ``capacity`` nodes of size ``dim`` holding a lone root."""
        tree = cls(torch.zeros(capacity, dim), torch.zeros(capacity), torch.full((capacity,), -1, dtype=torch.long))
        tree.reset()
        return tree

    def reset(self) -> None:
        """A lone root (weight 1, zero state)."""
        self.sums.zero_()
        self.weights.zero_()
        self.parent.fill_(-1)
        self.weights[0] = 1.0

    @property
    def size(self) -> int:
        """Nodes in use (the root and every node with a parent)."""
        return 1 + int((self.parent >= 0).sum())

    def means(self, nodes: torch.Tensor) -> torch.Tensor:
        """The weighted mean state of each of ``nodes [N]``, ``[N, dim]``."""
        return self.sums[nodes] / self.weights[nodes].clamp(min=1e-12).unsqueeze(-1)

    def children(self, node: int) -> torch.Tensor:
        """The indices of ``node``'s children, ``[C]``."""
        return (self.parent == node).nonzero().squeeze(-1)

    def integrate(self, steps: torch.Tensor, tree_lambda: float, merge_distance: float) -> None:
        """Merge or grow each plan of ``steps [M, L, D]`` (tree coordinates, step 1 first)."""
        for plan in steps:
            node, i = 0, 0
            while i < plan.shape[0]:
                kids = self.children(node)
                if kids.numel() == 0:
                    break
                distance = 1 - torch.nn.functional.cosine_similarity(self.means(kids), plan[i].unsqueeze(0), dim=-1)
                best = int(distance.argmin())
                if float(distance[best]) >= merge_distance:
                    break
                node = int(kids[best])
                weight = tree_lambda**i
                self.sums[node] += weight * plan[i]
                self.weights[node] += weight
                i += 1
            free = (self.parent < 0).nonzero().squeeze(-1)[1:]  # node 0 is the root, never free
            for j, slot in zip(range(i, plan.shape[0]), free.tolist()):
                weight = tree_lambda**j
                self.sums[slot] = weight * plan[j]
                self.weights[slot] = weight
                self.parent[slot] = node
                node = slot

    def heaviest_child(self, node: int = 0) -> int | None:
        """The child of ``node`` with the largest weight (``None`` for a leaf)."""
        kids = self.children(node)
        return None if kids.numel() == 0 else int(kids[self.weights[kids].argmax()])

    def heaviest_branch(self) -> torch.Tensor:
        """Means of the nodes from the root's heaviest child down to a leaf, ``[L, D]``."""
        path, node = [], self.heaviest_child(0)
        while node is not None:
            path.append(node)
            node = self.heaviest_child(node)
        return self.means(torch.tensor(path, dtype=torch.long)) if path else self.sums[:0]

    def prune(self, child: int) -> None:
        """Keep ``child``'s subtree, with ``child`` as the new root at index 0."""
        keep, frontier = [child], [child]
        while frontier:
            frontier = (torch.isin(self.parent, torch.tensor(frontier))).nonzero().squeeze(-1).tolist()
            keep += frontier
        index = torch.tensor(keep, dtype=torch.long)
        remap = torch.full((self.capacity,), -1, dtype=torch.long)
        remap[index] = torch.arange(len(keep))
        sums, weights, parent = self.sums[index].clone(), self.weights[index].clone(), self.parent[index].clone()
        self.sums.zero_()
        self.weights.zero_()
        self.parent.fill_(-1)
        n = len(keep)
        self.sums[:n], self.weights[:n] = sums, weights
        self.parent[1:n] = remap[parent[1:]]


class TreeWarmStartPlanner(DiffuserPlanner):
    """Diffuser with Tree-Warm-Start (TWS): warm start from the trajectory aggregation tree of
    the past plans, actions from the tree's heaviest root child.

    Every decision after an episode's first samples ``M`` plans from the warm start (``w =
    warm_start_level`` calls), merges them into the tree, acts with the mean action of the
    root's heaviest child and prunes the tree to it. The first decision of an episode plans
    from scratch (``K`` calls). ``tree_lambda`` (0.99) and ``merge_distance`` (0.005, their
    ``1 - alpha``) are Feng et al.'s locomotion settings; ``tree_capacity`` defaults to
    ``M * H`` nodes per env.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_tdp.data import Normalizer
        >>> from torchrl_tdp.diffusion import DiffusionSchedule
        >>> from torchrl_tdp.modules import TemporalUnet, ValueNetwork
        >>> obs_dim, act_dim, H = 3, 2, 8
        >>> unit = lambda d: Normalizer(torch.zeros(d), torch.ones(d))
        >>> planner = TreeWarmStartPlanner(
        ...     TemporalUnet(obs_dim + act_dim, H, dim=8, dim_mults=(1, 2)),
        ...     ValueNetwork(obs_dim + act_dim, H, dim=8, dim_mults=(1, 2)),
        ...     DiffusionSchedule(H), unit(obs_dim), unit(act_dim), horizon=H, num_candidates=4, warm_start_level=2)
        >>> td = TensorDict({"observation": torch.randn(2, obs_dim), "is_init": torch.ones(2, 1, dtype=torch.bool)}, [2])
        >>> out = planner(td)                                 # an episode's first decision: K calls
        >>> step = out["next"].clone().update({"observation": torch.randn(2, obs_dim), "is_init": torch.zeros(2, 1, dtype=torch.bool)})
        >>> planner(step)["planner", "denoise_steps"].view(-1).tolist()   # then warm starts from the tree
        [2, 2]
    """

    def __init__(self, *args, warm_start_level: int = 5, tree_lambda: float = 0.99, merge_distance: float = 0.005,
                 tree_capacity: int | None = None, **kwargs):
        if not 0 < tree_lambda <= 1:
            raise ValueError(f"tree_lambda must be in (0, 1], got {tree_lambda}")
        if not 0 < merge_distance <= 2:
            raise ValueError(f"merge_distance (a cosine distance) must be in (0, 2], got {merge_distance}")
        self.tree_lambda, self.merge_distance, self._tree_capacity = tree_lambda, merge_distance, tree_capacity
        super().__init__(*args, warm_start_level=warm_start_level, **kwargs)
        if self.replan_interval != 1:
            raise ValueError("Tree-Warm-Start plans at every step: replan_interval must be 1")
        if self.horizon < 2:
            raise ValueError(f"Tree-Warm-Start needs plans of at least 2 steps, got horizon {self.horizon}")
        if self.tree_capacity < self.horizon:
            raise ValueError(f"tree_capacity must hold at least one plan ({self.horizon} nodes), got {self.tree_capacity}")

    @property
    def tree_capacity(self) -> int:
        """Nodes per env's tree: ``tree_capacity``, else ``num_candidates * horizon``."""
        return self._tree_capacity or self.num_candidates * self.horizon

    @property
    def _state_shapes(self) -> dict[str, tuple[int, ...]]:
        c, d = self.tree_capacity, self.transition_dim
        return {**super()._state_shapes, "tree_sums": (c, d), "tree_weights": (c,), "tree_parent": (c,)}

    @property
    def _state_dtypes(self) -> dict[str, torch.dtype]:
        return {**super()._state_dtypes, "tree_parent": torch.int64}

    def _warm_start(self, tree: TrajectoryTree, previous: torch.Tensor) -> torch.Tensor:
        """``x0 [H, D]``: the tree's heaviest branch (back in plan coordinates), then the previous
        plan (shifted by one) for the positions the branch does not reach."""
        x0 = previous.clone()
        branch = tree.heaviest_branch()[: self.horizon - 1]
        length = branch.shape[0]
        if length:
            if self.states_only:
                x0[1 : length + 1] = branch
            else:
                x0[1 : length + 1, : self.obs_dim] = branch[:, : self.obs_dim]
                x0[:length, self.obs_dim :] = branch[:, self.obs_dim :]
        return x0

    def _plan(self, obs, is_init, state, tensordict: TensorDictBase):
        n = obs.shape[0]
        prev = self._shift(state["plans"][:, 0])
        # copies: the trees are edited in place, the input state must stay as it was
        trees = [TrajectoryTree(*(state[k][e].detach().cpu().clone() for k in TREE_KEYS)) for e in range(n)]
        plan, value = prev.clone(), state["last_value"].reshape(n).clone()
        calls = torch.zeros(n, dtype=torch.long, device=obs.device)
        candidates = torch.empty(n, self.num_candidates, self.horizon, self.transition_dim, device=obs.device)
        init = is_init.nonzero().squeeze(-1)
        warm = (~is_init).nonzero().squeeze(-1)
        for e in init.tolist():
            trees[e].reset()
        for idx, starts in ((init, None), (warm, "tree")):
            if not idx.numel():
                continue
            if starts is not None:
                starts = torch.stack([self._warm_start(trees[e], prev[e].cpu()) for e in idx.tolist()]).to(obs.device)
            plans, values, steps = self._sample_candidates(obs[idx], starts, self.num_candidates)
            candidates[idx], plan[idx], value[idx] = plans, plans[:, 0], values[:, 0]
            calls[idx] += steps
        steps = tree_steps(candidates.reshape(-1, self.horizon, self.transition_dim), self.obs_dim, self.states_only)
        steps = steps.reshape(n, self.num_candidates, self.horizon - 1, -1).cpu()
        next_steps = []
        for e, tree in enumerate(trees):
            tree.integrate(steps[e], self.tree_lambda, self.merge_distance)
            child = tree.heaviest_child(0)
            next_steps.append(tree.means(torch.tensor([child]))[0])
            tree.prune(child)
        next_steps = torch.stack(next_steps).to(obs.device)  # [s_1, a_0] of the heaviest child
        if self.states_only:  # the tree's next state, reached by inverse dynamics
            action = self._act(torch.stack([obs, next_steps], dim=1))
        else:
            action = next_steps[:, self.obs_dim :]
        new_state = {
            "plans": plan.unsqueeze(1),
            "plan_values": value.unsqueeze(-1),
            "last_value": value.unsqueeze(-1),
            "steps_since_replan": torch.zeros(n, 1, dtype=torch.long, device=obs.device),
            "tree_sums": torch.stack([t.sums for t in trees]).to(obs.device),
            "tree_weights": torch.stack([t.weights for t in trees]).to(obs.device),
            "tree_parent": torch.stack([t.parent for t in trees]).to(obs.device),
        }
        diagnostics = {"replanned": torch.ones(n, dtype=torch.bool, device=obs.device), "denoise_steps": calls,
                       "value": value}
        return action, new_state, diagnostics
