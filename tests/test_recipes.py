import json
import os
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "sota-implementations" / "tdp"))

import demo as demo_recipe  # noqa: E402
import evaluate as evaluate_recipe  # noqa: E402
import train as train_recipe  # noqa: E402

from utils import (  # noqa: E402
    FolderLock,
    make_ema,
    make_eval_env,
    make_optimizer,
    make_planners,
    make_update,
    model_config,
)

from torchrl_tdp.checkpoint import load_checkpoint, save_checkpoint  # noqa: E402
from torchrl_tdp.diffusion import check_temporal_layout  # noqa: E402
from torchrl_tdp.loading import load_planner, load_trained  # noqa: E402
from torchrl_tdp.data.generate import generate_pointmaze  # noqa: E402

TINY = [
    "profile.horizon=8", "profile.num_steps=8", "profile.dim=8", "profile.dim_mults=[1,2]",
    "profile.value_hidden=16", "profile.num_candidates=4", "profile.top_m=2",
    "train.batch_size=4", "train.log_every=2", "train.checkpoint_every=3", "train.ema_start=2", "train.ema_every=1",
    "train.threads=1", "logger.backend=csv", "evaluate.max_steps=12", "evaluate.episodes=2", "evaluate.num_envs=2",
]


def config(run_dir, *overrides, name="config"):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        return compose(name, overrides=[*TINY, f"run_dir={run_dir}", *overrides])


def _weights(path):
    return load_checkpoint(path)["models"]


def test_killed_run_resumes_at_saved_step_with_same_state(maze_data, tmp_path, monkeypatch):
    straight = train_recipe.train(config(tmp_path / "straight", "train.steps=6"))
    # a run that dies at step 5 leaves the step-3 checkpoint as the latest
    calls = {"n": 0}
    original = train_recipe.make_losses

    def dying_losses(*args, **kwargs):
        losses = original(*args, **kwargs)
        forward = losses["value"].forward

        def maybe_die(td):
            calls["n"] += 1
            if calls["n"] == 5:
                raise KeyboardInterrupt("killed")
            return forward(td)

        losses["value"].forward = maybe_die
        return losses

    monkeypatch.setattr(train_recipe, "make_losses", dying_losses)
    with pytest.raises(KeyboardInterrupt):  # what SIGINT (Ctrl-C) raises
        train_recipe.train(config(tmp_path / "killed", "train.steps=6"))
    assert not FolderLock.is_held(tmp_path / "killed")  # the interrupted run let its folder go
    monkeypatch.setattr(train_recipe, "make_losses", original)
    saved = load_checkpoint(tmp_path / "killed" / "checkpoint.pt")
    assert saved["step"] == 3
    assert not list((tmp_path / "killed").glob(".checkpoint.pt.*"))
    resumed = train_recipe.train(config(tmp_path / "killed", "train.steps=6"))
    a, b = load_checkpoint(straight), load_checkpoint(resumed)
    assert b["step"] == 6
    for key in a["models"]:
        torch.testing.assert_close(a["models"][key], b["models"][key])
    assert a["optimizer"]["state"].keys() == b["optimizer"]["state"].keys()
    for k in a["optimizer"]["state"]:
        torch.testing.assert_close(a["optimizer"]["state"][k]["exp_avg"], b["optimizer"]["state"][k]["exp_avg"])


def test_a_checkpoint_written_before_a_model_key_existed_resumes_with_its_default(maze_data, tmp_path):
    from torchrl_tdp.checkpoint import Checkpoint
    from torchrl_tdp.schema import MODEL_DEFAULTS

    path = train_recipe.train(config(tmp_path / "run", "train.steps=3"))
    bundle = load_checkpoint(path)
    older = {k: v for k, v in bundle["model_config"].items() if k not in ("inverse_context", "condition_dim")}
    save_checkpoint(path, {**bundle, "model_config": older})
    assert Checkpoint.load(path).model_config == bundle["model_config"]  # the missing keys read their defaults
    assert bundle["model_config"]["inverse_context"] == MODEL_DEFAULTS["inverse_context"]
    assert load_checkpoint(train_recipe.train(config(tmp_path / "run", "train.steps=5")))["step"] == 5


def test_the_training_optimizer_takes_the_per_tensor_adamw_steps_to_the_bit(tmp_path):
    """The zoo's models were trained with PyTorch's per-tensor AdamW: retraining them reproduces them."""
    from torchrl_tdp.factory import make_models

    cfg = config(tmp_path / "run")
    fast, reference = (make_models(model_config(cfg), 4, 2) for _ in range(2))
    reference.load_state_dict(fast.state_dict())
    start = [p.detach().clone() for p in fast.parameters()]
    optimizers = [make_optimizer(cfg, fast), torch.optim.AdamW(reference.parameters(), lr=cfg.train.lr,
                                                               weight_decay=cfg.train.weight_decay, foreach=False)]
    for step in range(3):
        for models, optimizer in zip((fast, reference), optimizers):
            torch.manual_seed(step)
            for p in models.parameters():
                p.grad = torch.randn_like(p)
            optimizer.step()
    assert all(torch.equal(a, b) for a, b in zip(fast.parameters(), reference.parameters()))
    assert not any(torch.equal(a, b) for a, b in zip(fast.parameters(), start))


def test_failed_write_keeps_previous_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / "checkpoint.pt"
    bundle = {"step": 1, "config": {}, "obs_dim": 1, "action_dim": 1, "models": {}, "normalizers": {}}
    save_checkpoint(path, bundle)
    plain = tmp_path / "plain"
    plain.write_bytes(b"")
    assert path.stat().st_mode == plain.stat().st_mode  # readable as any file its user writes, not mkstemp's 0600
    plain.unlink()

    def broken_save(obj, f):
        f.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", broken_save)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(path, {**bundle, "step": 2})
    monkeypatch.undo()
    assert load_checkpoint(path)["step"] == 1
    assert [p.name for p in tmp_path.iterdir()] == ["checkpoint.pt"]


