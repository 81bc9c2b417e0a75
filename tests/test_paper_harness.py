"""The paper reproduction harness (benchmarks/paper): cells, resume, calibration, rendering."""
import copy
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import torchrl_tdp.zoo

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks" / "paper"))

import harness  # noqa: E402
import render  # noqa: E402

PLANNER_TINY = (
    "profile.horizon=8", "profile.num_steps=8", "profile.dim=8", "profile.dim_mults=[1,2]",
    "profile.value_hidden=16", "profile.num_candidates=4", "profile.top_m=2", "train.batch_size=4",
    "train.log_every=2", "train.checkpoint_every=3", "train.ema_start=2", "train.ema_every=1",
    "logger.backend=csv", "evaluate.max_steps=12",
)
BASELINE_TINY = ("algo.hidden_sizes=[8,8]", "train.batch_size=8", "train.steps=6", "logger.backend=csv",
                 "evaluate.max_steps=12")


@pytest.fixture()
def protocol(tmp_path, monkeypatch):
    monkeypatch.setattr(harness, "RESULTS", tmp_path / "results")
    monkeypatch.setattr(harness, "RUNS", tmp_path / "runs")
    monkeypatch.setenv(torchrl_tdp.zoo.ZOO_ENV, str(tmp_path / "no-zoo"))  # the committed models are not these tiny ones
    p = copy.deepcopy(harness.load_protocol())
    p["train"]["planner_steps"] = {"default": 4}
    p["evaluate"].update(episodes=2, num_envs=2, baseline_checkpoints=2, baseline_checkpoint_spacing=2)
    p["calibration"]["episodes"] = 2
    p["tables"]["table1"].update(tasks=["hopper_medium"], methods=["data", "bc", "tdp"])
    p["seeds"] = {"default": [0]}
    return p


def test_table_cells_cover_the_protocol(protocol):
    cells = {c.name: c for c in harness.table_cells(harness.load_protocol(), "fig3", ["hopper_medium"])}
    assert len(cells) == 1 + 4 * 5  # the automatic TDP and four methods at five intervals (n <= H = 20)
    longest = max(harness.load_protocol()["tables"]["fig3"]["intervals"])
    assert longest <= harness._profile("cpu")["horizon"] and longest <= harness._profile("cpu_dd")["horizon"] - 1
    assert "diffuser@n=1" not in cells and cells["diffuser"].planner == "diffuser"  # n = 1 is Table 1's Diffuser
    assert cells["diffuser@n=8"].planner == "diffuser_interval"
    assert "planners.diffuser_interval.replan_interval=8" in cells["diffuser@n=8"].overrides
    assert cells["tdp_fixed@n=4"].calibrated is None and cells["tdp"].calibrated == "value"
    fig5 = [c.name for c in harness.table_cells(harness.load_protocol(), "fig5", ["hopper_medium"])]
    assert "tdp" in fig5 and "tdp_value@q=0.95" not in fig5 and len(fig5) == 11  # the main quantile is Table 1's TDP
    assert harness.NO_REPLAN in fig5  # and the control that never replans
    table1 = harness.table_cells(harness.load_protocol(), "table1", ["hopper_medium"])
    assert {c.seed for c in table1} == {0, 1}  # two training seeds on the Hopper rows
    assert {c.seed for c in harness.table_cells(harness.load_protocol(), "table2", ["hopper_medium"])} == {0}
    table4 = [c.name for c in harness.table_cells(harness.load_protocol(), "table4", ["hopper_medium"])]
    assert table4[:2] == ["diffuser", "tdp"] and len(table4) == 2 + 2 * 4 + 4
    # the sweeps run cheapest first (K = 20): WS / TWS level 2 and DDIM stride 10 are 2 calls, level 15 is 15
    assert table4[2:6] == ["warm_start@k=2", "tree_warm_start@k=2", "ddim@stride=10", "ddim@stride=5"]
    assert table4[-2:] == ["warm_start@k=15", "tree_warm_start@k=15"]
    temperature = {c.name: c for c in harness.table_cells(harness.load_protocol(), "temperature", ["hopper_medium"])}
    assert {"bc", "bc_nll", "tdp", "tdp@noise=0.5", "diffuser@noise=0.25"} <= set(temperature)
    cooler = temperature["tdp_unguided@noise=0.5"]  # the planner's own key, so the zoo records the setting
    assert cooler.planner == "unguided" and cooler.overrides == ("planners.unguided.noise_scale=0.5",)
    assert cooler.calibrated == "value"  # the threshold calibrated at noise_scale 1
    sizes = {c.name: c for c in harness.table_cells(harness.load_protocol(), "model_size", ["hopper_medium"])}
    assert sizes["tdp@noise=0.5"].overrides == temperature["tdp@noise=0.5"].overrides  # the temperature table's cells
    wide = sizes["tdp_wide@noise=0.5"]
    assert wide.profile == "cpu_wide" and wide.overrides == ("planners.tdp.noise_scale=0.5",)
    assert wide.dependencies()[0].name == "calibration-cpu_wide-value"  # calibrated on the wide model itself
    assert {c.seed for c in sizes.values()} == {1}  # the table's own seed, not the protocol's first
    assert harness._profile("cpu_wide")["dim"] == 2 * harness._profile("cpu")["dim"]
    assert {k: v for k, v in harness._profile("cpu_wide").items() if k not in ("name", "dim")} == \
        {k: v for k, v in harness._profile("cpu").items() if k not in ("name", "dim")}  # only the width differs
    longer = copy.deepcopy(harness.load_protocol())
    longer["train"]["planner_steps"]["walker2d_medium"] = 90000
    steps = {(c.task, c.algo is None): c.steps for c in harness.table_cells(longer, "table1",
                                                                           ["hopper_medium", "walker2d_medium"])}
    assert steps == {("hopper_medium", True): 40000, ("walker2d_medium", True): 90000,
                     ("hopper_medium", False): None, ("walker2d_medium", False): None}  # baselines: their own steps
    calibration = next(c for c in harness.table_cells(longer, "table1", ["walker2d_medium"]) if c.name == "tdp")
    assert calibration.dependencies()[0].steps == 90000


