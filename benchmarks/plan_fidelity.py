"""How well a plan's next state predicts the state the env reaches, per replanning setting.

    python benchmarks/plan_fidelity.py --checkpoint zoo/hopper_medium-cpu_dd-s0.pt --planner dd --intervals 1 4
    python benchmarks/plan_fidelity.py --checkpoint zoo/hopper_medium-cpu_inv-s1.pt --planner tdp \
        --set planners.tdp.threshold=5.2 --max-steps 1000

An inverse-dynamics planner acts ``I(s_t, s_plan_{t+1})``; a Diffuser plan carries its own
actions. Either way, a plan whose next state is no closer to the reached state than the current
state is (the "no change" guess) does not model the dynamics one step ahead. For each interval
``n`` (Diffuser / DD: ``replan_interval=n``; TDP: ``replan=interval, interval=n``), or once with
the planner's own replanning when no ``--intervals`` are given: episodes of the checkpoint's
evaluation env (one env, seeds ``seed + i``), and over their steps the RMS error of the plan's
next state and of the current state against the reached next state, in the planner's
normalized units (per observation dimension and over all), their ratio (below 1: the plan
predicts the step better than no change), the same split into steps that acted on a fresh plan
(replanned) and on a carried one (refined or followed), and each episode's return. Prints a
markdown table and writes JSON (``--out``).

For an inverse-dynamics planner also: the RMS gap between the action it took,
``I(s_t, s_plan_{t+1})``, and the action ``I(s_t, s_{t+1})`` for the state it reached, and the
share of action components that ``I(s_t, s_plan_{t+1})`` put outside the env's bounds (clipped), per
group; and, once per checkpoint, the inverse model's own RMS error on the dataset's transitions
(``I(s_t, s_{t+1})`` against ``a_t``, normalized action units; predicting the mean action scores
1 with the Gaussian normalizer), so that a plan's miss can be weighed against the model's.
"""
from __future__ import annotations

import argparse
import functools
import json
from pathlib import Path
from typing import Any

import torch

from torchrl_tdp.checkpoint import load_checkpoint
from torchrl_tdp.data import flat_steps, load_offline_data
from torchrl_tdp.zoo import planner_overrides
from torchrl_tdp.envs.builders import close_env, env_from_spec, make_env
from torchrl_tdp.loading import load_planner, load_trained


def _rms(sum_sq: float, count: int) -> float:
    return (sum_sq / count) ** 0.5 if count else float("nan")


@functools.lru_cache(maxsize=1)
def _trained_and_data(checkpoint: str):
    """``(models, obs_norm, act_norm, steps)``: the checkpoint's networks and normalizers and its dataset's
    flat steps, loaded once for the functions below."""
    bundle, models, obs_norm, act_norm = load_trained(checkpoint)
    return models, obs_norm, act_norm, flat_steps(load_offline_data(bundle.trained_on.dataset_id))


def dataset_states(checkpoint: str, stride: int = 4) -> tuple[torch.Tensor, torch.Tensor]:
    """The checkpoint's dataset states in its normalized units: every ``stride``-th one (the reference
    ``[n, obs]`` a visited state is measured against) and the ones between (held out, ``[m, obs]``)."""
    _, obs_norm, _, steps = _trained_and_data(checkpoint)
    obs = obs_norm.normalize(steps["observation"].float())
    held_out = torch.ones(obs.shape[0], dtype=torch.bool)
    held_out[::stride] = False
    return obs[::stride], obs[held_out]


def distance_to_data(states: torch.Tensor, reference: torch.Tensor, chunk: int = 256) -> torch.Tensor:
    """Each state's distance ``[N]`` to its nearest reference state, RMS over dimensions."""
    parts = [torch.cdist(block, reference, compute_mode="donot_use_mm_for_euclid_dist").min(dim=1).values
             for block in states.split(chunk)]
    return torch.cat(parts) / states.shape[-1] ** 0.5