def test_bad_checkpoints_and_config_keys(maze_data, tmp_path):
    corrupted = tmp_path / "corrupted.pt"
    corrupted.write_bytes(b"not a checkpoint at all")
    with pytest.raises(ValueError, match="corrupted"):
        load_checkpoint(corrupted)
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        load_checkpoint(tmp_path / "missing.pt")
    with pytest.raises(ConfigCompositionException):
        config(tmp_path, "train.learning_rate=1")
    ckpt = train_recipe.train(config(tmp_path / "run", "train.steps=2"))
    bundle = load_checkpoint(ckpt)
    bundle["eval_env_spec"] = {"id": "Hopper-v5", "kwargs": {}, "max_episode_steps": 10}  # the wrong env
    save_checkpoint(tmp_path / "hopper.pt", {k: v for k, v in bundle.items() if k not in ("format", "versions")})
    cfg = config(tmp_path / "run", f"evaluate.checkpoint={tmp_path / 'hopper.pt'}")
    with pytest.raises(ValueError, match="observations of size 6 and actions of size 2.*Hopper-v5 has observations of size 11"):
        evaluate_recipe.evaluate(cfg)
    # a model evaluated under another task (whose threshold would replace the model's) is refused
    with pytest.raises(ValueError, match="was trained on .* but task=hopper_medium names"):
        evaluate_recipe.evaluate(OmegaConf.merge(cfg, {"task": {"name": "hopper_medium"},
                                                       "dataset": {"spec": "minari:tdp/hopper/medium-v0"}}))
    # a checkpoint from another model config is not resumed into
    with pytest.raises(ValueError, match="model config"):
        train_recipe.train(config(tmp_path / "run", "train.steps=4", "profile.dim=16"))


def test_evaluate_writes_table_and_plots(maze_data, tmp_path):
    cfg = config(tmp_path, "train.steps=2", "dataset.reward_scale=0.5")
    ckpt = train_recipe.train(cfg)
    results = evaluate_recipe.evaluate(cfg)
    assert set(results) == {"tdp", "unguided", "bc", "diffuser"}
    assert results["bc"]["denoise_steps_per_decision"] >= 1
    assert results["diffuser"]["denoise_steps_per_decision"] == 8
    out = Path(cfg.evaluate.out_dir)
    assert (out / "results.json").exists() and (out / "returns.png").exists() and (out / "plans.png").exists()
    # the cell says which data the model trained on (Table 1 flags another generation than the data row's)
    assert json.loads((out / "results.json").read_text())["dataset_fingerprint"] == load_checkpoint(ckpt)["dataset_fingerprint"]
    table = (out / "table.md").read_text()
    assert "| tdp |" in table and "Δ vs unguided (paired)" in table and "Δ vs bc (paired)" in table
    lines = demo_recipe.verdict(results).split("\n")
    assert [line.split(":")[0] for line in lines] == ["speed-up", "[demo] TDP vs Diffuser", "[demo] guided vs unguided",
                                                      "[demo] guided vs unguided", "[demo] planning vs behaviour cloning"]
    # the library's loading path builds the same planners outside the recipes
    planner = load_planner(ckpt, "unguided", num_candidates=2, top_m=1)
    assert planner.guide is None and planner.num_candidates == 2 and planner.eval_env_spec["id"].startswith("PointMaze")
    assert load_planner(ckpt, "tdp", guide=None).guide is None
    # TDP's value criterion scales the env's rewards as the value targets were scaled in training
    assert load_planner(ckpt, "tdp").reward_scale == 0.5 and load_planner(ckpt, "tdp", reward_scale=2.0).reward_scale == 2.0
    bundle, models, obs_norm, act_norm = load_trained(ckpt)
    assert make_planners(cfg, ["tdp"], models, bundle, obs_norm, act_norm, None)["tdp"].reward_scale == 0.5
    cooler = OmegaConf.merge(cfg, {"planners": {"unguided": {"noise_scale": 0.5}}})  # the config's key reaches the planner
    assert make_planners(cooler, ["unguided"], models, bundle, obs_norm, act_norm, None)["unguided"].noise_scale == 0.5
    assert load_planner(ckpt, "tdp", guide={"scale": 3.0, "apply_to": "mean"}).guide.scale == 3.0
    with pytest.raises(KeyError, match="configures no planner"):
        load_planner(ckpt, "nope")


def test_a_planner_timed_on_its_first_steps_has_no_score_and_no_paired_column(maze_data, tmp_path):
    cfg = config(tmp_path, "train.steps=2", "evaluate.planners=[tdp,unguided,bc,diffuser]", "evaluate.episodes=2",
                 "+evaluate.planner_max_steps.diffuser=3")
    train_recipe.train(cfg)
    results = evaluate_recipe.evaluate(cfg)
    diffuser = results["diffuser"]
    assert diffuser["timed_steps"] == 3 and not {"returns", "score_mean", "return_mean"} & set(diffuser)
    assert diffuser["denoise_steps_per_decision"] == 8 and diffuser["decisions_per_s"] > 0
    assert len(results["tdp"]["returns"]) == 2  # the others ran whole episodes
    table = (Path(cfg.evaluate.out_dir) / "table.md").read_text()
    assert "| diffuser | timed on 3 steps |" in table and "Δ vs diffuser" not in table and "speed-up vs diffuser" in table
    verdict = demo_recipe.verdict(results)
    assert "Diffuser was timed on its first 3 steps, not scored" in verdict and "guided vs unguided: Diffuser" not in verdict


def test_a_deterministic_evaluation_draws_the_same_noise_each_decision_and_reuses_no_random_round(maze_data, tmp_path,
                                                                                                   capsys, monkeypatch):
    from torchrl_tdp.planners.base import DiffusionPlannerBase

    cfg = config(tmp_path, "train.steps=2", "evaluate.planners=[diffuser]", "evaluate.episodes=2")
    train_recipe.train(cfg)
    drawn = []  # each Diffuser decision draws its plan's initial noise once
    noise = DiffusionPlannerBase._noise
    monkeypatch.setattr(DiffusionPlannerBase, "_noise", lambda self, *shape, like: drawn.append(noise(
        self, *shape, like=like)) or drawn[-1])
    evaluate_recipe.evaluate(cfg)
    assert not torch.equal(drawn[0], drawn[1])  # random: fresh noise every decision
    drawn.clear()
    capsys.readouterr()
    evaluate_recipe.evaluate(OmegaConf.merge(cfg, {"evaluate": {"exploration": "deterministic"}}))
    assert torch.equal(drawn[0], drawn[1]) and torch.equal(drawn[1], drawn[-1])  # the same noise at every decision
    assert "was written for other settings: running round 0 again" in capsys.readouterr().out