def test_the_refine_depth_table_calibrates_each_depth_on_its_own_rollouts(protocol):
    cells = {c.name: c for c in harness.table_cells(harness.load_protocol(), "refine_depth", ["hopper_medium"])}
    depth = harness.load_protocol()["tables"]["refine_depth"]["depths"][0]
    renoised = cells[f"tdp_inv@depth={depth}"]
    assert renoised.profile == "cpu_inv" and renoised.overrides == (f"planners.tdp.refine_depth={depth}",)
    calibration = renoised.dependencies()[0]
    assert calibration.name == f"calibration-cpu_inv-value@refine_depth={depth}"
    assert calibration.overrides == renoised.overrides and calibration.calibrate == "value"
    assert cells["tdp_inv"].dependencies()[0].name == "calibration-cpu_inv-value"  # depth 0: Table 1's calibration
    assert cells["tdp_inv"].dependencies()[0].overrides == ()
    assert {c.seed for c in cells.values()} == {1} and "bc_nll" in cells
    runner = harness.Runner(harness.load_protocol(), dry_run=True)
    runner.run([calibration])
    command = runner.commands[-1]
    assert "planners.tdp.threshold=inf" in command and command[-1] == f"planners.tdp.refine_depth={depth}"


def test_a_retrained_inverse_dynamics_cell_calibrates_and_evaluates_on_its_own_model(protocol):
    cells = {c.name: c for c in harness.table_cells(harness.load_protocol(), "table1", ["hopper_medium"], [1])}
    context2, own = cells["tdp_inv_context2"], cells["tdp_inv"]
    assert context2.profile == own.profile == "cpu_inv" and context2.inverse_context == 2 and own.inverse_context is None
    calibration = context2.dependencies()[0]
    assert calibration.name == "calibration-cpu_inv-value@inverse_context=2" and calibration.inverse_context == 2
    runner = harness.Runner(protocol, dry_run=True)
    runner.run([context2])
    assert [Path(c[1]).name for c in runner.commands] == ["train.py", "retrain_inverse.py", "evaluate.py"] * 2
    _, calibrate_retrain, calibrate, _, retrain, evaluate = runner.commands  # a dry run: nothing made, twice
    derived = harness.RUNS / "hopper_medium-cpu_inv-s1-inverse2.pt"
    for make, run in ((calibrate_retrain, calibrate), (retrain, evaluate)):
        assert Path(make[1]).name == "retrain_inverse.py" and make[make.index("--context") + 1] == "2"
        assert make[make.index("--out") + 1] == str(derived)
        assert make[make.index("--checkpoint") + 1] == str(harness.RUNS / "hopper_medium-cpu_inv-s1" / "checkpoint.pt")
        assert f"evaluate.checkpoint={derived}" in run and "profile.inverse_context=2" in run
    assert "planners.tdp.threshold=inf" in calibrate and "seed=100001" in calibrate and "seed=1" in evaluate
    from torchrl_tdp.checkpoint import save_checkpoint

    for step, retrained in ((context2.steps, []), (context2.steps - 1, ["retrain_inverse.py"])):  # kept; made again
        bundle = {"step": step, "config": {}, "obs_dim": 11, "action_dim": 3, "models": {}, "normalizers": {}}
        save_checkpoint(derived, bundle)
        runner = harness.Runner(protocol, dry_run=True)
        runner._planner(context2)
        assert [Path(c[1]).name for c in runner.commands] == ["train.py", *retrained, "evaluate.py"]


def test_a_baseline_cell_averaged_over_other_checkpoints_is_stale(protocol):
    bc = next(c for c in harness.table_cells(protocol, "table1") if c.name == "bc")
    assert bc.checkpoints == 2 and bc.steps is None
    assert harness.stale(bc, {"result": {"checkpoint_step": 6}}) == \
        "averaged 1 checkpoint(s) (the protocol averages 2)"  # a result from before the averaging
    assert harness.stale(bc, {"result": {"checkpoint_step": 6, "checkpoints": [4, 6]}}) is None
    tdp = next(c for c in harness.table_cells(protocol, "table1") if c.name == "tdp")
    assert tdp.checkpoints is None and "model of 3 steps" in harness.stale(tdp, {"result": {"checkpoint_step": 3}})