def inverse_error_on_data(checkpoint: str, max_transitions: int = 50_000) -> dict:
    """The inverse model's RMS error on the first ``max_transitions`` within-episode transitions of
    the checkpoint's dataset, in normalized action units, and the mean-action guess's ({} without one)."""
    models, obs_norm, act_norm, steps = _trained_and_data(checkpoint)
    if "inverse_dynamics" not in models:
        return {}
    steps = steps[: max_transitions + 1]
    same_episode = steps["episode"][1:] == steps["episode"][:-1]
    obs = obs_norm.normalize(steps["observation"].float())
    actions = act_norm.normalize(steps["action"].float())[:-1][same_episode]
    with torch.no_grad():
        predicted = models["inverse_dynamics"](obs[:-1][same_episode], obs[1:][same_episode])
    return {"transitions": int(same_episode.sum()), "inverse_rms": float((predicted - actions).pow(2).mean().sqrt()),
            "mean_action_rms": float((actions - actions.mean(0)).pow(2).mean().sqrt())}


def fidelity(checkpoint: str, planner_name: str, interval: int | None, episodes: int, seed: int, max_steps: int,
             overrides: dict[str, Any] | None = None, reference: torch.Tensor | None = None) -> dict:
    """RMS errors ``[obs_dim]`` of the plan's next state and of the current state against the
    reached next state (normalized units), over every step of ``episodes`` episodes, with the
    overall RMS split by whether the step's plan was fresh; ``interval=None`` keeps the planner's
    own replanning. The plan is the one the step's action came from (the planner's outgoing
    state): its first state is the observation, so ``first_state_rms_all`` is 0. With ``reference``
    (dataset states, :func:`dataset_states`), also each group's mean distance of the visited states
    to the data (:func:`distance_to_data`)."""
    settings = dict(overrides or {})
    if interval is not None:
        kind = load_checkpoint(checkpoint)["config"]["planners"][planner_name]["type"]
        settings.update({"replan": "interval", "interval": interval} if kind == "tdp" else {"replan_interval": interval})
    # per group of steps (acted on a fresh plan or a carried one), each per-step quantity summed over the group's steps
    sums: dict[str, dict[str, Any]] = {"fresh": {}, "carried": {}}
    first_sq, lengths, returns = 0.0, [], []
    for episode in range(episodes):
        torch.manual_seed(seed + episode)
        # built after the seed: building the networks draws from the RNG, and the recorded rollouts depend on it
        planner = load_planner(checkpoint, planner_name, **settings)
        env_id, kwargs = env_from_spec(planner.eval_env_spec)
        env = make_env(env_id, kwargs, primer_from=planner, observation_keys=planner.observation_keys)
        env.set_seed(seed + episode)
        with torch.no_grad():
            td = env.rollout(max_steps, policy=planner, break_when_any_done=True)
        norm = planner.obs_normalizer.normalize
        obs, reached = norm(td["observation"]), norm(td["next", "observation"])
        acted_on = td["next", "planner", "plans"][:, 0, :2, : planner.obs_dim]  # the plan each step's action came from
        first_sq += float(((acted_on[:, 0] - obs) ** 2).sum())
        step_plan_sq, step_still_sq = (acted_on[:, 1] - reached) ** 2, (obs - reached) ** 2
        action_gap_sq, clipped = torch.zeros(obs.shape[0]), torch.zeros(obs.shape[0])
        if planner.inverse_dynamics is not None:  # the action taken against the one for the state reached
            with torch.no_grad():
                planned_action = planner.inverse_dynamics(obs, acted_on[:, 1])
                action_gap_sq = (planned_action - planner.inverse_dynamics(obs, reached)).pow(2).sum(-1)
                raw = planner.action_normalizer.unnormalize(planned_action)
                clipped = ((raw < planner.action_low) | (raw > planner.action_high)).float().sum(-1)
        off_data = distance_to_data(obs, reference) if reference is not None else torch.zeros(obs.shape[0])
        per_step = {"plan_sq": step_plan_sq, "still_sq": step_still_sq, "steps": torch.ones(obs.shape[0]),
                    "action_gap_sq": action_gap_sq, "clipped": clipped,
                    "planned_step_sq": (acted_on[:, 1] - obs) ** 2, "off_data": off_data}
        fresh = td["planner", "replanned"].reshape(-1).bool()
        for group, mask in (("fresh", fresh), ("carried", ~fresh)):
            for name, value in per_step.items():  # per dimension for the two squared errors, a float for the others
                total = value[mask].sum(0) if name in ("plan_sq", "still_sq") else float(value[mask].sum())
                sums[group][name] = sums[group].get(name, 0.0) + total
        lengths.append(obs.shape[0])
        returns.append(float(td["next", "reward"].sum()))
        close_env(env)
    plan_sq, still_sq = (sums["fresh"][key] + sums["carried"][key] for key in ("plan_sq", "still_sq"))
    steps, dim, act_dim = sum(lengths), planner.obs_dim, planner.action_dim

    def summary(s: dict[str, Any]) -> dict[str, Any]:
        n = int(s["steps"])
        return {"steps": n, "plan_rms_all": _rms(float(s["plan_sq"].sum()), n * dim),
                "no_change_rms_all": _rms(float(s["still_sq"].sum()), n * dim),
                "action_gap_rms": _rms(float(s["action_gap_sq"]), n * act_dim),
                "clipped_share": float(s["clipped"]) / (n * act_dim) if n else float("nan"),
                "planned_step_rms_all": _rms(float(s["planned_step_sq"]), n * dim),
                **({"distance_to_data": float(s["off_data"]) / n if n else float("nan")} if reference is not None else {})}

    by_plan = {group: summary(s) for group, s in sums.items()}
    return {"interval": interval, "settings": settings, "episodes": episodes, "episode_lengths": lengths,
            "returns": returns, "steps": steps, "plan_rms": (plan_sq / steps).sqrt().tolist(),
            "no_change_rms": (still_sq / steps).sqrt().tolist(),
            "plan_rms_all": _rms(float(plan_sq.sum()), steps * dim),
            "no_change_rms_all": _rms(float(still_sq.sum()), steps * dim),
            "first_state_rms_all": _rms(first_sq, steps * dim), **by_plan}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--planner", default="dd", help="a planner the checkpoint configures (dd, diffuser, tdp, ...)")
    parser.add_argument("--intervals", nargs="*", type=int, default=[],
                        help="replanning intervals (none: the planner's own replanning)")
    parser.add_argument("--set", nargs="*", default=[], metavar="planners.P.KEY=VALUE", help="planner settings")
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-steps", type=int, default=400)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    if args.episodes < 1 or args.max_steps < 2 or any(n < 1 for n in args.intervals):
        parser.error("need --episodes >= 1, --max-steps >= 2 and intervals >= 1")
    torch.set_num_threads(args.threads)
    overrides = planner_overrides(args.set, args.planner)
    reference, held_out = dataset_states(args.checkpoint)
    sample = held_out[torch.randperm(held_out.shape[0], generator=torch.Generator().manual_seed(0))[:2000]]
    data_own = float(distance_to_data(sample, reference).mean())  # how far the data's own states lie from the reference
    rows = [fidelity(args.checkpoint, args.planner, n, args.episodes, args.seed, args.max_steps, overrides, reference)
            for n in (args.intervals or [None])]
    inverse = inverse_error_on_data(args.checkpoint)
    print(f"{args.planner} on {args.checkpoint} {overrides or ''} (normalized units; ratio < 1: the plan predicts the "
          "next state better than no change)\n\n| interval | steps | episode lengths | returns | plan RMS | no-change RMS "
          "| ratio | fresh plans: steps, ratio, planned / real step, action gap, clipped, distance to data | carried plans: "
          "steps, ratio, planned / real step, action gap, clipped, distance to data |\n|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        fresh, carried = r["fresh"], r["carried"]
        print(f"| {r['interval'] or 'own'} | {r['steps']} | {r['episode_lengths']} | {[round(x) for x in r['returns']]} "
              f"| {r['plan_rms_all']:.3f} | {r['no_change_rms_all']:.3f} | {r['plan_rms_all'] / r['no_change_rms_all']:.2f} | "
              + " | ".join(f"{g['steps']}, {g['plan_rms_all'] / g['no_change_rms_all']:.2f}, "
                           f"{g['planned_step_rms_all'] / g['no_change_rms_all']:.2f}, {g['action_gap_rms']:.3f}, "
                           f"{g['clipped_share']:.2f}, {g['distance_to_data']:.3f}" for g in (fresh, carried)) + " |")
    print(f"\nheld-out dataset states' distance to data (the scale of 'distance to data'): {data_own:.3f}")
    if inverse:
        print(f"\ninverse model on {inverse['transitions']} dataset transitions: RMS error {inverse['inverse_rms']:.3f} "
              f"(the mean action: {inverse['mean_action_rms']:.3f}), normalized action units")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"checkpoint": args.checkpoint, "planner": args.planner, "rows": rows,
                                        "inverse_on_data": inverse, "held_out_distance_to_data": data_own}, indent=1))


if __name__ == "__main__":
    main()
