import importlib
import json
import math
import re
import shutil
import sys
import warnings
from pathlib import Path

import pytest
import torch

from llearn_torchrl.trainers.identification import estimate_scales

ROOT = Path(__file__).resolve().parents[1]


def _script(monkeypatch, name: str, *args: str):
    """``python benchmarks/NAME.py ARGS`` in this process (no new interpreter's imports): its module's ``main``."""
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    monkeypatch.chdir(ROOT)
    monkeypatch.setattr(sys, "argv", [str(ROOT / "benchmarks" / f"{name}.py"), *args])
    importlib.import_module(name).main()


def _forbid_select_setting_runs(monkeypatch):
    """benchmarks/select_setting.py with its training runs replaced by a failure: every figure must come from the
    runs the test wrote or from a ratio of 1 by construction."""
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))

    def no_run(*args, **kwargs):
        raise AssertionError(f"no run was needed: {args}")

    monkeypatch.setattr(importlib.import_module("select_setting"), "run_training", no_run)


def _validation_runs(folder, env: str, seed: int, rmses: dict) -> None:
    """Finished selection runs as select_setting.py reads them: ``{env}-{label}-s{seed}/eval.json`` with each
    label's validation RMSE."""
    for label, rmse in rmses.items():
        run = folder / f"{env}-{label}-s{seed}"
        run.mkdir()
        (run / "eval.json").write_text(json.dumps({"validation": {"rmse": rmse}}))


def test_quick_table_renders_into_a_runs_folder_not_yet_made(tmp_path, monkeypatch, capsys):
    runs = tmp_path / "not" / "made"
    _script(monkeypatch, "tables", "--env", "crazyflie", "--quick", "--render-only", "--runs", str(runs))
    table = (runs / "table.md").read_text()
    assert "QUICK MODE" in table and capsys.readouterr().out.strip() == table.strip()
    assert "| PID (DE) | step | - | 0/1 (one seed) | not run yet | not run yet | not run yet | 0.098 / 2.195 / - |" in table
    assert "| SAC (TorchRL) | sine | 2000 | 0/1 (one seed) | not run yet |" in table


def test_gain_grid_quick_prints_its_table(monkeypatch, capsys):
    _script(monkeypatch, "gains", "--quick")  # its runs set threads=1 themselves
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| 25 |")]
    assert [row.split(" | ")[1] for row in rows] == ["0.0002", "0.0003"]
    assert all(0.03 < float(row.split(" | ")[3].strip("*")) < 0.1 for row in rows), rows  # step RMSE of a stable loop


def _fake_run(runs: Path, key: str, rmse: float, rollout: bool) -> None:
    algo, traj, frames, seed = key.rsplit("-", 3)
    (runs / key).mkdir(parents=True)
    (runs / key / "eval.json").write_text(json.dumps({"env": "arm2dof", "trajectory": traj, "algo": algo,
                                                      "seed": int(seed[1:]), "rmse": rmse, "itae": 10 * rmse,
                                                      "train_time_s": 1.0}))
    if rollout:
        t = torch.linspace(0, 1, 50).unsqueeze(-1)
        torch.save({"next": {"q": torch.sin(t).expand(50, 2) + rmse, "q_ref": torch.sin(t).expand(50, 2), "time": t}},
                   runs / key / "rollout.pt")


def test_table_keeps_recorded_runs_and_rollouts_when_the_run_directories_are_gone(tmp_path, monkeypatch, capsys):
    """A fresh checkout has no benchmarks/runs: rendering it must not wipe the rows and curves recorded before."""
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    import _report
    import tables

    monkeypatch.setattr(_report, "RESULTS_DIR", tmp_path / "results")
    monkeypatch.setattr(_report, "RESULTS_MD", tmp_path / "docs" / "results.md")
    (tmp_path / "docs").mkdir()
    rows, runs = tables.TABLES["arm2dof"]["rows"], tmp_path / "runs"
    _fake_run(runs, "oracle-sine-na-s0", 0.001, rollout=True)
    _fake_run(runs, "llearn-sine-10000-s0", 0.002, rollout=True)
    _fake_run(runs, "sac-sine-10000-s0", 0.2, rollout=True)
    tables.render("arm2dof", runs, rows, quick=False)
    figure = tmp_path / "docs" / "overlay_arm2dof_sine.png"
    first = (tmp_path / "docs" / "results.md").read_text()
    assert figure.exists() and sorted(p.name for p in (tmp_path / "results" / "rollouts" / "arm2dof").iterdir()) == [
        "llearn-sine-10000-s0.pt", "oracle-sine-na-s0.pt", "sac-sine-10000-s0.pt"]

    shutil.rmtree(runs)  # a fresh clone: only what is committed is left
    _fake_run(runs, "llearn-sine-10000-s1", 0.004, rollout=False)
    tables.render("arm2dof", runs, rows, quick=False)
    page = (tmp_path / "docs" / "results.md").read_text()
    assert "| **L-Learning** | sine | 10000 | 2/3 | 0.003 ± 0.0014 |" in page  # recorded seed 0 + the new seed 1
    assert "| SAC (TorchRL) | sine | 10000 | 1/3 | 0.2 |" in page and "| SAC (TorchRL) | sine | 10000 | 1/3 | 0.2 |" in first
    assert "not reached within 10000 samples (L-Learning 0.003)" in page
    assert "overlay_arm2dof_sine.png" in page

    drawn = figure.stat().st_mtime_ns
    _fake_run(runs, "pid-sine-na-s0", 0.01, rollout=False)  # a finished method whose curve is not at hand
    tables.render("arm2dof", runs, rows, quick=False)
    assert figure.stat().st_mtime_ns == drawn, "redrawing would have dropped PID from the figure"
    assert "no seed-0 rollout at hand for ['pid']" in capsys.readouterr().err

    # --only-missing finishes the table on this checkout: the recorded runs are not run again
    todo = tables._todo(rows, 10_000, ["llearn", "oracle"], tables._recorded("arm2dof"))
    assert ("llearn", "sine", 10_000, 0) not in todo and ("llearn", "sine", 10_000, 1) not in todo
    assert ("llearn", "sine", 10_000, 2) in todo and ("oracle", "quintic", None, 0) in todo
    assert ("oracle", "sine", None, 0) not in todo and len(todo) == 5  # llearn sine s2, quintic s0-2, oracle quintic