def test_table1s_delta_vs_bc_pairs_with_the_higher_scoring_bc(protocol):
    protocol["tables"]["table1"]["methods"] = ["bc", "bc_nll", "tdp"]
    protocol["seeds"]["hopper_medium"] = [0, 1]
    for method, seed, returns in [("bc", 0, [10.0, 20.0]), ("bc_nll", 0, [30.0, 50.0]), ("tdp", 0, [40.0, 70.0]),
                                  ("bc_nll", 1, [60.0, 60.0])]:
        cell = harness.method_cell(protocol, "hopper_medium", seed, method)
        harness.write_json_atomic(cell.path, {"result": {
            "returns": returns, "ref_scores": [0.0, 100.0], "checkpoint_step": cell.steps or 20000,
            "checkpoints": list(range(cell.checkpoints or 1))}})
    text = render.render_table1(protocol)
    assert "Δ vs BC: against BC (torchrl BCLoss, likelihood), the higher-scoring BC here." in text
    assert "| BC (torchrl BCLoss, MSE), 20k steps |" in text and "| TDP |" in text  # a baseline row names its steps
    rows = [line.split("|") for line in text.splitlines() if line.startswith("| ")]
    rows = [[re.sub(r", \d+k? steps$", "", row[1].strip()), *row[2:]] for row in rows]
    delta = {row[0]: row[4].strip() for row in rows}
    assert delta["TDP"] == "+15.0 ± 5.0" and delta["BC (torchrl BCLoss, MSE)"] == "-25.0 ± 5.0"
    assert delta["BC (torchrl BCLoss, likelihood)"] == "-"
    by_seed = {row[0]: row[2].strip() for row in rows}
    assert by_seed["BC (torchrl BCLoss, likelihood)"] == "40.0 / 60.0" and by_seed["TDP"] == "-"  # one seed: no split


def test_model_size_pairs_the_wide_model_with_the_cpu_model_and_the_likelihood_bc(protocol):
    for method, returns in [("bc_nll", [50.0, 70.0]), ("tdp", [40.0, 60.0]), ("tdp_wide", [45.0, 75.0])]:
        cell = harness.method_cell(protocol, "hopper_medium", 1, method)
        harness.write_json_atomic(cell.path, {"result": {
            "returns": returns, "ref_scores": [0.0, 100.0], "checkpoint_step": cell.steps or 20000,
            "checkpoints": list(range(cell.checkpoints or 1))}})
    rows = [line.split("|")[1:-1] for line in render.render_model_size(protocol, ["hopper_medium"]).splitlines()
            if line.startswith("| hopper_medium")]
    tdp = next(r for r in rows if r[1].strip() == "TDP" and r[2].strip() == "1")
    assert [x.strip() for x in tdp[3:]] == ["50.0 ± 10.0", "60.0 ± 15.0", "+10.0 ± 5.0", "+0.0 ± 5.0"]
    cooler = next(r for r in rows if r[1].strip() == "TDP" and r[2].strip() == "0.5")
    assert cooler[3].strip() == cooler[4].strip() == "not run"


def test_the_refine_depth_table_pairs_each_depth_with_depth_0_and_the_likelihood_bc(protocol):
    protocol["tables"]["refine_depth"].update(depths=[4], methods=["tdp_inv"])
    for name, method, returns in [("bc_nll", "bc_nll", [50.0, 70.0]), ("tdp_inv", "tdp_inv", [40.0, 60.0]),
                                  ("tdp_inv@depth=4", "tdp_inv", [45.0, 75.0])]:
        cell = harness.method_cell(protocol, "hopper_medium", 1, method, name)
        harness.write_json_atomic(cell.path, {"result": {
            "returns": returns, "ref_scores": [0.0, 100.0], "checkpoint_step": cell.steps or 20000,
            "denoise_steps_per_decision": 7.0, "checkpoints": list(range(cell.checkpoints or 1))}})
    rows = {r[3].strip(): [x.strip() for x in r[4:]] for r in
            (line.split("|") for line in render.render_refine_depth(protocol, ["hopper_medium"]).splitlines()
             if line.startswith("| hopper_medium | TDP_Inv"))}
    assert rows["0"][:3] == ["50.0 ± 10.0", "-", "-10.0 ± 0.0"]
    assert rows["4"][:4] == ["60.0 ± 15.0", "+10.0 ± 5.0", "+0.0 ± 5.0", "7.00"]