def test_a_killed_evaluation_resumes_at_its_first_unfinished_round(maze_data, tmp_path):
    rounds2 = ["evaluate.planners=[tdp]", "evaluate.episodes=4", "evaluate.num_envs=2"]
    cfg = config(tmp_path, "train.steps=2", *rounds2)
    train_recipe.train(cfg)
    first = evaluate_recipe.evaluate(cfg)["tdp"]
    rounds = Path(cfg.evaluate.out_dir) / "rounds" / "tdp"
    assert sorted(p.name for p in rounds.iterdir()) == ["round_0.json", "round_1.json"]
    # killed during its second round: round 0 on disk (marked, to see it read back), round 1 not
    saved = json.loads((rounds / "round_0.json").read_text())
    saved["record"]["returns"] = [-1.0, -2.0]
    (rounds / "round_0.json").write_text(json.dumps(saved))
    (rounds / "round_1.json").unlink()
    again = evaluate_recipe.evaluate(cfg)["tdp"]
    assert again["returns"] == [-1.0, -2.0, *first["returns"][2:]]  # round 1 run again gives what it gave
    out = Path(cfg.evaluate.out_dir)
    for plot in ("returns.png", "plans.png"):
        (out / plot).unlink()
    (rounds / "round_1.json").write_text("")  # a 0-byte round (a full disk) is run again, not a JSONDecodeError
    assert evaluate_recipe.evaluate(cfg)["tdp"]["returns"] == again["returns"]
    assert evaluate_recipe.evaluate(cfg)["tdp"]["returns"] == again["returns"]  # every round read back: reported
    assert (out / "returns.png").exists() and (out / "plans.png").exists()  # and replotted from the kept episode
    # another planner into the same out_dir adds its result to results.json; the earlier one stays
    evaluate_recipe.evaluate(config(tmp_path, "train.steps=2", *rounds2, "evaluate.planners=[unguided]"))
    assert set(json.loads((out / "results.json").read_text())["results"]) == {"tdp", "unguided"}
    assert "| tdp |" in (out / "table.md").read_text()
    with FolderLock(out, "evaluation"):  # a second evaluation into a folder one is writing is refused at once
        with pytest.raises(RuntimeError, match="in use by another evaluation"):
            evaluate_recipe.evaluate(cfg)
    # rounds of other settings are not read: another planner setting, or resume switched off
    for change in ("evaluate.resume=false", "planners.tdp.top_m=1"):  # the marked round is still on disk for both
        other = evaluate_recipe.evaluate(config(tmp_path, "train.steps=2", *rounds2, change))["tdp"]
        assert other["returns"][:2] != [-1.0, -2.0]


def test_planner_variants_extend_their_base_and_keep_their_own_settings(tmp_path):
    cfg = OmegaConf.to_container(config(tmp_path, "planners.tdp.top_m=1", "planners.diffuser.num_candidates=2"),
                                 resolve=True)["planners"]
    tdp, unguided, bc = cfg["tdp"], cfg["unguided"], cfg["bc"]
    assert tdp["guide"] is not None and unguided["guide"] is None and bc["guide"] is None
    assert {k: v for k, v in unguided.items() if k not in ("guide", "top_m")} == {
        k: v for k, v in tdp.items() if k not in ("guide", "top_m")}
    assert tdp["top_m"] == 1 and unguided["top_m"] == 2  # an override of tdp stays tdp's (TINY: top_m 2)
    assert (bc["num_candidates"], bc["top_m"]) == (1, 1)
    for name in ("ddim", "warm_start", "tree_warm_start", "diffuser_interval"):
        assert cfg[name]["guide"] == cfg["diffuser"]["guide"] and cfg[name]["num_candidates"] == 4, name
    assert cfg["diffuser"]["num_candidates"] == 2
    assert (cfg["ddim"]["sampler"], cfg["tree_warm_start"]["type"]) == ("ddim", "tree_warm_start")


@pytest.mark.parametrize("task", sorted(p.stem for p in (ROOT / "configs" / "task").glob("*.yaml")))
@pytest.mark.parametrize("profile", ["cpu", "paper", "cpu_inv", "paper_inv", "cpu_dd", "paper_dd", "cpu_dd_ref"])
def test_every_task_and_profile_composes(task, profile):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        cfg = compose("config", overrides=[f"task={task}", f"profile={profile}"])
    assert cfg.dataset.spec.startswith(("minari:", "d4rl:"))
    p = cfg.profile
    # K = H / ppl * kappa, as the paper sets kappa = K / H (TDP_Inv: the level falls every two positions)
    check_temporal_layout(p.horizon, p.kappa, p.num_steps, 2 if p.states_only else 1)
    assert cfg.planners.tdp.num_candidates % cfg.planners.tdp.top_m == 0


def test_states_only_tdp_inv_trains_and_acts(maze_data, tmp_path):
    cfg = config(tmp_path, "profile=cpu_inv", "train.steps=2", "evaluate.planners=[tdp,diffuser]")
    assert (cfg.profile.horizon, cfg.profile.num_steps, cfg.profile.kappa) == (8, 8, 2)
    ckpt = train_recipe.train(cfg)
    bundle, models, obs_norm, act_norm = load_trained(ckpt)
    assert "inverse_dynamics" in models
    results = evaluate_recipe.evaluate(cfg)
    assert results["diffuser"]["denoise_steps_per_decision"] == 8
    planner = make_planners(cfg, ["tdp"], models, bundle, obs_norm, act_norm, None)["tdp"]
    env = make_eval_env(bundle, num_envs=1, primer_from=planner, max_steps=12)
    steps = env.rollout(12, planner, break_when_any_done=False)["planner", "denoise_steps"].reshape(-1)
    env.close()
    # measured in a rollout: K = 8 calls for a triangular plan, kappa = 2 per refinement (both when it replans)
    assert int(steps[0]) == 8 and set(steps.tolist()) <= {2, 8, 10}
    # a new inverse dynamics that also reads the state after next, the rest of the checkpoint as it was
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from retrain_inverse import retrain_inverse

    out = retrain_inverse(ckpt, context=2, out=tmp_path / "context2.pt", steps=3)
    new, new_models, _, _ = load_trained(out)
    assert new.model_config["inverse_context"] == 2 and new_models["inverse_dynamics"].net[0].in_features == 3 * obs_norm.dim
    for name in ("denoiser", "value"):
        for key, value in models[name].state_dict().items():
            assert torch.equal(new_models[name].state_dict()[key], value), key
    assert new.training["inverse_retrained"]["steps"] == 3
    context2 = make_planners(cfg, ["tdp"], new_models, new, obs_norm, act_norm, None)["tdp"]
    assert context2.inverse_context == 2
    matched = load_trained(retrain_inverse(ckpt, context=2, out=tmp_path / "matched.pt", steps=3, noise_matched=True))[0]
    # trained on the levels at which the planner holds the states it acts on
    assert matched.training["inverse_retrained"]["input_levels"] == context2.final_levels[:3].tolist() == [0, 0, 2]
    assert new.training["inverse_retrained"]["input_levels"] == [0, 0, 0]
    from inverse_fit import inverse_fit

    fit1, fit2 = inverse_fit(ckpt, batches=2), inverse_fit(out, batches=2)
    assert fit1["plan_levels"] == [0, 0] and fit1["loss_at_plan_levels"] == pytest.approx(fit1["loss_clean"])
    assert fit2["plan_levels"] == [0, 0, 2] and fit2["loss_at_plan_levels"] != pytest.approx(fit2["loss_clean"])
    env = make_eval_env(new, num_envs=1, primer_from=context2, max_steps=3)
    assert env.rollout(3, context2, break_when_any_done=False)["action"].isfinite().all()
    env.close()