def _peer_run(folder: Path, key: str, budget: int, seed: int, samples: int, rmse: dict, **extra) -> None:
    test = {ref: {"rmse": v, "itae": 10 * v, "diverged": not math.isfinite(v)} for ref, v in rmse.items()}
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{key}-{budget}-s{seed}.json").write_text(json.dumps(
        {"env": "arm2dof", "seed": seed, "samples": samples, "test": test, "test_trajectories": list(rmse), **extra}))


def test_peer_tables_say_which_rows_fitted_on_their_validation_rollouts(monkeypatch):
    """A run's ``validation_fitted`` decides; runs cached before the key existed fitted on them when their method fits
    a model (L-Learning, MPPI) and never otherwise."""
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    import peers

    runs = {"old": {10000: [{"algo": "llearn"}]}, "new": {10000: [{"algo": "llearn", "validation_fitted": False}]},
            "mixed": {5000: [{"algo": "mppi"}], 10000: [{"algo": "mppi", "validation_fitted": False}]},
            "sac": {10000: [{"algo": "sac"}]}}
    labels = {"old": "old L", "new": "new L", "mixed": "MPPI", "sac": "SAC"}
    assert peers.validation_note(runs, labels) == (
        "Validation rollouts (counted by every row): fitted on, so also training data, by old L, MPPI (some of its "
        "runs); held out of any fit by new L, SAC.")


def test_peer_tables_find_the_steps_to_the_oracle_from_a_cache(tmp_path, monkeypatch):
    """benchmarks/peers.py --render-only on a synthetic cache: the ratios, the 1.1x-oracle budgets, a diverged seed,
    a row added with --extra-run, L-Learning's protocol runs reused with their ablation rows, the discriminating
    references, and the generated SysID / L-Learning sentence."""
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    import _report
    import peers

    monkeypatch.setattr(_report, "RESULTS_DIR", tmp_path / "results")
    monkeypatch.setattr(_report, "RESULTS_MD", tmp_path / "docs" / "results.md")
    (tmp_path / "docs").mkdir()
    cache = peers.cache_dir("arm2dof")
    oracle = {"sine": 0.01, "quintic": 0.001}
    table = {("sysid", 100): (2.0, 1.05), ("sysid", 250): (1.05, 1.0), ("llearn", 2000): (1.5, 3.0),
             ("llearn", 5000): (1.08, 1.2), ("modelfree", 10000): (10.0, 2.0)}
    for seed in range(3):
        _peer_run(cache, "oracle", 10000, seed, 0, oracle)
        for (key, budget), ratio in table.items():
            rmse = {ref: r * oracle[ref] for ref, r in zip(oracle, ratio)}
            if key == "llearn" and budget == 2000 and seed == 1:
                rmse["quintic"] = math.inf  # a diverged seed counts as inf: the median is the worse finite one
            _peer_run(cache, key, budget, seed, budget - 2 if key == "sysid" else budget, rmse)
    run = tmp_path / "sac"
    _peer_run(run, "eval", 0, 0, 7000, {"sine": 0.5, "quintic": 0.02}, algo="sac")
    (run / "eval.json").write_text((run / "eval-0-s0.json").read_text())
    peers.add_extra_runs("arm2dof", [f"levelled SAC={run}"], quick=False)

    def scored(ratio: tuple) -> dict:
        return {ref: {"rmse": r * oracle[ref], "itae": 0.0, "diverged": False} for ref, r in zip(oracle, ratio)}

    # issue 7's protocol runs at T = 10000: L-Learning's row and, from their ablations, the untrained and MLP rows
    protocol = [{"env": "arm2dof", "seed": seed, "samples": 10000, "test": scored((1.06, 1.08)),
                 "test_trajectories": list(oracle),
                 "ablations": {"untrained": scored((untrained, 40.0)), "mlp": scored((1.5, 2.5)),
                               "modelfree": scored((1.0, 1.0))}}  # not the table's model-free row
                for seed, untrained in enumerate((30.0, 20.0, 40.0))]
    (tmp_path / "results" / "protocol-arm2dof.json").write_text(json.dumps(
        {"command": "python benchmarks/protocol.py --env arm2dof", "date": "today", "runs": protocol}))

    page = peers.render("arm2dof", quick=False)
    assert page == (tmp_path / "docs" / "results.md").read_text().split("<!-- peers-arm2dof:begin -->\n")[1].split(
        "\n<!-- peers-arm2dof:end -->")[0]
    assert (tmp_path / "docs" / "peers-arm2dof.png").stat().st_size > 0
    assert "| least-squares SysID (structure known) | 250 | 248 | 3 | 0.0105 [0.0105, 0.0105] (1.05x) |" in page
    assert "| **L-Learning** | 2000 | 2000 | 3, 1 diverged | 0.015 [0.015, 0.015] (1.5x) | 0.003 [0.003, inf] (3x) |" in page
    assert ("| least-squares SysID (structure known) | 100, 250 | 248 (T = 250) | 248 (T = 250) | <= 98 (T = 100) |"
            in page)
    assert "| **L-Learning** | 2000, 5000, 10000 | 10000 (T = 10000) | 5000 (T = 5000) | 10000 (T = 10000) |" in page
    learned = "| **L-Learning** | 10000 | 10000 | 3 | 0.0106 [0.0106, 0.0106] (1.06x) | 0.00108 [0.00108, 0.00108] (1.08x) |"
    untrained = ("| untrained DeLaN (L-Learning's gains) | 10000 | 10000 | 3 | 0.3 [0.2, 0.4] (30x) "
                 "| 0.04 [0.04, 0.04] (40x) | 34.6 |")
    mlp = ("| black-box MLP model (L-Learning's gains) | 10000 | 10000 | 3 | 0.015 [0.015, 0.015] (1.5x) "
           "| 0.0025 [0.0025, 0.0025] (2.5x) | 1.94 |")
    marks = "| discriminates (oracle >= 3x better than model-free) | | | | yes (10x) | no (2x) | |"
    assert page.index(learned) < page.index(untrained) < page.index(mlp) < page.index("| levelled SAC |") < page.index(marks)
    assert "references (the model-free row's" in page and "`algo=oracle`): sine; not discriminating: quintic." in page
    assert "untrained DeLaN" not in page.split("### Plant steps")[1].split("Generated")[0]  # a row, not a method
    assert ("- The ablations at T = 10000 (L-Learning's gains, geometric-mean ratio to the oracle): L-Learning 1.07, "
            "untrained DeLaN (L-Learning's gains) 34.6, black-box MLP model (L-Learning's gains) 1.94.") in page
    assert "| levelled SAC | 7000 | 7000 | 1 | 0.5 (50x) | 0.02 (20x) | 31.6 |" in page
    assert f"- levelled SAC (`algo=sac`): finished runs added with --extra-run from `{run / 'eval.json'}`" in page
    assert "SysID at its smallest budget (98 plant steps) is lower than L-Learning at its largest (10000) on ['quintic']" in page
    assert ("- sine: the lowest median RMSE of any method at any budget is least-squares SysID (structure known)'s at "
            "T = 250 (0.0105, 1.05x the oracle's); within 5% of it: L-Learning." in page)
    assert "| oracle (true model, its own gains) | - | 0 | 3 |" in page
    assert "Not run yet" in page and "adaptive T=10000 (0 of 3 seeds)" in page
    assert "L-Learning at T = 10000: the 3 runs of `python benchmarks/protocol.py --env arm2dof` (today)" in page