def test_a_table_runs_resumes_and_renders(protocol, hopper_data, tmp_path):
    runner = harness.Runner(protocol, planner_overrides=PLANNER_TINY, baseline_overrides=BASELINE_TINY)
    cells = harness.table_cells(protocol, "table1")
    assert runner.run(cells) == (3, 0, 0)
    calibration = harness.read_cell(harness.calibration_cell("hopper_medium", 0, "cpu", "value"))
    tdp = harness.read_cell(cells[-1])
    threshold = calibration["result"]["criterion_quantiles"]["q95"]
    assert f"planners.tdp.threshold={threshold}" in tdp["commands"][-1]  # the calibrated threshold, not the task's
    assert "seed=100000" in calibration["commands"][-1] and "seed=0" in tdp["commands"][-1]
    assert tdp["result"]["episodes"] == 2 and tdp["result"]["checkpoint_step"] == 4 and tdp["commit"]
    assert harness.read_cell(cells[0])["result"]["episodes"] >= 1  # the dataset's own episodes
    assert harness.read_cell(cells[1])["result"]["checkpoints"] == [4, 6]  # BC: its last 2 actors, 2 steps apart
    sweep = next(c for c in harness.table_cells(protocol, "fig3") if c.name == "tdp_fixed@n=2")
    assert runner.run([sweep]) == (1, 0, 0)  # a sweep point's name ('@', '=') makes a valid hydra override
    assert harness.read_cell(sweep)["result"]["replan_interval"] <= 2
    never = next(c for c in harness.table_cells(protocol, "fig5") if c.name == harness.NO_REPLAN)
    assert runner.run([never]) == (1, 0, 0)
    result = harness.read_cell(never)["result"]
    assert result["replan_interval"] == result["episode_length_mean"]  # one plan per episode, only refined
    row = next(line for line in render.render_fig5(protocol).splitlines() if line.startswith("| hopper_medium | value"))
    never_col, delta_col = [c.strip() for c in row.strip(" |").split("|")][-2:]
    assert never_col.startswith(f"{result['score_mean']:.1f} ± ") and "±" in delta_col  # paired with Table 1's TDP
    # a second run finds every cell done and runs nothing
    again = harness.Runner(protocol, planner_overrides=PLANNER_TINY, baseline_overrides=BASELINE_TINY)
    assert again.run(cells) == (0, 0, 0) and again.commands == []
    shorter = {**protocol, "train": {**protocol["train"], "planner_steps": {"default": 3}}}
    with pytest.raises(ValueError, match="trained for 4 steps, more than the protocol's 3"):
        harness.Runner(shorter, planner_overrides=PLANNER_TINY).run(harness.table_cells(shorter, "table1")[-1:])
    text = render.render_table1(protocol)
    row = next(line for line in text.splitlines() if line.startswith("| TDP |"))
    assert f"{tdp['result']['score_mean']:.1f} ± " in row and row.rstrip().endswith("| 74.0 |")  # the paper's beside ours
    assert (harness.RESULTS / "table1.png").stat().st_size > 0 and "![Table 1](table1.png)" in text
    _check_zoo_export(protocol, tmp_path / "zoo", tdp)