def test_quick_evaluation_during_training_leaves_the_training_as_it_was(maze_data, tmp_path, capsys):
    checked = train_recipe.train(config(tmp_path / "checked", "train.steps=4", "train.checkpoint_every=2",
                                        "train.eval_every=2", "train.eval_episodes=1", "evaluate.max_steps=6"))
    assert "[train] step 2: TDP return" in capsys.readouterr().out  # between training steps 2 and 3
    plain = train_recipe.train(config(tmp_path / "plain", "train.steps=4", "train.checkpoint_every=2"))
    checked_models = load_checkpoint(checked)["models"]
    for key, value in load_checkpoint(plain)["models"].items():  # its episodes' seeding is not the training's
        torch.testing.assert_close(checked_models[key], value)


def test_diverged_run_stops_and_keeps_the_last_good_checkpoint(maze_data, tmp_path):
    cfg = config(tmp_path, "train.steps=5", "train.checkpoint_every=1", "train.lr=1e30", "train.grad_clip=1e30")
    with pytest.raises(FloatingPointError, match="diverged at step"):
        train_recipe.train(cfg)
    bundle = load_checkpoint(tmp_path / "checkpoint.pt")
    assert bundle["step"] >= 1
    assert all(torch.isfinite(v).all() for v in bundle["models"].values() if v.is_floating_point())


def test_update_steps_once_and_keeps_the_weights_on_a_non_finite_loss(tmp_path):
    from torch import nn

    cfg = config(tmp_path, "train.ema_start=3", "train.ema_every=1", "train.ema_decay=0.5")
    torch.manual_seed(0)
    linear = nn.ModuleDict({"value": nn.Linear(3, 1)})  # a loss on one weight vector: its step is known

    class Square(nn.Module):
        def forward(self, batch):
            out = linear["value"](batch)
            return (out ** 2).mean(), {"loss_value": (out ** 2).mean()}

    optimizer = torch.optim.SGD(linear.parameters(), lr=0.1)
    ema = make_ema(cfg, linear)
    update = make_update(cfg, Square(), linear, optimizer, ema)
    batch = torch.ones(2, 3)
    before = [p.detach().clone() for p in linear.parameters()]
    grads = [torch.autograd.grad((linear["value"](batch) ** 2).mean(), p)[0] for p in linear.parameters()]
    norm = torch.cat([g.flatten() for g in grads]).norm()
    assert norm > cfg.train.grad_clip  # so that the step is clipped
    metrics = update(batch, step=1)
    for p, b, g in zip(linear.parameters(), before, grads):
        torch.testing.assert_close(p.detach(), b - 0.1 * g * cfg.train.grad_clip / norm)  # one clipped SGD step
    assert metrics["grad_norm_value"] == pytest.approx(float(norm))
    assert set(metrics) == {"loss_value", "grad_norm_value"}
    torch.testing.assert_close(ema.module["value"].weight, linear["value"].weight)  # copied before ema_start
    update(batch, step=3)  # AveragedModel's first average is a copy
    previous = ema.module["value"].weight.detach().clone()
    update(batch, step=4)
    torch.testing.assert_close(ema.module["value"].weight, 0.5 * previous + 0.5 * linear["value"].weight)
    kept = [p.detach().clone() for p in linear.parameters()]
    with pytest.raises(FloatingPointError, match="diverged at step 5: non-finite loss_value=nan"):
        update(torch.full((2, 3), float("nan")), step=5)
    assert all(torch.equal(p, k) for p, k in zip(linear.parameters(), kept))


def test_flipped_bytes_in_a_checkpoint_are_refused(tmp_path):
    path = tmp_path / "checkpoint.pt"
    bundle = {"step": 1, "config": {}, "obs_dim": 1, "action_dim": 1, "models": {"w": torch.arange(4096.0)},
              "normalizers": {}}
    save_checkpoint(path, bundle)
    raw = bytearray(path.read_bytes())
    # flip bytes inside the stored weights (the tensor data sits in the middle of the zip archive)
    start = raw.find(torch.arange(4096.0)[1000:1001].numpy().tobytes())
    assert start > 0
    raw[start : start + 64] = bytes(b ^ 0xFF for b in raw[start : start + 64])
    path.write_bytes(bytes(raw))
    with pytest.raises(ValueError, match="corrupted"):
        load_checkpoint(path)


def test_resume_refuses_another_dataset_and_applies_new_optimizer_settings(maze_data, tmp_path, capsys):
    run = tmp_path / "run"
    train_recipe.train(config(run, "train.steps=2"))
    other = tmp_path / "other"
    mp = pytest.MonkeyPatch()
    mp.setenv("MINARI_DATASETS_PATH", str(other))
    generate_pointmaze("umaze", total_steps=600, episode_steps=200, ref_episodes=1, progress=False, seed=3)
    with pytest.raises(ValueError, match="fingerprint"):
        train_recipe.train(config(run, "train.steps=4"))
    mp.undo()
    ckpt = train_recipe.train(config(run, "train.steps=4", "train.lr=0.123"))
    assert "resuming with train.lr=0.123" in capsys.readouterr().out
    bundle = load_checkpoint(ckpt)
    assert bundle["config"]["train"]["lr"] == 0.123
    assert all(g["lr"] == 0.123 for g in bundle["optimizer"]["param_groups"])