def test_the_protocol_script_reuses_the_finished_runs_of_its_runs_dir(tmp_path, monkeypatch):
    """--runs-dir: a seed whose eval.json is there is read, not rerun; only the missing seed trains. --name with
    --extra runs other settings (a diagnosis: its own section)."""
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    import protocol

    trained = []

    def fake_run(overrides, out_dir):
        trained.append(overrides)
        return {"seed": int(overrides[1].split("=")[1])}

    monkeypatch.setattr(protocol, "run_training", fake_run)
    (tmp_path / "arm2dof" / "seed0").mkdir(parents=True)
    (tmp_path / "arm2dof" / "seed0" / "eval.json").write_text(json.dumps({"seed": 0}))
    _script(monkeypatch, "protocol", "--env", "arm2dof", "--seeds", "0", "1", "--runs-dir", str(tmp_path),
            "--no-table")
    assert [o[:2] for o in trained] == [["+env=arm2dof", "seed=1"]]
    with pytest.raises(SystemExit):  # --no-table alone would run and keep nothing
        _script(monkeypatch, "protocol", "--env", "arm2dof", "--no-table")
    # other settings are a diagnosis with a section of its own: --extra only with --name
    _script(monkeypatch, "protocol", "--env", "arm2dof", "--seeds", "2", "--runs-dir", str(tmp_path), "--no-table",
            "--name", "sim", "--extra", "algo.loss.acceleration=simulator")
    assert trained[-1][:2] == ["+env=arm2dof", "seed=2"] and trained[-1][-1] == "algo.loss.acceleration=simulator"
    for half in (["--extra", "algo.loss.acceleration=simulator"], ["--name", "sim"]):
        with pytest.raises(SystemExit):
            _script(monkeypatch, "protocol", "--env", "arm2dof", "--runs-dir", str(tmp_path), "--no-table", *half)