def _check_zoo_export(protocol, zoo_dir, tdp):
    """The model behind the cells goes to the zoo slimmed, verified, and acting as the original."""
    import torch
    from tensordict import TensorDict

    from torchrl_tdp.loading import load_planner
    from torchrl_tdp.zoo import check_zoo, read_manifest, zoo_checkpoint

    assert harness.update_zoo(protocol, zoo_dir) == ["hopper_medium-cpu-s0"]
    entry = read_manifest(zoo_dir)["models"]["hopper_medium-cpu-s0"]
    assert entry["scores"]["tdp"]["score_mean"] == round(tdp["result"]["score_mean"], 2)
    assert entry["steps"] == 4 and entry["dataset_id"] == "minari:tdp/hopper/medium-v0" and entry["seed"] == 0
    original = harness.RUNS / "hopper_medium-cpu-s0" / "checkpoint.pt"
    slim = zoo_checkpoint("hopper_medium-cpu-s0", zoo_dir)
    assert check_zoo(zoo_dir) == [] and slim.stat().st_size < original.stat().st_size / 2
    written = slim.stat().st_mtime_ns
    harness.update_zoo(protocol, zoo_dir)  # the same weights again: the file is kept as it is
    assert slim.stat().st_mtime_ns == written and check_zoo(zoo_dir) == []
    actions = []
    for path in (original, slim):
        planner = load_planner(path, "tdp")
        td = TensorDict({"observation": torch.ones(1, 11), "is_init": torch.ones(1, 1, dtype=torch.bool),
                         "previous_reward": torch.zeros(1, 1)}, [1])
        torch.manual_seed(0)
        actions.append(planner(td)["action"])
    torch.testing.assert_close(actions[0], actions[1])  # the zoo keeps the EMA weights the original acts with
    # tdp-evaluate runs the zoo model's cell without the recipes: the same episodes as the cell
    from torchrl_tdp.cli import evaluate_model as tdp_evaluate

    again = tdp_evaluate(["hopper_medium-cpu-s0", "--cell", "tdp", "--zoo", str(zoo_dir), "--episodes", "2",
                          "--num-envs", "2", "--max-steps", "12"])
    assert again["returns"] == pytest.approx(tdp["result"]["returns"])
    # a fresh clone (no run dir) evaluates the zoo's model instead of retraining it: the same episodes
    shutil.rmtree(harness.RUNS / "hopper_medium-cpu-s0")
    cell = harness.table_cells(protocol, "table1")[-1]
    cell.path.unlink()
    runner = harness.Runner(protocol, planner_overrides=PLANNER_TINY, zoo_dir=zoo_dir)
    assert runner.run([cell]) == (1, 0, 0)
    assert [Path(c[1]).name for c in runner.commands] == ["evaluate.py"]  # nothing trained
    assert f"evaluate.checkpoint={slim}" in runner.commands[0]
    assert harness.read_cell(cell)["result"]["returns"] == pytest.approx(tdp["result"]["returns"])
    assert harness.update_zoo(protocol, zoo_dir) == ["hopper_medium-cpu-s0"]  # its scores, from the zoo's copy
    assert slim.stat().st_mtime_ns == written and check_zoo(zoo_dir) == []
    protocol = {**protocol, "train": {**protocol["train"], "planner_steps": {"default": 5}}}  # trained longer now
    longer = harness.table_cells(protocol, "table1")[-1]
    assert harness.zoo_model("hopper_medium-cpu-s0", zoo_dir) == (slim, 4)  # the zoo's copy is too short
    assert harness.read_cell(longer) is None and longer.path.exists()  # the 4-step cell is stale: not shown
    row = next(line for line in render.render_table1(protocol).splitlines() if line.startswith("| TDP |"))
    assert row.startswith(f"| TDP | {render.NOT_RUN} |")
    dry = harness.Runner(protocol, planner_overrides=PLANNER_TINY, zoo_dir=zoo_dir, dry_run=True)
    assert dry.run([longer]) == (1, 0, 0)  # but replaced: the model is trained to 5 steps and evaluated again,
    assert [Path(c[1]).name for c in dry.commands] == ["train.py", "evaluate.py"] * 2  # its stale calibration too
    assert "train.steps=5" in dry.commands[0]
    assert f"train.init_from={slim}" in dry.commands[0]  # trained on from the zoo's 4 steps, not from scratch
    assert harness.zoo_model("hopper_medium-cpu-s2", zoo_dir) is None
    data = bytearray(slim.read_bytes())
    data[len(data) // 2] ^= 0xFF
    slim.write_bytes(bytes(data))
    assert any("sha256" in problem for problem in check_zoo(zoo_dir))
    with pytest.raises(ValueError, match="sha256"):
        zoo_checkpoint("hopper_medium-cpu-s0", zoo_dir)


def test_a_lock_file_no_process_holds_is_taken_whatever_pid_it_names(protocol, hopper_data):
    import os

    cell = harness.table_cells(protocol, "table1")[0]  # the dataset row: no subprocess
    lock = cell.path.with_name(cell.path.name + ".lock")
    lock.parent.mkdir(parents=True)
    lock.write_text(str(os.getppid()))  # a live but unrelated process's pid, left by a killed run
    assert harness.Runner(protocol).run([cell]) == (1, 0, 0)
    assert json.loads(cell.path.read_text())["result"]["episodes"] >= 1


def test_a_cell_another_live_process_holds_is_skipped(protocol):
    cell = harness.table_cells(protocol, "table1")[0]
    lock = cell.path.with_name(cell.path.name + ".lock")
    lock.parent.mkdir(parents=True)
    holder = subprocess.Popen([sys.executable, "-c", "import sys; from filelock import FileLock; "
                               f"held = FileLock({str(lock)!r}); held.acquire(); print('held', flush=True); sys.stdin.read()"],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        assert harness.Runner(protocol).run([cell]) == (0, 1, 0)
        assert not cell.path.exists()
    finally:
        holder.communicate("")


def test_paired_differences_pool_seeds_on_shared_episodes():
    a, b = harness.Pooled(), harness.Pooled()
    for seed, (ra, rb) in enumerate([([10, 20, 30], [8, 20, 25]), ([5, 5], [1, 3])]):
        a.add(seed, {"returns": ra})
        b.add(seed, {"returns": rb})
    mean, se = harness.paired(a, b)
    assert mean == pytest.approx((2 + 0 + 5 + 4 + 2) / 5)
    assert a.mean_se()[2] == 5


def test_methods_select_a_sweep_or_one_of_its_points_and_unknown_names_are_refused(capsys):
    import run

    cells = harness.table_cells(harness.load_protocol(), "fig3", ["hopper_medium"])
    assert [c.name for c in harness.select_methods(cells, ["diffuser@n=16", "tdp_fixed"])] == [
        "diffuser@n=16", *(f"tdp_fixed@n={n}" for n in [1, 2, 4, 8, 16])]
    planner_first = harness.select_methods(harness.table_cells(harness.load_protocol(), "table1", ["hopper_medium"], [0]),
                                           ["tdp", "bc", "tdp"])
    assert [c.name for c in planner_first] == ["tdp", "bc"]  # as named, not in the table's baselines-first order
    with pytest.raises(SystemExit):
        run.main(["fig3", "--methods", "diffuser@n=32", "--dry-run"])
    assert "name no cell" in capsys.readouterr().err


def test_run_py_replaces_a_stale_cell(monkeypatch, tmp_path, capsys):
    import run

    monkeypatch.setattr(harness, "RESULTS", tmp_path / "results")
    monkeypatch.setattr(harness, "RUNS", tmp_path / "runs")
    bc = harness.method_cell(harness.load_protocol(), "hopper_medium", 0, "bc")
    harness.write_json_atomic(bc.path, {"result": {"checkpoint_step": 50000, "returns": [1.0]}})  # one checkpoint
    run.main(["table1", "--tasks", "hopper_medium", "--seeds", "0", "--methods", "bc", "--dry-run"])
    out = capsys.readouterr().out
    assert "0 of 1 cells done" in out and "replacing its result, averaged 1 checkpoint(s)" in out
    assert "evaluate.checkpoints=5" in out


def test_the_harness_finds_the_datasets_where_make_keeps_them(monkeypatch, tmp_path):
    """Without MINARI_DATASETS_PATH a direct ``run.py`` call would look in ~/.minari and make
    every dataset again (15 min each); it uses the repo's .minari/, as the Makefile does."""
    import os

    import run

    monkeypatch.setattr(harness, "RESULTS", tmp_path / "results")  # renders an empty table there
    monkeypatch.delenv("MINARI_DATASETS_PATH", raising=False)
    run.main(["table2", "--render-only"])
    assert os.environ["MINARI_DATASETS_PATH"] == str(ROOT / ".minari")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    run.main(["table2", "--render-only"])
    assert os.environ["MINARI_DATASETS_PATH"] == str(tmp_path)  # a path the user set is kept


def test_the_dataset_row_over_training_seeds_is_the_datasets_own_score():
    data = {"episodes": 490, "return_mean": 1416.7, "return_se": 18.7, "score_mean": 44.2, "score_se": 0.6,
            "fingerprint": "f6723e36a6845da6"}
    p = harness.Pooled()
    p.add(0, data)
    p.add(1, dict(data))
    assert p.mean_se() == (44.2, 0.6, 490)
    p.add(2, dict(data, fingerprint="0000000000000000"))
    with pytest.raises(ValueError, match="different datasets"):
        p.mean_se()


def test_table4_takes_the_cheapest_point_that_keeps_95_percent():
    def pooled(score, latency):
        p = harness.Pooled()
        p.add(0, {"returns": [score, score], "decision_latency_mean_s": latency})
        return p

    points = [(2, pooled(90, 0.1)), (5, pooled(96, 0.2)), (10, pooled(99, 0.4))]
    assert render._minimal_runtime(points, 95.0) == "0.2000"
    assert render._minimal_runtime(points[:1], 95.0) == "-"
    assert render._minimal_runtime([points[0], (5, None)], 95.0) == "not run"
    assert render._minimal_runtime([(2, None), *points[1:]], 95.0) == "<= 0.2000 (cheaper points not run)"
    assert render._minimal_runtime([*points[:2], (10, None)], 95.0) == "0.2000"  # decided without the dearest


def test_a_failing_cell_is_reported_and_the_run_goes_on(protocol, hopper_data):
    bad = harness.method_cell(protocol, "hopper_medium", 0, "iql")
    data = harness.table_cells(protocol, "table1")[0]
    runner = harness.Runner(protocol, baseline_overrides=("algo.expectile=5",))  # refused by the recipe
    assert runner.run([bad, data]) == (1, 0, 1)
    assert not bad.path.exists() and data.path.exists()


def test_a_table4_sweep_stops_at_its_cheapest_point_that_keeps_95_percent(protocol):
    def write(name, score):
        harness.write_json_atomic(harness.method_cell(protocol, "hopper_medium", 0, "diffuser", name).path,
                                  {"result": {"score_mean": score, "checkpoint_step": 4}})

    assert harness.sweep_calls(protocol, "ddim@stride=4") == 5 and harness.sweep_calls(protocol, "warm_start@k=10") == 10
    assert harness.sweep_calls(protocol, "tdp_fixed@n=4") is None
    cells = {c.name: c for c in harness.table_cells(protocol, "table4", ["hopper_medium"])}
    assert harness.decided_without(protocol, cells["warm_start@k=10"]) is None  # no Diffuser score yet
    write("diffuser", 50.0)
    write("warm_start@k=2", 40.0)  # below 95 %: the sweep goes on
    assert harness.decided_without(protocol, cells["warm_start@k=5"]) is None
    write("warm_start@k=5", 48.0)  # keeps 95 % (47.5): the dearer points are not needed, other methods still are
    assert "warm_start@k=5" in harness.decided_without(protocol, cells["warm_start@k=10"])
    assert harness.decided_without(protocol, cells["warm_start@k=15"]) is not None
    assert harness.decided_without(protocol, cells["tree_warm_start@k=10"]) is None
    assert harness.decided_without(protocol, cells["ddim@stride=2"]) is None
    runner = harness.Runner(protocol, dry_run=True)
    runner.run([cells["warm_start@k=10"], cells["warm_start@k=15"]])
    assert runner.commands == []  # passed over, not computed


@pytest.mark.filterwarnings("error:No artists with labels")  # a panel without labelled lines gets no legend
def test_log_axis_figures_draw_a_single_point_and_a_reference_line_alone(tmp_path):
    def draw(ax, task):  # Fig. 5 with one threshold run; Fig. 3 with only TDP's dashed line
        if task == "one_point":
            ax.errorbar([0.037], [79.1], yerr=[8.1])
        elif task == "line_only":
            ax.axhline(58.2, linestyle="--")

    path = render._figure(tmp_path / "fig.png", ["one_point", "line_only", "empty"], draw, "ratio", "log")
    assert path.stat().st_size > 0


def test_a_sweep_figure_labels_its_x_values_on_every_panel_alike(tmp_path, monkeypatch):
    import matplotlib.pyplot as plt

    panels = []
    monkeypatch.setattr(plt.Figure, "savefig", lambda fig, *a, **k: panels.extend(fig.axes))

    def draw(ax, task):
        if task == "two_points":
            ax.errorbar([1, 2], [51.0, 58.9], yerr=[11.6, 7.3], label="Diffuser")

    render._figure(tmp_path / "fig.png", ["two_points", "empty"], draw, "n", "log", xticks=[1, 2, 4, 8, 16, 32])
    assert len(panels) == 2
    for ax in panels:  # the whole sweep's range, with n itself as the labels, even where only n = 1, 2 ran
        assert [t.get_text() for t in ax.get_xticklabels()] == ["1", "2", "4", "8", "16", "32"]
        assert ax.get_xlim()[0] < 1 and ax.get_xlim()[1] > 32


def test_a_cells_commit_is_dirty_for_changed_code_not_for_rendered_results(tmp_path, monkeypatch):
    import subprocess

    def git(*args):
        subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args], cwd=tmp_path, check=True,
                       capture_output=True)

    (tmp_path / "results").mkdir()
    (tmp_path / "code.py").write_text("a = 1\n")
    (tmp_path / "results" / "table1.md").write_text("| a |\n")
    git("init", "-q")
    git("add", ".")
    git("commit", "-qm", "first")
    monkeypatch.setattr(harness, "ROOT", tmp_path)
    monkeypatch.setattr(harness, "RESULTS", tmp_path / "results")
    (tmp_path / "results" / "table1.md").write_text("| a | b |\n")  # another run rendered its table
    assert not harness.commit().endswith("+dirty")
    (tmp_path / "code.py").write_text("a = 2\n")
    assert harness.commit().endswith("+dirty")