def test_a_run_started_from_a_zoo_model_trains_on_from_its_weights_and_step(maze_data, tmp_path, capsys):
    from torchrl_tdp.zoo import add_to_zoo, file_sha256

    add_to_zoo(train_recipe.train(config(tmp_path / "first", "train.steps=3")), "maze", {}, tmp_path / "zoo")
    zoo_file = tmp_path / "zoo" / "maze.pt"
    # a step of lr 1e-12 leaves Adam's weights where they started: the zoo's (EMA) weights, not a fresh init
    start = [f"train.init_from={zoo_file}", "train.lr=1e-12"]
    ckpt = train_recipe.train(config(tmp_path / "on", "train.steps=4", *start))
    assert "starting from the weights of" in capsys.readouterr().out
    bundle, zoo = load_checkpoint(ckpt), load_checkpoint(zoo_file)
    assert bundle["step"] == 4
    assert bundle["init_from"] == {"path": str(zoo_file), "sha256": file_sha256(zoo_file), "step": 3,
                                   "dataset_fingerprint": zoo["dataset_fingerprint"]}
    assert int(bundle["optimizer"]["state"][0]["step"]) == 1  # a fresh optimizer: one step of its own
    for key, value in zoo["models"].items():
        torch.testing.assert_close(bundle["models"][key], value, atol=1e-8, rtol=0)
    scratch = load_checkpoint(train_recipe.train(config(tmp_path / "scratch", "train.steps=1", "train.lr=1e-12")))
    assert any(not torch.allclose(scratch["models"][k], v) for k, v in zoo["models"].items())
    # resuming keeps the record; what cannot be continued is refused
    assert load_checkpoint(train_recipe.train(config(tmp_path / "on", "train.steps=5", *start)))["init_from"]["step"] == 3
    with pytest.raises(ValueError, match="nothing left to train"):
        train_recipe.train(config(tmp_path / "short", "train.steps=3", *start))
    with pytest.raises(ValueError, match="model config"):
        train_recipe.train(config(tmp_path / "wide", "train.steps=5", "profile.value_hidden=8", *start))


def test_a_run_resumed_with_another_logger_backend_starts_a_fresh_log(maze_data, tmp_path, capsys):
    run = tmp_path / "run"
    train_recipe.train(config(run, "train.steps=2"))  # logs to csv
    ckpt = train_recipe.train(config(run, "train.steps=3", "logger.backend=wandb"))  # its saved state is csv's
    assert "a fresh wandb log starts" in capsys.readouterr().out
    assert load_checkpoint(ckpt)["logger"]["log_dir"] == str((run / "wandb").resolve())
    assert any((run / "wandb").rglob("*.wandb"))


def test_misspelled_dataset_is_not_replaced_by_the_tasks_generator(maze_data, tmp_path):
    with pytest.raises(FileNotFoundError):
        train_recipe.train(config(tmp_path, "train.steps=2", "dataset.spec=minari:does/not/exist-v0"))


def test_a_second_run_into_one_run_dir_is_refused(tmp_path):
    with FolderLock(tmp_path, "training run"):
        with pytest.raises(RuntimeError, match="in use by another training run"):
            with FolderLock(tmp_path, "training run"):
                pass
    (tmp_path / ".lock").write_text(str(os.getppid()))  # a live, unrelated pid left in the file: not a holder
    with FolderLock(tmp_path):
        assert FolderLock.is_held(tmp_path)
    assert not FolderLock.is_held(tmp_path)


def test_unwritable_out_dir_fails_before_any_rollout(maze_data, tmp_path):
    cfg = config(tmp_path, "train.steps=2")
    train_recipe.train(cfg)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(PermissionError, match="not writable"):
        evaluate_recipe.evaluate(config(tmp_path, f"evaluate.out_dir={blocker}/eval"))


@pytest.mark.parametrize("override,key", [
    ("train.steps=-5", "train.steps"), ("train.steps=abc", "train.steps"), ("train.batch_size=0", "train.batch_size"),
    ("train.lr=nan", "train.lr"), ("train.checkpoint_every=0", "train.checkpoint_every"),
    ("loss.uniform_prob=2", "loss.uniform_prob"), ("loss.crop_prob=-1", "loss.crop_prob"),
    ("evaluate.num_envs=0", "evaluate.num_envs"), ("evaluate.episodes=0", "evaluate.episodes"),
    ("profile.horizon=0", "profile.horizon"), ("profile.kappa=3", "num_steps"), ("dataset.discount=0", "dataset.discount"),
    ("dataset.value_horizon=0", "dataset.value_horizon"), ("+evaluate.planner_episodes.nope=3", "planner_episodes.nope"),
    ("+evaluate.planner_episodes.diffuser=0", "planner_episodes.diffuser"), ("guide.apply_to=output", "apply_to"), ("guide.scale=-1", "guide scale"),
    ("+evaluate.planner_max_steps.diffuser=0", "planner_max_steps.diffuser"), ("+evaluate.planner_max_steps.nope=3", "planner_max_steps.nope"),
    ("dataset.normalizer=minmax", "dataset.normalizer"), ("clip_denoised=0", "clip_denoised"),
    ("evaluate.exploration=greedy", "evaluate.exploration"),
])
def test_bad_settings_are_refused_before_any_work(tmp_path, override, key):
    with pytest.raises(ValueError, match=key.replace(".", r"\.")):
        train_recipe.train(config(tmp_path, override))
    assert not (tmp_path / "checkpoint.pt").exists()


@pytest.mark.parametrize("args,match", [(["--steps", "0"], "--steps"), (["--steps", "-5"], "--steps"),
                                        (["--action-noise", "nan"], "--action-noise"), (["--episode-steps", "0"], "--episode"),
                                        (["--max-dwell", "-1"], "--max-dwell")])
def test_generator_refuses_odd_arguments(args, match, capsys):
    from torchrl_tdp.data.generate import main

    with pytest.raises(SystemExit):
        main(["pointmaze-umaze", *args])
    assert match in capsys.readouterr().err


def test_decision_diffuser_trains_and_acts_through_the_recipes(maze_data, tmp_path):
    cfg = config(tmp_path, "profile=cpu_dd", "train.steps=2", "evaluate.planners=[dd,tdp]")
    ckpt = train_recipe.train(cfg)
    bundle = load_checkpoint(ckpt)
    assert bundle["model_config"]["condition_dim"] == 1
    assert any(k.startswith("denoiser.encoder.condition_mlp") for k in bundle["models"])
    results = evaluate_recipe.evaluate(cfg)
    assert results["dd"]["denoise_steps_per_decision"] == 8  # K calls, conditioned and null batched in each
    assert results["dd"]["replan_interval"] == 1.0
    planner = load_planner(ckpt, "dd")
    assert planner.guidance_weight == 1.2 and planner.target_return == cfg.task.dd_target_return