def test_the_protocol_table_reports_validation_runaways_after_the_first_iteration(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    import protocol

    runs = [{"seed": 0, "validation_history": [math.inf, 0.1, 0.05]}, {"seed": 1, "validation_history": [0.2, math.inf]},
            {"seed": 2}]
    found = protocol.runaway(runs)
    assert found == {0: [], 1: [2], 2: None}  # a diverged first iteration is not a runaway
    assert protocol.runaway_line(found) == ("No runaway (issue 8, from each run's `validation_history`): validation "
                                            "diverged after the first iteration: seed 1 at iterations [2] (not "
                                            "recorded for seeds [2]).")
    assert "on any seed." in protocol.runaway_line(protocol.runaway(runs[:1]))
    assert protocol.runaway_line({0: None}).endswith("not recorded (runs made before `validation_history` existed).")
    fits = [{"seed": 0, "refit": "fallback", "updates": 12, "fallback_refits": 2, "fallback_kept": 1},
            {"seed": 1, "refit": "fallback", "updates": 9, "fallback_refits": 0, "fallback_kept": 0}]
    assert protocol.fit_line(fits) == ("Fit: `algo.refit` fallback (seed 0: 12 updates, 2 rounds refitted, 1 refits "
                                       "kept; seed 1: 9 updates, 0 rounds refitted, 0 refits kept).")
    assert protocol.fit_line([{"seed": 0, "updates": 5}]) == "Fit: `algo.refit` not recorded (seed 0: 5 updates)."


def test_the_planar_peers_table_reads_l_learning_from_the_planar3_protocol_runs(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    import _report
    import peers

    monkeypatch.setattr(_report, "RESULTS_DIR", tmp_path)
    plan = peers.PLANS["planar"]
    assert "llearn" in plan["methods"][4].key and "algo.ablations=[]" in plan["methods"][4].overrides
    runs = [{"env": "planar", "seed": s, "samples": n, "test": {}} for s, n in ((0, 10000), (1, 10000), (2, 2000))]
    (tmp_path / "protocol-planar3.json").write_text(json.dumps(
        {"command": "python benchmarks/protocol.py --env planar3", "date": "today", "runs": runs}))
    reused, source = peers.protocol_runs(plan["protocol_env"], plan["protocol_budget"])
    assert [r["seed"] for r in reused] == [0, 1] and source == "`python benchmarks/protocol.py --env planar3` (today)"


@pytest.mark.slow
def test_fit_budget_refits_a_planar_log_and_reports_torque_errors_and_ratios(tmp_path, monkeypatch, capsys):
    from llearn_torchrl.data import dataset_from_rollout, save_dataset
    from llearn_torchrl.envs.planar import PlanarArm, PlanarArmEnv
    from llearn_torchrl.envs.registry import joint_reference

    family = joint_reference("random_sine", [0.0, 0.0], amplitude=0.5, offset=0.8, batch_size=(4,))
    env = PlanarArmEnv(2, family, masses=1.0, lengths=0.7, batch_size=4)
    log = dataset_from_rollout(env.rollout(24), env.control_dt, system=PlanarArm(2, masses=1.0, lengths=0.7))
    save_dataset(log, tmp_path / "dataset.npz")
    _script(monkeypatch, "fit_budget", str(tmp_path), "--updates", "10")
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert line.startswith("updates 10, lr 0.003: train torque MSE")
    match = re.search(r"torque error \(N m\) \[([^\]]*)\]; RMSE / oracle \[([^\]]*)\]", line)
    errors, ratios = ([float(x) for x in group.split(",")] for group in match.groups())
    assert len(errors) == len(ratios) == 5 and all(math.isfinite(e) and e > 0 for e in errors)


@pytest.mark.slow
def test_fresh_splines_scores_a_saved_planar_controller_against_the_same_gains_oracle(tmp_path, monkeypatch, capsys):
    from llearn_torchrl.checkpoint import controller_state, save_atomic
    from llearn_torchrl.models import DeLaN
    from llearn_torchrl.modules import LyapunovController

    torch.manual_seed(0)
    model = DeLaN(2, hidden_sizes=(8,))
    kwargs = {"Lambda": 24.0, "H": 5.0, "action_low": -20.0, "action_high": 20.0}
    state = controller_state(LyapunovController(model, **kwargs), env="planar", trajectory="spline", algo="llearn",
                             model_kwargs={"hidden_sizes": [8]}, controller_kwargs=kwargs)
    save_atomic(state, tmp_path / "checkpoint.pt")
    _script(monkeypatch, "fresh_splines", str(tmp_path), "--seeds", "7", "8", "--duration", "8")
    line = capsys.readouterr().out.strip().splitlines()[-1]
    ratios = re.search(r"\['spline_7', 'spline_8'\]: \[([^\]]*)\], geometric mean", line).group(1).split(",")
    assert len(ratios) == 2 and all(float(r) > 1 for r in ratios)  # an untrained model tracks worse than the plant's


def test_chain_fit_collects_both_noise_shapes_and_fits_each_unit(monkeypatch, capsys):
    _script(monkeypatch, "chain_fit", "--links", "2", "--updates", "3", "--steps", "30", "--units", "2")
    rows = [eval(line, {"inf": math.inf}) for line in capsys.readouterr().out.splitlines() if line.startswith("{")]
    assert [(r["noise"], r["unit"], r["potential"]) for r in rows] == [
        (noise, unit, potential) for noise in ("force", "inertia")
        for unit in ("estimated", "estimated x learned factor", "fixed 2") for potential in ("energy", "force")]
    assert all(r["samples"] > 0 and math.isfinite(r["train"]) and math.isfinite(r["test"]) for r in rows)
    assert [r["energy_scale"] for r in rows if r["unit"] == "fixed 2"] == [2.0] * 4


def _eval(path: Path, ratio: float, modelfree: float, overrides: list[str]) -> Path:
    """A finished run's eval.json: two test references, the oracle at 0.01 on both."""
    (path / ".hydra").mkdir(parents=True)
    (path / ".hydra" / "overrides.yaml").write_text("".join(f"- {o}\n" for o in overrides))
    ref = lambda rmse: {"rmse": rmse, "itae": 10 * rmse, "diverged": False}  # noqa: E731
    (path / "eval.json").write_text(json.dumps({
        "env": "planar", "seed": 0, "samples": 100, "validation": {"rmse": 0.5}, "selected_iteration": 2, "wall_s": 9.0,
        "energy_unit": 0.3,
        "test": {"a": ref(0.01 * ratio), "b": ref(0.02 * ratio)},
        "ablations": {"oracle": {"a": ref(0.01), "b": ref(0.02)},
                      "modelfree": {"a": ref(0.01 * modelfree), "b": ref(0.02)}}}))
    return path


def test_runs_table_reads_the_ratios_marks_and_overrides_off_eval_json(tmp_path, monkeypatch, capsys):
    first = _eval(tmp_path / "x", 2.0, 4.0, ["+env=planar", "seed=0", "logger=none", "algo.noise_shape=inertia"])
    second = _eval(tmp_path / "y", 8.0, 1.0, ["+env=planar"])
    _script(monkeypatch, "runs_table", str(first), str(second))
    out = capsys.readouterr().out
    assert "RMSE / oracle: a* | b |" in out  # a discriminates (model-free 4x the oracle in one run), b never does
    # ratios a, b, geo; ITAE a, b; then the model-free geometric mean (sqrt(4 * 1)), no untrained or MLP row
    first_row = "| `+env=planar seed=0 algo.noise_shape=inertia` | 0 | 100 | 0.5 | 2 | 0.3 | 9 | 2 | 2 | 2 | 2 | 2 | 2 | - | - |"
    assert first_row in out
    assert "| `+env=planar` | 0 | 100 | 0.5 | 2 | 0.3 | 9 | 8 | 8 | 8 | 8 | 8 | 1 | - | - |" in out
    (tmp_path / "z").mkdir()
    try:
        _script(monkeypatch, "runs_table", str(tmp_path / "z"))
    except FileNotFoundError as err:
        assert "no eval.json" in str(err)
    else:
        raise AssertionError("a directory without eval.json must be refused")


def test_data_diagnosis_reads_a_runs_log_against_the_true_model(tmp_path, monkeypatch, capsys):
    from _cli import ONE_VALIDATION, run_in_process

    run_in_process(tmp_path / "run", "+env=arm2dof", ONE_VALIDATION, "collector.total_frames=480", "collector.iterations=1",
                   "algo.updates_per_iteration=5", "env.test_trajectories=[quintic]", "algo.ablations=[oracle]",
                   "save_dataset=true", "logger=none", "plot=false", "progress=false", "threads=1",
                   "algo.final_fit.chunks=0")  # the budget has room for one validation rollout
    _script(monkeypatch, "data_diagnosis", str(tmp_path / "run"), "--title", "the arm's log")
    module = importlib.import_module("data_diagnosis")
    row = module.diagnose(tmp_path / "run")
    out = capsys.readouterr().out
    assert "| run | `` |" in out  # no .hydra folder: no overrides to show
    assert "## What the collected data carry (the arm's log)" in out
    assert all(-1 <= a <= 1 for a in row["force_autocorr"]) and row["steps"] > 400
    # the log is the plant's own: its finite-difference targets sit within a few per cent of the true torque
    assert all(e < 0.05 * f for e, f in zip(row["target_error_rms"], row["force_rms"])), row
    assert row["potential"]["quintic"]["g_true_rms"] > 1.0 and set(row["ratio_to_oracle"]) == {"quintic"}
    assert row["potential"]["quintic"]["d_true_trace"] > 0 and row["potential"]["quintic"]["d_hat_trace"] > 0
    assert "tr D " in out


def test_select_setting_applies_its_rule_to_validation_figures_only(tmp_path, monkeypatch, capsys):
    for env in ("arm2dof", "crazyflie"):
        for shape, rmse in (("force", 2.0), ("inertia", 1.0 if env == "arm2dof" else 3.0)):
            run = tmp_path / f"{env}-{shape}-s7"
            run.mkdir()
            # a test figure that would favour the other shape: the rule must not read it
            (run / "eval.json").write_text(json.dumps({"validation": {"rmse": rmse}, "rmse": 1.0 / rmse}))
    _script(monkeypatch, "select_setting", "--override", "algo.noise_shape", "--values", "force", "inertia",
            "--from", str(tmp_path), "--seeds", "7")
    out = capsys.readouterr().out
    # ratios 0.5 and 1.5: geometric mean sqrt(0.75) = 0.866 < 1
    assert "| arm2dof | 7 | 2 | 1 | 0.500 |" in out and "Geometric mean of the ratios: 0.8660" in out
    assert "the default `algo.noise_shape` is **inertia**" in out


def test_select_setting_guard_keeps_the_baseline_when_one_env_gets_worse(tmp_path, monkeypatch, capsys):
    """Other envs by label (``--envs``); an overall gain that one env pays for fails ``--max-env-ratio``."""
    for env, ratio in (("planar3", 1.1), ("iiwa", 0.2)):
        _validation_runs(tmp_path, env, 7, {"default": 1.0, "tol": ratio})
    args = ["--override", "algo.fit_tolerance", "--values", "null", "0.05", "--labels", "default", "tol", "--envs",
            "planar3=planar:env.n_links=3", "iiwa", "--from", str(tmp_path), "--seeds", "7"]
    _script(monkeypatch, "select_setting", *args)
    out = capsys.readouterr().out
    assert "per env: planar3 1.1000, iiwa 0.2000" in out and "the default `algo.fit_tolerance` is **0.05**" in out
    _script(monkeypatch, "select_setting", *args, "--max-env-ratio", "1.05")
    assert "the default `algo.fit_tolerance` is **null**" in capsys.readouterr().out


def test_excitation_report_matches_the_training_run_and_sees_no_back_off_on_the_arm(monkeypatch):
    """benchmarks/excitation.py replays a default arm run's identification (4 % of 10,000 steps): no round backs
    off, and the std stays at 15 % of the limits."""
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    row = importlib.import_module("excitation").excitation("arm2dof", 0)
    assert row["steps"] == 400 and row["back_offs"] == 0 and row["first_round_kept"] > 0.9
    assert row["final_sigma_share"] == [0.15, 0.15]


def test_inertia_fit_report_fits_a_default_arm_runs_excitation_both_ways(monkeypatch):
    """benchmarks/inertia_fit.py on the arm's identification (seed 3): the inverse fit's scale nearer the truth's
    than the forward fit's (measured 2026-12-18: 0.87 and 0.62), both positive definite here."""
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    row = importlib.import_module("inertia_fit").probe("arm2dof", 3)
    assert row["kept"] > 350 and row["forward"]["pd"] and row["inverse"]["pd"]
    assert row["forward"]["scale_ratio"] < row["inverse"]["scale_ratio"] < 1.1, row


def test_potential_share_report_reads_the_identification_as_the_trainer_does_and_writes_the_pairs(
        tmp_path, monkeypatch, capsys):
    """benchmarks/potential_share.py on the arm (seed 3): the share the trainer's identification computes (the same
    samples and fit), the basis kept at the config's threshold and dropped above the largest share, where its pairs
    file marks the run as not the same as the baseline's."""
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    share = importlib.import_module("potential_share")
    row = share.probe("arm2dof", 3, None)
    _, task, samples = importlib.import_module("excitation").identification_samples("arm2dof", 3)
    assert row["share"] == pytest.approx(estimate_scales(*samples, task.angular)["potential_share"], rel=1e-9)
    assert max(row["share"]) > 0.5
    assert row["threshold"] == 0.12 and row["basis_built"] and row["basis_kept"] and row["same"]
    pairs = tmp_path / "pairs.jsonl"
    _script(monkeypatch, "potential_share", "--seeds", "3", "--plants", "arm2dof", "--threshold", "100", "--pairs",
            str(pairs))
    assert json.loads(pairs.read_text()) == {"env": "arm2dof", "seed": 3, "same": False,
                                             "largest_share": pytest.approx(max(row["share"]), rel=1e-9)}
    assert "the basis dropped on 1 of 1 (plant, seed) pairs" in capsys.readouterr().out


def test_validation_coverage_rescores_the_kept_controller_as_the_run_validated_it(tmp_path, monkeypatch, capsys):
    from _cli import ONE_VALIDATION, run_in_process
    from omegaconf import OmegaConf

    run = tmp_path / "arm2dof-a-s0"
    result = run_in_process(run, "+env=arm2dof", ONE_VALIDATION, "collector.total_frames=720", "collector.iterations=1",
                            "algo.updates_per_iteration=5", "env.test_trajectories=[quintic]", "algo.ablations=[]",
                            "logger=none", "plot=false", "progress=false", "threads=1")
    # run_in_process writes no .hydra folder, and the script builds the task from the run's saved config
    (run / ".hydra").mkdir()
    OmegaConf.save({"env": {"task": {"_target_": "llearn_torchrl.envs.registry.Arm2DOFTask"}}}, run / ".hydra" / "config.yaml")
    (tmp_path / "arm2dof-b-s0").symlink_to(run)  # the same run as the candidate: every ratio is 1
    _script(monkeypatch, "validation_coverage", "--from", str(tmp_path), "--labels", "a", "b", "--envs", "arm2dof",
            "--seeds", "0")
    row = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("| arm2dof | 0 |"))
    sine_a, sine_b, sine_ratio, move_a, move_b, move_ratio = (float(c) for c in row.strip("| ").split(" | ")[2:])
    # the run's own validation RMSE, to the printed digits: the kept controller, rebuilt, on the same reference
    assert math.isclose(sine_a, result["validation"]["rmse"], rel_tol=1e-3) and sine_a == sine_b
    assert sine_ratio == move_ratio == 1.0 and move_a == move_b > 0


def test_a_sweep_study_exports_its_best_validation_trial_and_peers_runs_it_as_a_tuned_row(tmp_path, monkeypatch):
    """benchmarks/sweep.py on a synthetic sqlite study (no training): the best finite validation RMSE wins, a diverged
    trial is counted, the shipped settings come from the config, and peers.py turns the best into a tuned row."""
    pytest.importorskip("hydra_plugins.hydra_optuna_sweeper")  # the [sweep] extra: optuna, sqlite storage
    import optuna
    from optuna.distributions import CategoricalDistribution, LogUniformDistribution

    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    import _report
    import peers
    import sweep

    monkeypatch.setattr(_report, "RESULTS_DIR", tmp_path / "results")
    monkeypatch.setattr(sweep, "SWEEPS_DIR", tmp_path / "results" / "sweeps")
    study = optuna.create_study(study_name="arm2dof_sac", storage=f"sqlite:///{tmp_path / 'arm2dof_sac.db'}")
    space = {"algo.lr": LogUniformDistribution(1e-4, 1e-3), "algo.batch_size": CategoricalDistribution([128, 256])}
    with warnings.catch_warnings():  # optuna 2.10 calls create_trial / add_trial experimental
        warnings.simplefilter("ignore")
        for lr, batch, value in [(1e-4, 128, 0.02), (5e-4, 256, math.inf), (2e-4, 256, 0.01), (8e-4, 128, 0.03)]:
            study.add_trial(optuna.trial.create_trial(params={"algo.lr": lr, "algo.batch_size": batch},
                                                      distributions=space, value=value))
    data = sweep.export("arm2dof", "sac", tmp_path, seed=3)
    assert data["best"]["number"] == 2 and len(data["trials"]) == 4
    assert sweep.best_overrides("arm2dof", "sac") == ("algo.batch_size=256", "algo.lr=0.0002")
    assert sweep.best_overrides("arm2dof", "residual_sac") is None  # not exported: no tuned row
    tuned = {m.key: m for m in peers.plan_methods("arm2dof")}
    assert "residual_sac-tuned" not in tuned
    assert tuned["sac-tuned"].overrides == ("algo=sac", "algo.level=true", "algo.batch_size=256", "algo.lr=0.0002")
    assert tuned["sac-tuned"].budgets == (10000, 50000)  # the RL rows also at the paper-protocol table's largest
    # the Crazyflie reuses the arm's choices, at its own L-Learning budget; no arm study, no borrowed row
    borrowed = {m.key: m for m in peers.plan_methods("crazyflie")}
    assert borrowed["sac-arm2dof-tuned"].overrides == tuned["sac-tuned"].overrides
    assert borrowed["sac-arm2dof-tuned"].budgets == (100000,) and "residual_sac-arm2dof-tuned" not in borrowed
    # today's RL beside it: the paper-protocol SAC of table-arm2dof.json on the reference it trained on
    (tmp_path / "results" / "table-arm2dof.json").write_text(json.dumps({"runs": {
        "sac-sine-50000-sall": [{"rmse": 0.08}, {"rmse": 0.07}, {"rmse": 0.09}], "td3-sine-50000-sall": [{"rmse": 0.1}],
        "llearn-sine-10000-sall": [{"rmse": 0.002}]}}))
    paper = peers.paper_rl("arm2dof")
    assert paper == {("sac", "sine", 50000): [0.08, 0.07, 0.09], ("td3", "sine", 50000): [0.1]}
    summary = {"methods": {"sac-tuned": {50000: {"median": {"sine": 0.02, "chirp": 0.05}, "seeds": [0, 1, 2]}}}}
    [line] = peers.against_paper_rl("arm2dof", summary, {"sac-tuned": "levelled SAC, tuned"}, ["sine", "chirp"], paper)
    assert "levelled SAC, tuned 0.02 rad (median of 3 seeds" in line and "paper-protocol SAC 0.08 (median of 3" in line
    assert line.endswith(": 0.25x.")
    text = sweep.render("arm2dof")
    row = next(line for line in text.splitlines() if line.startswith("| levelled SAC |"))
    assert "| 4 (40,000) | 0.01 (trial 2) | 0.025 |" in row  # four trials of 10,000 steps; their median
    assert "`algo.lr=0.0003`" in row and "`algo.lr=0.0002`" in row  # the shipped sac.yaml lr, then the best
    assert "1 with a diverged validation rollout" in text


def test_a_tuned_l_learning_row_is_read_against_its_own_same_gains_oracle(monkeypatch):
    """Swept gain rates change what the oracle achieves: a tuned row's runs carry their own oracle and model-free
    ablations, and the ratios come from those (a row without them gets none)."""
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    import peers

    refs = ["sine", "quintic"]
    test = lambda a, b: {"sine": {"rmse": a}, "quintic": {"rmse": b}}  # noqa: E731
    runs = {"llearn-tuned": {10000: [{"test": test(2.0, 8.0), "ablations": {"oracle": test(1.0, 2.0),
                                                                             "modelfree": test(10.0, 40.0)}}] * 3},
            "sac-tuned": {10000: [{"test": test(5.0, 5.0)}] * 3}}
    # a row borrowed from another env's study (peers.BORROWED) is read against its own ablations the same way
    runs["llearn-arm2dof-tuned"] = {100000: [{"test": test(3.0, 3.0), "ablations": {"oracle": test(3.0, 1.0),
                                                                                   "modelfree": test(3.0, 1.0)}}]}
    runs["residual_sac-tuned"] = runs["llearn-tuned"]  # another method's key: not one of llearn's rows
    assert peers.tuned_rows(runs, "llearn") == ["llearn-tuned", "llearn-arm2dof-tuned"]
    assert peers.tuned_rows(runs, "sac") == ["sac-tuned"]
    ratios = peers.same_gains_ratios(runs, refs, {"sine": 2.0, "quintic": 8.0})
    assert list(ratios) == ["llearn-tuned", "llearn-arm2dof-tuned", "residual_sac-tuned"]
    assert ratios["llearn-arm2dof-tuned"][100000]["tuned_over_oracle"] == pytest.approx(3.0 ** 0.5)  # 1x and 3x
    got = ratios["llearn-tuned"][10000]
    assert got["tuned_over_oracle"] == pytest.approx((2.0 * 4.0) ** 0.5)  # 2x and 4x its own oracle
    assert got["oracle_over_table"] == pytest.approx((0.5 * 0.25) ** 0.5)  # 1 / 2 and 2 / 8
    assert got["modelfree_over_oracle"] == pytest.approx((10.0 * 20.0) ** 0.5)  # 10 / 1 and 40 / 2


def test_select_setting_takes_a_candidate_that_ran_as_the_baseline_without_running_the_baseline(
        tmp_path, monkeypatch, capsys):
    """``--same-when FIELD``: a candidate run whose FIELD is 0 ran as the baseline would, so its ratio is 1 and no
    baseline run is made (here none exists: a run would fail the test); a candidate with FIELD > 0 is compared."""
    for env, refits, rmse in (("planar5", 3, 0.25), ("arm2dof", 0, 0.002)):
        run = tmp_path / f"{env}-fallback-s7"
        run.mkdir()
        (run / "eval.json").write_text(json.dumps({"validation": {"rmse": rmse}, "fallback_refits": refits}))
    (tmp_path / "planar5-default-s7").mkdir()
    (tmp_path / "planar5-default-s7" / "eval.json").write_text(json.dumps({"validation": {"rmse": 1.0}}))
    _forbid_select_setting_runs(monkeypatch)
    _script(monkeypatch, "select_setting", "--override", "algo.refit", "--values", "continue", "fallback", "--labels",
            "default", "fallback", "--envs", "planar5=planar:env.n_links=5", "arm2dof", "--from", str(tmp_path),
            "--seeds", "7", "--same-when", "fallback_refits")
    out = capsys.readouterr().out
    assert "| planar5 | 7 | 1 | 0.25 | 0.250 |" in out and "| arm2dof | 7 | = candidate (fallback_refits 0) |" in out
    assert "per env: planar5 0.2500, arm2dof 1.0000" in out and "the default `algo.refit` is **fallback**" in out


def test_select_setting_skips_the_pairs_a_probe_marked_as_the_baseline_and_runs_the_others(
        tmp_path, monkeypatch, capsys):
    """``--same-pairs FILE``: a (env, seed) the file marks ``same`` is neither run nor read (ratio 1); the pair it
    does not mark is compared from its two runs."""
    _validation_runs(tmp_path, "planar5", 6, {"default": 0.5, "auto": 0.1})
    pairs = tmp_path / "pairs.jsonl"
    pairs.write_text(json.dumps({"env": "planar5", "seed": 6, "same": False}) + "\n"
                     + json.dumps({"env": "planar5", "seed": 7, "same": True}) + "\n"
                     + "".join(json.dumps({"env": "arm2dof", "seed": seed, "same": True}) + "\n" for seed in (6, 7)))
    _forbid_select_setting_runs(monkeypatch)
    _script(monkeypatch, "select_setting", "--override", "algo.inertia_prior", "--values", "null", "auto", "--labels",
            "default", "auto", "--envs", "planar5=planar:env.n_links=5", "arm2dof", "--from", str(tmp_path),
            "--seeds", "6", "7", "--same-pairs", str(pairs), "--max-env-ratio", "1.05")
    out = capsys.readouterr().out
    assert "| planar5 | 6 | 0.5 | 0.1 | 0.200 |" in out
    assert "| planar5 | 7 | = candidate (not run) | = baseline (not run: pairs.jsonl) | 1.000 |" in out
    assert "| arm2dof | 6 | = candidate (not run)" in out and "| arm2dof | 7 | = candidate (not run)" in out
    assert f"per env: planar5 {0.2 ** 0.5:.4f}, arm2dof 1.0000" in out
    assert f"Geometric mean of the ratios: {0.2 ** 0.25:.4f}, so the default `algo.inertia_prior` is **auto**" in out


def test_select_setting_skips_the_envs_where_both_values_build_the_same_model(tmp_path, monkeypatch, capsys):
    """``--same-model``: a larger-basis scale changes the iiwa's model (2,187 functions, above the limit) and not the
    3-link arm's (27, below it): only the iiwa's runs are read."""
    _validation_runs(tmp_path, "iiwa", 6, {"base": 0.4, "fan": 0.2})
    _forbid_select_setting_runs(monkeypatch)
    _script(monkeypatch, "select_setting", "--override", "algo.model.large_basis_scale", "--values", "null", "fan_in",
            "--labels", "base", "fan", "--envs", "planar3=planar:env.n_links=3", "iiwa", "--from", str(tmp_path),
            "--seeds", "6", "--same-model")
    out = capsys.readouterr().out
    assert "| planar3 | 6 | = candidate (not run) | = baseline (not run: the same model) | 1.000 |" in out
    assert "| iiwa | 6 | 0.4 | 0.2 | 0.500 |" in out
    with pytest.raises(SystemExit, match="needs an algo.model"):
        _script(monkeypatch, "select_setting", "--override", "algo.refit", "--values", "continue", "reset",
                "--envs", "iiwa", "--from", str(tmp_path), "--seeds", "6", "--same-model")


def test_select_setting_same_model_counts_the_candidates_extra_overrides(tmp_path, monkeypatch, capsys):
    """``--same-model`` builds the candidate with ``--candidate-extra`` (after ``--fixed``): a lower multilinear
    limit alone leaves the iiwa without an inertia basis either way, but with ``large_inertia_basis=chain`` its
    model changes; the 3-link arm's 27 functions stay multilinear under both."""
    _validation_runs(tmp_path, "iiwa", 6, {"base": 0.4, "chain": 0.3})
    _forbid_select_setting_runs(monkeypatch)
    _script(monkeypatch, "select_setting", "--override", "algo.model.inertia_max_functions", "--values", "null", "27",
            "--labels", "base", "chain", "--fixed", "algo.model.large_inertia_basis=null",
            "--candidate-extra", "algo.model.large_inertia_basis=chain", "--envs", "planar3=planar:env.n_links=3",
            "iiwa", "--from", str(tmp_path), "--seeds", "6", "--same-model")
    out = capsys.readouterr().out
    assert "| planar3 | 6 | = candidate (not run) | = baseline (not run: the same model) | 1.000 |" in out
    assert "| iiwa | 6 | 0.4 | 0.3 | 0.750 |" in out


def test_report_command_quotes_what_the_shell_would_split(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    report = importlib.import_module("_report")
    monkeypatch.setattr(sys, "argv", [str(ROOT / "benchmarks" / "buffer_fit.py"), "runs/seed0", "--sets", "whole buffer"])
    assert report.command() == "python benchmarks/buffer_fit.py runs/seed0 --sets 'whole buffer'"
    assert report.run_label("/work/prot/planar5/seed0") == "planar5/seed0"


def test_select_setting_same_model_tells_a_potential_network_switched_off_apart(monkeypatch):
    """``potential_network=auto`` changes no parameter's shape (the network is built either way), yet it is another
    model wherever a basis is built; where none is, it is the same."""
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    same_model = importlib.import_module("select_setting").same_model
    values = ["true", "auto"]
    assert not same_model("planar3=planar:env.n_links=3", "algo.model.potential_network", values, [])
    assert same_model("planar3=planar:env.n_links=3", "algo.model.potential_network", values,
                      ["algo.model.potential_basis=null"])


def test_select_setting_runs_a_missing_run_on_the_labelled_plant_into_its_folder(tmp_path, monkeypatch):
    """A labelled plant (``NAME=ENV:OVERRIDE,...``) runs as ``+env=ENV`` with its overrides, into ``--from``'s folder."""
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    select_setting = importlib.import_module("select_setting")
    calls = []
    monkeypatch.setattr(select_setting, "run_training",
                        lambda overrides, out: calls.append((overrides, out)) or {"validation": {"rmse": 1.0}})
    run = tmp_path / "planar5-fallback-s3"
    assert select_setting.run_result(run, "planar5=planar:env.n_links=5,collector.total_frames=20000", 3,
                                     ["algo.refit=fallback"]) == {"validation": {"rmse": 1.0}}
    [(overrides, out)] = calls
    assert overrides[:5] == ["+env=planar", "env.n_links=5", "collector.total_frames=20000", "algo=llearn", "seed=3"]
    assert "algo.refit=fallback" in overrides and out == run