def test_table1_marks_a_baseline_trained_on_another_generation_of_the_dataset(protocol):
    protocol["seeds"]["hopper_medium"] = [0, 1]
    data = harness.method_cell(protocol, "hopper_medium", 0, "data")
    harness.write_json_atomic(data.path, {"result": {"episodes": 3, "return_mean": 1.0, "return_se": 0.1,
                                                     "score_mean": 40.0, "score_se": 1.0, "fingerprint": "aaaa"}})
    for seed, fingerprint in [(0, "aaaa"), (1, "bbbb")]:
        cell = harness.method_cell(protocol, "hopper_medium", seed, "bc")
        harness.write_json_atomic(cell.path, {"result": {
            "returns": [10.0, 20.0], "ref_scores": [0.0, 100.0], "checkpoints": [4, 6], "dataset_fingerprint": fingerprint}})
    tdp = harness.method_cell(protocol, "hopper_medium", 0, "tdp")
    harness.write_json_atomic(tdp.path, {"result": {"returns": [30.0, 40.0], "ref_scores": [0.0, 100.0],
                                                    "checkpoint_step": tdp.steps}})
    text = render.render_table1(protocol)
    names = [line.split("|")[1].strip() for line in text.splitlines() if line.startswith("| ")]
    assert "BC (torchrl BCLoss, MSE) ‡" in names and "TDP" in names  # a planner records no data: not flagged
    assert "BC (torchrl BCLoss, MSE) seed 1 on `bbbb`" in text and "fingerprint `aaaa`" in text