def test_decision_diffuser_at_its_reference_point_trains_and_acts_through_the_recipes(maze_data, tmp_path):
    """configs/dd_ref.yaml: epsilon prediction, uniform layouts only, the CDF normalizer (saved and
    restored with the checkpoint), plans clamped to [-1, 1] and sampled at temperature 0.5."""
    cfg = config(tmp_path, "train.steps=2", name="dd_ref")
    assert (cfg.profile.prediction, cfg.loss.layout, cfg.dataset.normalizer) == ("epsilon", "uniform", "cdf")
    ckpt = train_recipe.train(cfg)
    assert load_checkpoint(ckpt)["normalizers"]["observation"]["kind"] == "cdf"
    results = evaluate_recipe.evaluate(cfg)
    assert list(results) == ["dd"] and results["dd"]["denoise_steps_per_decision"] == 8
    planner = load_planner(ckpt, "dd")
    assert (planner.noise_scale, planner.clip_denoised, planner.prediction) == (0.5, 1.0, "epsilon")
    assert planner.obs_normalizer.kind == "cdf"
    with pytest.raises(ValueError, match="layout"):  # TDP needs temporal layouts this model never trained on
        load_planner(ckpt, "tdp")


def test_checkpoint_with_non_finite_weights_is_refused(maze_data, tmp_path):
    ckpt = train_recipe.train(config(tmp_path, "train.steps=2"))
    bundle = load_checkpoint(ckpt)
    name = next(k for k, v in bundle["ema"].items() if v.is_floating_point())
    bundle["ema"][name] = torch.full_like(bundle["ema"][name], float("nan"))
    bad = tmp_path / "nan.pt"
    save_checkpoint(bad, {k: v for k, v in bundle.items() if k not in ("format", "versions")})
    with pytest.raises(ValueError, match="non-finite weights"):
        load_trained(bad)