def test_a_baseline_method_with_overrides_trains_in_its_own_run_dir(protocol):
    cells = {c.name: c for c in harness.table_cells(harness.load_protocol(), "table1", ["hopper_medium"]) if c.seed == 0}
    per_state, cql = cells["cql_per_state"], cells["cql"]
    assert per_state.algo == cql.algo == "cql" and per_state.overrides == ("algo.penalty=per_state",)
    runner = harness.Runner(protocol, dry_run=True, baseline_overrides=("logger.backend=csv",))
    (_, [command]), (_, [plain]) = runner._baseline(per_state), runner._baseline(cql)
    assert "/baselines/hopper_medium-cql_per_state-s0 " in command  # its run dir named by the method
    assert command.endswith("algo.penalty=per_state logger.backend=csv") and "algo.penalty" not in plain
    assert "hopper_medium-cql-s0" in plain


def test_a_planner_method_with_its_own_entry_config_trains_and_evaluates_with_it(protocol):
    cells = {c.name: c for c in harness.table_cells(harness.load_protocol(), "fig3", ["hopper_medium"])}
    dd_ref, dd = cells["dd_ref@n=4"], cells["dd@n=4"]
    assert dd_ref.config == "dd_ref" and dd.config == "config" and dd_ref.profile == "cpu_dd_ref"
    runner = harness.Runner(harness.load_protocol(), dry_run=True)
    _, (train, evaluate) = runner._planner(dd_ref)
    for command in (train, evaluate):  # the model is trained and evaluated by the same entry config
        assert " --config-name dd_ref task=hopper_medium profile=cpu_dd_ref " in command
    assert "planners.dd.replan_interval=4" in evaluate and "--config-name" not in runner._planner(dd)[1][-1]


def test_the_dataset_cell_is_the_mean_and_standard_error_of_the_datasets_own_episodes(maze_data):
    from torchrl_tdp.data import load_offline_data

    result = harness.dataset_result("pointmaze_umaze", seed=0, episodes=2, num_envs=2)
    data = load_offline_data("minari:tdp/pointmaze/umaze-dense-v0")
    scores = data.normalized_score(data.episode_returns().numpy())
    assert result["episodes"] == 4 and result["fingerprint"] == data.fingerprint()
    assert result["score_mean"] == pytest.approx(scores.mean())
    assert result["score_se"] == pytest.approx(scores.std(ddof=1) / 2.0) and result["score_se"] > 0


def test_a_dataset_whose_episodes_outrun_the_evaluations_is_scored_by_its_behaviour(tmp_path, monkeypatch, protocol):
    from torchrl_tdp.data import load_offline_data
    from torchrl_tdp.data.generate import generate_pointmaze

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    generate_pointmaze("umaze", total_steps=800, episode_steps=400, ref_episodes=1, progress=False)
    result = harness.dataset_result("pointmaze_umaze", seed=0, episodes=3, num_envs=2)  # its evaluation runs 300 steps
    assert (result["episode_steps"], result["eval_episode_steps"]) == (400, 300)
    assert "400 steps, the evaluation's 300" in result["not_comparable"]
    assert "action noise 0.1" in result["behaviour"] and len(result["returns"]) == 3  # 2 rounds: 2 envs, then 1
    low, high = result["ref_scores"]
    scores = 100 * (np.asarray(result["returns"]) - low) / (high - low)
    assert result["score_mean"] == pytest.approx(scores.mean()) and result["score_mean"] > 50  # the controller's score
    data = load_offline_data("minari:tdp/pointmaze/umaze-dense-v0")
    assert result["return_mean"] == pytest.approx(data.episode_returns().mean().item())  # still the data's own
    again = harness.dataset_result("pointmaze_umaze", seed=0, episodes=3, num_envs=2)
    assert again["returns"] == result["returns"]  # the evaluation seeds fix the start states and the noise
    cell = harness.method_cell(protocol, "pointmaze_umaze", 0, "data")
    harness.write_json_atomic(cell.path, {"result": result})
    table = render.render_table1(protocol, ["pointmaze_umaze"])
    row = f"| {render.BEHAVIOUR_NAME} | {result['score_mean']:.1f} ± {result['score_se']:.1f} ¶ |"
    assert row in table
    assert f"¶ The dataset's own return, {result['return_mean']:.1f}, has no score: its episodes run" in table
    assert "The row is the behaviour instead: the data's waypoint controller" in table


def test_fig3_draws_each_method_in_one_colour_in_every_panel(protocol, monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = ["hopper_medium", "hopper_medium_replay"]
    diffuser, tdp_fixed = harness.fig3_name("diffuser", 1), harness.fig3_name("tdp_fixed", 1)
    wanted = {("hopper_medium", diffuser), ("hopper_medium", tdp_fixed), ("hopper_medium_replay", tdp_fixed)}
    for cell in harness.table_cells(protocol, "fig3", tasks):
        if (cell.task, cell.name) in wanted:
            harness.write_json_atomic(cell.path, {"result": {"returns": [10.0, 20.0], "ref_scores": [0.0, 100.0],
                                                             "checkpoint_step": cell.steps}})
    drawn = {}

    def figure(path, tasks, draw, *args, **kwargs):
        for task in tasks:
            drawn[task] = plt.figure().add_subplot()
            draw(drawn[task], task)
        return path

    monkeypatch.setattr(render, "_figure", figure)
    render.render_fig3(protocol, tasks)
    colours = {task: {c.get_label(): c.lines[0].get_color() for c in ax.containers} for task, ax in drawn.items()}
    assert set(colours["hopper_medium"]) == {"Diffuser", "TDP fixed n"} and set(colours["hopper_medium_replay"]) == {"TDP fixed n"}
    assert colours["hopper_medium_replay"]["TDP fixed n"] == colours["hopper_medium"]["TDP fixed n"]
    assert colours["hopper_medium"]["Diffuser"] != colours["hopper_medium"]["TDP fixed n"]
    plt.close("all")