def test_gpu_check_script_smoke_runs_on_the_cpu(maze_data, tmp_path):
    import subprocess

    out = tmp_path / "gpu_check"
    env = {**os.environ, "MINARI_DATASETS_PATH": str(maze_data), "OUT": str(out), "PYTHON": sys.executable,
           "OMP_NUM_THREADS": "1"}
    run = subprocess.run(["bash", str(ROOT / "benchmarks" / "gpu_check.sh"), "--smoke"], env=env, capture_output=True,
                         text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    table = (out / "table.md").read_text()
    for row in ("| tdp_average |", "| diffuser |", "| decision_diffuser |", "| diffuser_k20 |"):
        assert row in table
    # a sweep over batch sizes on the model it trained: one point per size, its table and plot
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import latency

    sweep = latency.main(["--checkpoint", str(out / "paper" / "checkpoint.pt"), "--envs", "1", "2", "--repeats", "1",
                          "--rollout-episodes", "1", "--max-steps", "3", "--threads", "1", "--device", "cpu",
                          "--out", str(tmp_path / "sweep.json")])["sweep"]
    assert [point["envs"] for point in sweep] == [1, 2]
    assert all(point["latency_s"]["tdp_average"] > 0 for point in sweep)
    assert (tmp_path / "sweep.png").stat().st_size > 0
    assert latency.sweep_table(sweep).count("\n") == 3  # header, rule, two rows


def test_paired_difference_pairs_the_shared_first_episodes():
    from torchrl_tdp.evaluation import paired_difference

    a = {"returns": [10.0, 20.0, 30.0, 40.0], "score_mean": 0, "ref_scores": [0.0, 200.0]}
    b = {"returns": [8.0, 19.0], "score_mean": 0, "ref_scores": [0.0, 200.0]}
    mean, se = paired_difference(a, b)  # differences 2 and 1 returns = 1.0 and 0.5 score points
    assert mean == pytest.approx(0.75) and se == pytest.approx(0.25)
    with pytest.raises(ValueError, match="no episodes"):
        paired_difference(a, {"returns": []})


def test_an_evaluation_round_stops_once_its_kept_episodes_end_and_keeps_them_as_the_full_rollout_would():
    from torchrl.envs import GymEnv, RewardSum, SerialEnv, TransformedEnv

    from torchrl_tdp.evaluation import _first_episode, run_rounds

    env = TransformedEnv(SerialEnv(3, lambda: GymEnv("CartPole-v1")), RewardSum())

    def policy(tensordict):  # random actions from torch's global stream, like a planner's noise
        return tensordict.set("action", env.action_spec.rand())

    records = run_rounds(env, policy, [0, 1], num_episodes=5, max_steps=200, seed=7)
    for r, keep, record in zip((0, 1), (3, 2), records):
        env.set_seed(7 + 1000 * r)
        torch.manual_seed(7 + 1000 * r)
        full = env.rollout(200, policy, break_when_any_done=False)
        end = _first_episode(full["next", "done"].reshape(3, -1))[:keep]
        assert record["returns"] == [float(full[e, int(end[e])]["next", "episode_reward"]) for e in range(keep)]
        assert record["lengths"] == (end + 1).tolist()
        assert len(record["seconds"]) == int(end.max()) + 1 < 200  # no decision after the last kept episode
    env.close()


def test_averaging_checkpoints_averages_each_episode_over_them_and_stays_paired():
    from torchrl_tdp.evaluation import average_checkpoints, paired_difference

    def result(returns, length):
        return {"returns": returns, "return_mean": sum(returns) / len(returns), "episode_length_mean": length,
                "decision_latency_s": 0.01, "decisions_per_s": 100.0, "batch_envs": 2}

    # checkpoint 20 runs episode 0 to 1000 steps (return 300) where checkpoint 10 falls (100)
    out = average_checkpoints({20: result([300.0, 50.0], 500), 10: result([100.0, 50.0], 300)}, (0.0, 400.0))
    assert out["checkpoints"] == [10, 20] and out["returns"] == [200.0, 50.0]
    assert out["score_mean"] == pytest.approx(100 * 125.0 / 400) and out["episode_length_mean"] == 400
    assert out["score_se"] == pytest.approx(100 * 75.0 / 400)  # std of (50, 12.5) score points / sqrt(2)
    assert out["per_checkpoint"]["20"]["return_mean"] == 175.0
    assert paired_difference(out, {"returns": [150.0, 50.0], "score_mean": 0}) == pytest.approx((6.25, 6.25))
    with pytest.raises(ValueError, match="different numbers of episodes"):
        average_checkpoints({1: result([1.0, 2.0], 9), 2: result([1.0], 9)})


def test_a_smaller_env_batch_starts_its_envs_where_a_larger_one_does():
    from torchrl_tdp.envs import make_env

    starts = []
    for n in (3, 5):
        env = make_env("PointMaze_UMaze-v3", {"continuing_task": True, "reset_target": False, "max_episode_steps": 10},
                       num_envs=n)
        env.set_seed(7)
        starts.append(env.reset()["observation"])
        env.close()
    torch.testing.assert_close(starts[0], starts[1][:3])


def test_training_math_flushes_subnormals_to_zero():
    from torchrl_tdp.runs import set_cpu_math

    threads = torch.get_num_threads()
    try:
        set_cpu_math(1)
        assert torch.get_num_threads() == 1
        assert torch.tensor([1e-39]).item() == 0.0  # a float32 subnormal
        assert (torch.tensor([2e-38]) * 0.25).item() == 0.0
    finally:
        torch.set_flush_denormal(False)
        torch.set_num_threads(threads)


def test_dataset_loss_scores_each_checkpoints_weights_on_paired_batches(maze_data, tmp_path):
    import dataset_loss as dataset_loss_recipe

    from torchrl_tdp.data import SegmentDataset, load_offline_data
    from torchrl_tdp.data.normalizers import Normalizer
    from torchrl_tdp.evaluation import dataset_losses

    generate_pointmaze("umaze", total_steps=500, episode_steps=250, ref_episodes=1, progress=False, seed=7,
                       dataset_id="tdp/pointmaze/umaze-heldout-v0")
    run = tmp_path / "run"
    early = tmp_path / "early.pt"
    early.write_bytes(train_recipe.train(config(run, "train.steps=3")).read_bytes())
    late = train_recipe.train(config(run, "train.steps=60", "train.lr=3e-3"))
    specs = ["minari:tdp/pointmaze/umaze-dense-v0", "minari:tdp/pointmaze/umaze-heldout-v0"]
    rows = dataset_loss_recipe.score_checkpoints([early, late], specs, batches=4, batch_size=8, seed=3)
    assert [(r["step"], r["dataset"], r["trained_on"]) for r in rows] == [
        (3, specs[0], True), (3, specs[1], False), (60, specs[0], True), (60, specs[1], False)]
    assert all(len(r["losses"]["loss_diffusion"]) == 4 and "loss_value" in r["losses"] for r in rows)
    again = dataset_loss_recipe.score_checkpoints([late], specs[:1], batches=4, batch_size=8, seed=3)
    assert again[0]["losses"] == rows[2]["losses"]  # same seed, same batches and noise
    # 57 more steps of training lower the loss on the very batches the early weights were scored on
    trained = [a - b for a, b in zip(rows[2]["losses"]["loss_diffusion"], rows[0]["losses"]["loss_diffusion"])]
    assert max(trained) < 0
    table = dataset_loss_recipe.format_table(rows)
    assert table.count("\n") == 5 and "| no |" in table
    data = load_offline_data(specs[0])
    bundle, models, obs_norm, act_norm = load_trained(late)
    losses = {"diffusion": train_recipe.make_losses(OmegaConf.create(bundle.config), models, bundle.obs_dim,
                                                       bundle.action_dim)["diffusion"]}
    state = torch.get_rng_state()
    dataset_losses(losses, SegmentDataset(data, horizon=8, batch_size=8, normalizers=(obs_norm, act_norm)), 2)
    assert torch.equal(torch.get_rng_state(), state)  # the caller's random stream is left as it was
    with pytest.raises(ValueError, match="observation normalizer has size 3"):
        SegmentDataset(data, horizon=8, batch_size=4,
                       normalizers=(Normalizer(torch.zeros(3), torch.ones(3)), Normalizer(torch.zeros(2), torch.ones(2))))


def test_the_train_step_benchmark_times_each_adamw_on_the_recipes_training_step(maze_data):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import train_step

    out = train_step.main(["--task", "pointmaze_umaze", "--rounds", "1", "--steps", "1"])
    assert set(out) == {"per-tensor", "foreach", "fused"} and out["per-tensor"]["ratio"] == 1.0
    assert all(row["steps_per_s"] > 0 and row["optimizer_step_ms"] > 0 for row in out.values())
    sizes = train_step.main(["--task", "pointmaze_umaze", "--rounds", "1", "--steps", "8", "--batch-sizes", "2", "4"])
    assert set(sizes) == {2, 4} and all(row["ms_per_sample"] * size == pytest.approx(row["ms_per_step"])
                                        for size, row in sizes.items())


@pytest.mark.parametrize("override, planner", [("planners.tdp.interval=0", "tdp"), ("planners.unguided.noise_scale=2", "unguided"),
                                               ("planners.tdp.threshold=nan", "tdp")])
def test_planner_settings_loading_would_refuse_are_refused_before_any_data(tmp_path, override, planner):
    cfg = config(tmp_path, "train.steps=2", "dataset.spec=minari:tdp/not-made-yet-v0", override)  # never loaded
    with pytest.raises(ValueError, match=f"config planners.{planner} is invalid for this run"):
        train_recipe.train(cfg)
    assert not (Path(cfg.run_dir) / "checkpoint.pt").exists()


def test_the_decision_profile_splits_a_refinement_into_its_stages():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import profile_decision

    out = profile_decision.main(["--decisions", "2", "--candidates", "4"])
    whole = out["whole decision (planner forward)"]
    stages = out["guided step (reverse_step)"] + out["value call on the finished plans (_values)"]
    assert 0 < stages < whole and out["rest of the decision"] == pytest.approx(whole - stages)
    assert 0 < out["  of which the guide's value and gradient"] < out["guided step (reverse_step)"]


def test_the_dd_ref_departures_table_pairs_each_variant_with_dd_refs_cell_at_its_interval(tmp_path):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from dd_ref_departures_table import collect, table

    def row(returns):
        return {"returns": returns, "ref_scores": [0.0, 100.0], "score_mean": sum(returns) / len(returns),
                "score_se": 0.0, "episode_length_mean": 100.0}

    cells = tmp_path / "cells"
    cells.mkdir()
    (cells / "dd_ref.json").write_text(json.dumps({"result": row([10.0, 10.0, 10.0])}))
    (cells / "dd_ref@n=4.json").write_text(json.dumps({"result": row([20.0, 20.0, 20.0])}))
    for n, returns in ((1, [40.0, 50.0, 60.0]), (4, [20.0, 30.0, 40.0])):
        folder = tmp_path / "runs" / "hopper_medium-dd_ref_x0-s0" / f"eval_n{n}"
        folder.mkdir(parents=True)
        (folder / "results.json").write_text(json.dumps({"results": {"dd": row(returns)}}))
    kept = tmp_path / "kept.json"  # measured earlier, its run folder gone
    kept.write_text(json.dumps({"x0_mixed": {"n1": row([40.0, 53.0, 60.0])}, "k200": {"n4": row([23.0, 20.0])}}))
    rows = collect(tmp_path / "runs", kept=kept)
    assert list(rows) == ["x0", "k200", "x0_mixed"] and list(rows["x0"]) == ["n1", "n4"]
    lines = {(line.split(" | ")[0], line.split(" | ")[1]): line.split(" | ") for line in table(rows, cells).splitlines()[2:]}
    assert lines["| `dd_ref` with x0 prediction (dd_ref: epsilon)", "1"][5] == "+40.0 ± 5.8 |"  # 30, 40, 50 vs the n = 1 cell
    assert lines["| `dd_ref` with x0 prediction (dd_ref: epsilon)", "4"][5] == "+10.0 ± 5.8 |"  # 0, 10, 20 vs the n = 4 cell
    assert lines["| `dd_ref` with 200 diffusion steps, DD's (dd_ref: 20)", "4"][2:6:3] == ["2", "+1.5 ± 1.5 |"]  # its 2 episodes
    x0_mixed = "| `dd_ref` with x0 prediction, mixed layouts (dd_ref: uniform only)"
    assert lines[x0_mixed, "1"][5] == "+1.0 ± 1.0 |"  # against the x0 row, the model it departs from


def test_the_cheaper_replans_table_pairs_each_variant_with_the_papers_replan(tmp_path):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from cheaper_replans_table import collect, table

    def row(returns):
        return {"returns": returns, "ref_scores": [0.0, 100.0], "score_mean": sum(returns) / len(returns), "score_se": 0.0,
                "denoise_steps_per_decision": 1.5, "replan_interval": 30.0}

    for variant, returns in (("stride2", [40.0, 50.0, 60.0]), ("paper", [50.0, 50.0, 50.0])):
        folder = tmp_path / "runs" / variant
        folder.mkdir(parents=True)
        (folder / "results.json").write_text(json.dumps({"results": {"tdp": row(returns)}}))
    kept = tmp_path / "kept.json"  # measured earlier, its run folder gone
    kept.write_text(json.dumps({"warm9": row([51.0, 52.0, 53.0]), "stride2": row([0.0, 0.0, 0.0])}))
    rows = collect(tmp_path / "runs", kept=kept)
    assert list(rows) == ["paper", "stride2", "warm9"]  # the chain's order; a run folder replaces a kept row
    lines = [line.split(" | ") for line in table(rows).splitlines()[2:]]
    assert [line[3] for line in lines] == ["-", "+0.0 ± 5.8", "+2.0 ± 0.6"]  # -10, 0, +10; +1, +2, +3
    assert [line[1] for line in lines] == ["20", "10", "10"]  # the calls of a replan


def test_the_inverse_context_table_pairs_each_variant_with_the_models_own_and_the_control(tmp_path):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from inverse_context_table import collect, table

    def write(variant, returns):
        folder = tmp_path / "hopper_medium-s1" / f"eval_{variant}"
        folder.mkdir(parents=True)
        row = {"returns": returns, "ref_scores": [0.0, 100.0], "score_mean": sum(returns) / len(returns),
               "score_se": 0.0, "denoise_steps_per_decision": 2.5, "replan_interval": 30.0}
        (folder / "results.json").write_text(json.dumps({"results": {"tdp": row}}))

    write("original", [10.0, 20.0, 30.0])
    write("context1", [10.0, 30.0, 30.0])
    write("context2_matched", [20.0, 40.0, 40.0])
    write("context1_draw2", [0.0, 10.0, 20.0])
    write("context2_draw2", [10.0, 10.0, 40.0])
    write("context2_draw2_denoised", [40.0, 10.0, 40.0])
    write("context1_long", [20.0, 30.0, 30.0])
    kept = tmp_path / "kept.json"  # a row measured earlier, its run folder gone, and one that a new run replaces
    kept.write_text(json.dumps({"hopper_medium-s1": {"rows": {
        "context2": {"returns": [20.0, 30.0, 40.0], "ref_scores": [0.0, 100.0], "score_mean": 30.0, "score_se": 0.0,
                     "denoise_steps_per_decision": 2.5, "replan_interval": 30.0},
        "context1": {"returns": [0.0, 0.0, 0.0], "ref_scores": [0.0, 100.0], "score_mean": 0.0, "score_se": 0.0,
                     "denoise_steps_per_decision": 2.5, "replan_interval": 30.0}}}}))
    cells = collect(tmp_path, kept=kept)
    assert list(cells["hopper_medium-s1"]["rows"]) == ["original", "context1", "context2", "context2_matched",
                                                       "context1_draw2", "context2_draw2", "context2_draw2_denoised",
                                                       "context1_long"]
    assert cells["hopper_medium-s1"]["rows"]["context1"]["returns"] == [10.0, 30.0, 30.0]
    assert cells["hopper_medium-s1"]["tdp_cell"]["episodes"] == 15  # TDP's Table 1 cell of the same task and seed
    rows = {line.split(" | ")[1]: line.split(" | ") for line in table(cells).splitlines()[2:]}
    context2 = rows["I(s_t, s_t+1, s_t+2), retrained"]
    assert context2[5:8] == ["+10.0 ± 0.0", "+6.7 ± 3.3", "-"]  # vs its own: 10, 10, 10; vs context 1: 10, 0, 10
    matched = rows["I(s_t, s_t+1, s_t+2), retrained with s_t+2 at its plan level"]
    assert matched[6:8] == ["+10.0 ± 0.0", "+3.3 ± 3.3"]  # vs context 1: 10, 10, 10; vs context 2: 0, 10, 0
    assert rows["I(s_t, s_t+1, s_t+2), retrained, draw 2"][6:8] == ["+10.0 ± 5.8", "-"]  # vs its draw's control: 10, 0, 20
    assert rows["I(s_t, s_t+1), retrained 4x longer (160k steps)"][6] == "+3.3 ± 3.3"  # vs the 40k control: 10, 0, 0
    denoised = rows["I(s_t, s_t+1, s_t+2), retrained, draw 2, on the denoised plan"]
    assert denoised[6:8] == ["+20.0 ± 11.5", "+10.0 ± 10.0"]  # vs its draw's control: 40, 0, 20; vs on the plan: 30, 0, 0
    from inverse_context_table import plot

    assert plot(cells, tmp_path / "plot.png").stat().st_size > 0
