import json
import math
import os
import subprocess
import sys
from functools import partial
from pathlib import Path

import pytest
import torch
from _cli import CONFIGS, ONE_VALIDATION, compose_config, run_in_process

from llearn_torchrl import TrajectoryStack, evaluate_suite, load_controller
from llearn_torchrl.envs import Arm2DOFEnv, TwoLinkArm
from llearn_torchrl.envs.registry import make_env, reference
from llearn_torchrl.trainers.factories import replay_buffer_rows

ROOT = Path(__file__).resolve().parents[1]
# the paper's protocol at a tiny budget: one reference (the quintic) trained, selected and scored
TINY = ["protocol=paper", "collector.total_frames=96", "env.paper.iterations=2", "env.paper.updates_per_iteration=3",
        "env.trajectory=quintic", "algo.ablations=[]", "progress=false"]
# the split protocol at a tiny budget: 48 identification + 2 x 216 collected + 3 x 240 validation = 1200 plant steps
# (the third validation is the default final fit's: 24 chunks of 3 updates); scored on two test references of
# different lengths (480 and 720 steps)
SPLIT = [ONE_VALIDATION, "collector.total_frames=1200", "collector.iterations=2", "env.test_trajectories=[quintic,spline]",
         "algo.updates_per_iteration=3", "progress=false"]


_run = run_in_process


def _train(tmp_path, *overrides, check=True):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "WANDB_SILENT": "true", "WANDB_MODE": "offline"}
    cmd = [sys.executable, "-m", "llearn_torchrl.train", *overrides, f"hydra.run.dir={tmp_path}"]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=tmp_path.parent, timeout=300)
    if check:
        assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


@pytest.mark.slow
def test_tiny_llearn_run_writes_outputs_and_checkpoint_reloads(tmp_path):
    # in-process: the command itself is covered by the wandb, invalid-configuration, multirun and resume tests
    # the default refit=fallback with a tolerance no round meets: every round (the identification's, two
    # collections') refits; a gravity share no plant reaches drops the auto basis in the identification, so the
    # untrained ablation and the checkpoint must follow the model without it; a basis-only potential
    # (potential_network=false) hands the potential back to the network then
    _run(tmp_path, "+env=arm2dof", *SPLIT, "algo.fit_tolerance=1e-9", "algo.basis_min_share=100",
         "algo.model.potential_network=false")
    result = json.loads((tmp_path / "eval.json").read_text())
    assert result["scales"]["basis_removed"] is True and 0.5 < max(result["scales"]["potential_share"]) < 100
    assert result["refit"] == "fallback" and result["fallback_refits"] == 3 and 0 <= result["fallback_kept"] <= 3
    assert result["updates"] == 3 * 2 * 4 * 3 + 24 * 3 and result["extra_update_chunks"] == 3 * 3  # 4 chunks each,
    assert result["final_fit_updates"] == 24 * 3  # twice; then the final fit's 24 chunks
    assert {"env", "trajectory", "algo", "seed", "samples", "rmse", "itae", "train_time_s", "wall_s", "test",
            "ablations", "gains", "scales"} <= result.keys()
    assert result["algo"] == "llearn" and result["protocol"] == "split" and result["trajectory"] == "quintic"
    # every plant step is counted, validation rollouts included, and the budget is spent exactly
    assert result["identification_steps"] == 48 and result["collected"] == 432 and result["validation_steps"] == 720
    assert result["samples"] == 1200 and len(result["validation_history"]) == result["iterations"] + 1 == 3
    # the validation rollouts are counted but held out of the fit (algo.store_validation)
    assert result["transitions_stored"] + result["diverged_transitions"] == 1200 - 720
    assert result["validation_fitted"] is False
    assert set(result["test"]) == {"quintic", "spline"} and result["rmse"] == result["test"]["quintic"]["rmse"]
    assert set(result["ablations"]) == {"oracle", "modelfree", "untrained", "mlp"}
    assert all(set(rows) == {"quintic", "spline"} for rows in result["ablations"].values())
    assert (tmp_path / "tracking.png").stat().st_size > 10_000 and (tmp_path / "tracking_test.png").exists()
    stability = json.loads((tmp_path / "stability.json").read_text())
    assert stability["min_eig_mass_matrix"] > 0 and isinstance(stability["passed"], bool)
    assert torch.load(tmp_path / "rollout.pt", weights_only=False)["next"]["q"].shape == (480, 2)
    controller, meta = load_controller(tmp_path / "checkpoint.pt", env="arm2dof")
    assert meta["model_kwargs"]["potential_basis"] is None and controller.model.potential_basis is None
    assert meta["model_kwargs"]["potential_network"] == "auto" and controller.model.potential_network_used
    # the same suite env as the run's (batched numerics differ in the last bits from a batch-1 env's)
    suite = make_env("arm2dof", TrajectoryStack({n: reference("arm2dof", n) for n in ("quintic", "spline")}), batch_size=2)
    assert evaluate_suite(suite, controller).metrics["quintic"]["rmse"] == pytest.approx(result["rmse"], rel=1e-5)
    with pytest.raises(ValueError, match="trained on env 'arm2dof'"):
        load_controller(tmp_path / "checkpoint.pt", env="crazyflie")
    assert list((tmp_path).rglob("*.csv")), "csv logger wrote nothing"


@pytest.mark.slow
def test_oracle_run_and_wandb_offline(tmp_path):
    _train(tmp_path, "+env=arm2dof", "algo=oracle", "logger=wandb", "plot=false", *TINY)
    result = json.loads((tmp_path / "eval.json").read_text())
    assert result["samples"] == 0 and result["rmse"] < 1e-3
    assert list((tmp_path / "wandb").glob("offline-run-*"))


def test_modelfree_run_identifies_its_gains_and_counts_the_steps(tmp_path):
    """algo=modelfree: D = C = G = 0, gains from an identified diagonal inertia (plant steps, counted), no true model."""
    _run(tmp_path, "+env=arm2dof", "algo=modelfree", "env.test_trajectories=[quintic]", "collector.total_frames=2000",
         "logger=none", "plot=false", "progress=false")
    result = json.loads((tmp_path / "eval.json").read_text())
    assert result["algo"] == "modelfree" and result["samples"] == result["identification_steps"] == 80
    assert 0 < result["scales"]["diagonal_inertia"][1] < result["scales"]["diagonal_inertia"][0]  # the arm: D22 < D11
    assert math.isfinite(result["rmse"]) and result["rmse"] > 1e-3  # tracks, but far from the oracle (~1e-4 here)


@pytest.mark.slow
def test_the_loss_compile_setting_reaches_the_run_and_auto_keeps_a_short_run_eager(tmp_path):
    """``algo.loss.compile`` names the DeLaN loss's backend (``aot_eager``: no C++ build on CI), eval.json says what
    the run used, and ``auto`` leaves a run that plans few updates eager (the rule: ``compile_loss``'s doctest)."""
    common = ["+env=arm2dof", *SPLIT, "collector.iterations=1", "env.test_trajectories=[quintic]", "algo.ablations=[]",
              "logger=none", "plot=false"]
    compiled = _run(tmp_path / "compiled", *common, "algo.loss.compile=aot_eager")
    short = _run(tmp_path / "auto", *common)
    assert compiled["loss_compile"] == "aot_eager" and short["loss_compile"] is False
    assert json.loads((tmp_path / "compiled" / "eval.json").read_text())["loss_compile"] == "aot_eager"
    assert compiled["updates"] == short["updates"] > 0
    assert math.isclose(compiled["rmse"], short["rmse"], rel_tol=1e-2)


@pytest.mark.slow
def test_the_fit_options_keep_identification_and_final_fit_against_the_default_run(tmp_path):
    """Two options beside the default run (the same config otherwise).

    ``algo.keep_identification=false``: the identification's transitions fit its own round, then leave the replay
    buffer when the first closed-loop round's arrive; their plant steps still count.

    ``algo.final_fit.updates``: after the last collection the selected model fits the whole buffer further at
    ``final_fit.lr``; its validation rollout is one more iteration's worth of plant steps, inside the budget, and it
    replaces the selection only where its validation RMSE is lower."""
    common = ["+env=arm2dof", *SPLIT, "env.test_trajectories=[quintic]", "algo.ablations=[]", "logger=none",
              "plot=false", "algo.final_fit.chunks=0"]  # none; the runs below set a count, which overrides it
    kept = _run(tmp_path / "kept", *common)
    dropped = _run(tmp_path / "dropped", *common, "algo.keep_identification=false")
    assert kept["identification_rows_dropped"] == 0 and dropped["samples"] == kept["samples"]
    state = torch.load(tmp_path / "dropped" / "state.pt", weights_only=False)["trainer"]
    iteration_diverged = sum(h["diverged"] for h in state["history"])
    # the identification's stored rows (its steps less those that lost track) are the ones dropped
    identified = dropped["identification_steps"] - (dropped["diverged_transitions"] - iteration_diverged)
    assert 0 < dropped["identification_rows_dropped"] == identified
    assert dropped["transitions_stored"] == dropped["collected"] - iteration_diverged
    assert kept["transitions_stored"] > dropped["transitions_stored"]
    rows = replay_buffer_rows(state["replay_buffer"])
    assert len(rows) == dropped["transitions_stored"] and state["identification_rows"] == 0
    # what is left starts with iteration 1's transitions, the same as the default run's after its excitation rows
    first = state["history"][0]["collected"] - state["history"][0]["diverged"]
    kept_rows = replay_buffer_rows(torch.load(tmp_path / "kept" / "state.pt", weights_only=False)["trainer"]["replay_buffer"])
    torch.testing.assert_close(rows[:first]["q"], kept_rows[identified:identified + first]["q"])
    assert not torch.equal(rows[:first]["q"], kept_rows[:first]["q"])

    runs = {lr: _run(tmp_path / lr, *common, "algo.final_fit.updates=30", f"algo.final_fit.lr={lr}")
            for lr in ("0.003", "0.0")}
    one_validation = kept["validation_steps"] // kept["iterations"]
    for final in runs.values():
        assert (kept["final_fit_updates"], final["final_fit_updates"]) == (0, 30) and not kept["final_fit_kept"]
        assert final["updates"] == kept["updates"] + 30 and final["iterations"] == kept["iterations"]
        assert final["validation_steps"] == (final["iterations"] + 1) * one_validation
        assert final["samples"] <= 1200 < kept["samples"] + one_validation  # the budget holds its validation too
        history = final["validation_history"]
        assert len(history) == final["iterations"] + 1
        assert final["final_fit_kept"] == (history[-1] < min(history[:-1]))
        assert final["validation"]["rmse"] == pytest.approx(min(history))
    fit, still = runs["0.003"]["validation_history"], runs["0.0"]["validation_history"]
    # the same run up to the final fit, which runs at final_fit.lr: at 0 it leaves the selected model as it was
    assert fit[:-1] == pytest.approx(still[:-1])
    assert still[-1] == pytest.approx(min(still[:-1]), rel=1e-6) and fit[-1] != pytest.approx(still[-1], rel=1e-3)
    record = torch.load(tmp_path / "0.003" / "state.pt", weights_only=False)["trainer"]["history"][-1]
    assert record["final_fit"] and record["iteration"] == kept["iterations"]


def test_the_final_fit_counts_chunks_of_a_round_unless_given_a_count():
    """``algo.final_fit``: 24 chunks of ``updates_per_iteration`` by default, a count where ``updates`` is set, none
    under the paper's protocol or for another algorithm, and a clear error for a negative one."""
    from llearn_torchrl.train import _final_fit_updates

    assert _final_fit_updates(compose_config("+env=arm2dof")) == 24 * 1000
    assert _final_fit_updates(compose_config("+env=arm2dof", "algo.updates_per_iteration=7")) == 24 * 7
    assert _final_fit_updates(compose_config("+env=arm2dof", "algo.final_fit.updates=30")) == 30
    assert _final_fit_updates(compose_config("+env=arm2dof", "algo.final_fit.updates=0")) == 0
    assert _final_fit_updates(compose_config("+env=arm2dof", "algo.final_fit.chunks=0")) == 0
    assert _final_fit_updates(compose_config("+env=arm2dof", "protocol=paper")) == 0
    assert _final_fit_updates(compose_config("+env=arm2dof", "algo=modelfree")) == 0
    with pytest.raises(ValueError, match="algo.final_fit"):
        _final_fit_updates(compose_config("+env=arm2dof", "algo.final_fit.chunks=-1"))


def test_invalid_configuration_is_one_clear_message(tmp_path):
    proc = _train(tmp_path, "+env=arm2dof", "env.test_trajectories=[zigzag]", "logger=none", check=False)
    assert proc.returncode != 0
    assert "Invalid configuration" in proc.stderr and "zigzag" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_missing_checkpoint_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="No checkpoint"):
        load_controller(tmp_path / "nope.pt")


def test_pendulum_example_trains_and_tracks():
    sys.path.insert(0, str(ROOT / "examples"))
    try:
        import pendulum
    finally:
        sys.path.pop(0)
    torch.manual_seed(0)
    out = pendulum.main(frames=1000, iterations=2, updates=150)
    assert out["llearn"]["rmse"] < 3 * out["oracle"]["rmse"] + 0.01


SEEDED = ["+env=arm2dof", "logger=none", "plot=false", "seed=3", *TINY]


@pytest.fixture(scope="module")
def tiny_paper_run(tmp_path_factory) -> Path:
    """One tiny seeded paper-protocol run, read (never written) by the tests below that need a trained run."""
    out = tmp_path_factory.mktemp("tiny_paper_run")
    _run(out, *SEEDED)
    return out


@pytest.mark.slow
def test_same_seed_same_figures(tmp_path, tiny_paper_run):
    """The same seed again, later in the same process (other runs may have come between): the same figures."""
    runs = [json.loads((tiny_paper_run / "eval.json").read_text()), _run(tmp_path, *SEEDED)]
    assert runs[0]["rmse"] == runs[1]["rmse"] and runs[0]["itae"] == runs[1]["itae"]
    assert runs[0]["samples"] == runs[1]["samples"]


def _doc_block(heading: str) -> str:
    """The first python block after ``heading`` in docs/api.md."""
    text = (ROOT / "docs" / "api.md").read_text()
    return text.split(heading, 1)[1].split("```python", 1)[1].split("```", 1)[0]


@pytest.mark.slow
def test_api_doc_examples_run():
    namespace: dict = {}
    exec(compile(_doc_block("## References"), "docs/api.md", "exec"), namespace)  # a custom Trajectory
    assert namespace["q"].shape == (1, 2) and namespace["qd"][0, 1] == pytest.approx(0.4)
    namespace = {}
    exec(compile(_doc_block("## Example"), "docs/api.md", "exec"), namespace)
    assert namespace["trainer"].samples == 2000


def test_tiny_crazyflie_run_writes_outputs(tmp_path):
    _run(tmp_path, "+env=crazyflie", "collector.total_frames=1200", "collector.iterations=2", "env.num_workers=1",
           "algo.updates_per_iteration=3", "env.test_trajectories=[agile_sine]", "algo.ablations=[modelfree]",
           "algo.potential_unit=force", "logger=none", "progress=false")
    result = json.loads((tmp_path / "eval.json").read_text())
    assert result["env"] == "crazyflie" and result["samples"] == 1200 and set(result["ablations"]) == {"modelfree"}
    # two iterations' validations and the default final fit's
    assert len(result["validation_history"]) == result["iterations"] + 1 == 3 and result["final_fit_updates"] == 72
    assert (tmp_path / "tracking.png").exists() and (tmp_path / "checkpoint.pt").exists()
    controller, _ = load_controller(tmp_path / "checkpoint.pt", env="crazyflie")
    # the energy unit comes from the identification phase, not from the URDF: within 3x of the drone's ~1.4e-5 kg m^2
    assert controller.model.energy_scale == pytest.approx(result["scales"]["inertia_scale"])
    assert 5e-6 < controller.model.energy_scale < 5e-5
    # the potential's own unit, the identified typical force, travels with the checkpoint
    assert controller.model.potential_scale == pytest.approx(result["scales"]["potential_scale"])
    assert controller.model.potential_scale > 10 * controller.model.energy_scale


@pytest.mark.slow
def test_two_collection_processes_collect_the_exact_budget():
    """make_collector(num_workers=2): both workers' frames arrive, the shared noise counter and the weights follow."""
    from llearn_torchrl import (
        DeLaNLoss,
        LLearningTrainer,
        make_collector,
        make_controller,
        make_model,
        make_noise,
        make_optimizer,
        make_replay_buffer,
    )

    eval_env = Arm2DOFEnv("validation_sine")  # 5 s: the validation rollouts are not under test
    model = make_model(2)
    controller = make_controller(model, eval_env, Lambda=20.0, H=5.0, A=0.01)
    noise = make_noise(eval_env, sigma_init=5.0, total_frames=192, frames_per_batch=96)
    collector = make_collector(partial(_wrapped_arm, controller), controller, noise, frames_per_batch=96,
                               total_frames=192, num_workers=2)
    trainer = LLearningTrainer(
        collector=collector, loss_module=DeLaNLoss(model, control_dt=eval_env.control_dt),
        optimizer=make_optimizer(model, lr=1e-3), replay_buffer=make_replay_buffer(10_000, 32), controller=controller,
        validation_env=controller.wrap_env(eval_env), updates_per_iteration=2, progress=False, noise=noise,
        store_validation=False)
    threads = torch.get_num_threads()
    summary = trainer.train()
    assert summary["collected"] == 192 and summary["transitions_stored"] == 192 and summary["updates"] == 4
    assert int(noise.frames) == 192
    assert torch.get_num_threads() == threads  # TorchRL's shutdown adds the workers' count: the trainer undoes it


@pytest.mark.slow
def test_collection_processes_act_with_the_unit_and_gains_set_after_they_started():
    """The identification sets DeLaN's energy unit after the collector's workers exist, and the gain rule changes the
    gains every round: the workers' actions must be the ones this process's controller computes from the same inputs
    (the unit was once a plain attribute, which no weight sync carries: the workers kept 1.0)."""
    from llearn_torchrl import make_collector, make_controller, make_model, make_noise

    model = make_model(2)
    controller = make_controller(model, Arm2DOFEnv("quintic"), Lambda=20.0, H=5.0, A=0.01)
    noise = make_noise(Arm2DOFEnv("quintic"), sigma_init=0.0, total_frames=192, frames_per_batch=96)
    collector = make_collector(partial(_wrapped_arm, controller), controller, noise, frames_per_batch=96,
                               total_frames=192, num_workers=2)
    try:
        batches = iter(collector)
        next(batches)
        model.energy_scale = 1e-3
        controller.set_gains(H=2.0)
        collector.update_policy_weights_()
        batch = next(batches)
    finally:
        collector.shutdown()
    inputs = batch.select(*controller.in_keys, strict=False).clone()
    expected = controller(inputs)["action"]
    assert torch.allclose(batch["action"], expected, rtol=1e-4, atol=1e-6), (batch["action"] - expected).abs().max()


def _wrapped_arm(controller):
    return controller.wrap_env(Arm2DOFEnv("quintic", batch_size=4))


@pytest.mark.slow
def test_api_doc_deployment_example_runs(tmp_path, tiny_paper_run):
    """docs/api.md "Deploying the controller": compile and export a trained run's controller, as written there."""
    code = _doc_block("## Deploying the controller")
    code = code.replace("outputs/.../checkpoint.pt", str(tiny_paper_run / "checkpoint.pt"))
    code = code.replace('"controller.pt2"', repr(str(tmp_path / "controller.pt2")))
    # graph capture (what a break in the step would fail) without inductor's C++ build, 20 s of the suite here;
    # benchmarks/perf.py compiles the same step with the default backend
    compiled = "torch.compile(step, fullgraph=True)"
    assert compiled in code
    code = code.replace(compiled, 'torch.compile(step, fullgraph=True, backend="aot_eager")')
    namespace: dict = {}
    exec(compile(code, "docs/api.md", "exec"), namespace)
    assert namespace["u"].shape == (1, 2) and torch.isfinite(namespace["u"]).all()


@pytest.mark.slow
def test_multirun_sweep_with_the_joblib_launcher(tmp_path, monkeypatch):
    """The README's sweep: Hydra multirun over seeds, run by the joblib launcher, one eval.json per job."""
    from llearn_torchrl import train

    # the command's entry point and Hydra's parsing in this process (the jobs run in joblib's worker processes);
    # --config-path: the package's configs by file, as `python -m` finds them; no logging setup in this process
    # (one test reference: the jobs' scoring is not under test here)
    monkeypatch.setattr(sys, "argv", ["train", "-m", f"--config-path={CONFIGS}", "+env=arm2dof", "algo=oracle",
                                      "env.trajectory=quintic", "env.test_trajectories=[quintic]", "seed=0,1",
                                      "logger=none", "plot=false", "progress=false", "hydra/launcher=joblib",
                                      "hydra.launcher.n_jobs=2", f"hydra.sweep.dir={tmp_path}",
                                      "hydra/hydra_logging=disabled"])
    monkeypatch.chdir(tmp_path)
    train.main()
    results = [json.loads((tmp_path / job / "eval.json").read_text()) for job in ("0", "1")]
    assert [r["seed"] for r in results] == [0, 1] and all(r["algo"] == "oracle" for r in results)


@pytest.mark.slow
def test_training_improves_tracking_and_its_log_round_trips_through_the_fit(tmp_path):
    """The real trainer on the shipped arm, seeded and small (2,000 plant steps, 450 updates in three rounds): on two
    test references that neither training nor selection saw, the learned model tracks at least 20x better than the
    same DeLaN at its initial weights and 2x better than no model, with the same gains (measured here on 2026-12-24:
    690x and 302x, 17x and 12.5x on the quintic and the fast sine).

    The run's log (``save_dataset=true``: every plant step in the format of docs/data.md) then goes through the
    offline fit and drives a controller with the rule's gains: logs -> fit -> controller, end to end. Measured here
    on the fast sine (2026-12-24): 1.14x the run's own online-trained model, 2.9x the same-gains oracle and 10.7x
    better than no model, from 1,600 logged training samples and 700 updates. (The 20 s chirp, which this test used
    before the 10 s fast sine took its place to halve the rollouts, gave 0.95x, 2.1x and 13.6x.)"""
    from llearn_torchrl.data import load_dataset
    from llearn_torchrl.evaluation import evaluate_controllers
    from llearn_torchrl.fit import _workspace, fit_model, load_fitted_controller, save_model
    from llearn_torchrl.models import ModelFree
    from llearn_torchrl.trainers.factories import make_controller

    _run(tmp_path, "+env=arm2dof", ONE_VALIDATION, "collector.total_frames=2000", "collector.iterations=2",
         "algo.updates_per_iteration=150", "env.test_trajectories=[quintic,fast_sine]", "algo.ablations=[untrained,modelfree]",
         "algo.fit_tolerance=null", "algo.final_fit.chunks=0",  # the fixed count its figures above were measured at
         "save_dataset=true", "logger=none", "plot=false", "progress=false")
    result = json.loads((tmp_path / "eval.json").read_text())
    for name in ("quintic", "fast_sine"):
        learned = result["test"][name]["rmse"]
        assert 20 * learned < result["ablations"]["untrained"][name]["rmse"], result
        assert 2 * learned < result["ablations"]["modelfree"][name]["rmse"], result

    log = load_dataset(tmp_path / "dataset.npz")
    assert len(log) == result["samples"] == 2000 and log.has_ground_truth
    fit = fit_model(log, updates=700, progress=False)
    assert fit.metrics["torque_mse"] * 10 < fit.metrics["untrained_torque_mse"]
    save_model(tmp_path / "model.pt", fit.model, fit.model_kwargs, extra={"workspace": _workspace(fit.train)})
    env = make_env("arm2dof", TrajectoryStack([reference("arm2dof", "fast_sine")] * 3), batch_size=3)
    fitted, _ = load_fitted_controller(tmp_path / "model.pt", env)
    gains = {k: v for k, v in fitted.gains().items() if k in ("Lambda", "H", "A", "alpha")}
    rows = {"fitted": fitted, "oracle": make_controller(TwoLinkArm(), env, **gains),
            "none": make_controller(ModelFree(2), env, **gains)}
    scores = {k: v.metrics["fast_sine"]["rmse"] for k, v in evaluate_controllers(env, rows, ["fast_sine"]).items()}
    online = result["test"]["fast_sine"]["rmse"]
    assert scores["fitted"] < 2.5 * online and scores["fitted"] < 6 * scores["oracle"], (scores, online)
    assert 3 * scores["fitted"] < scores["none"], scores


def test_an_oracle_run_writes_its_rollouts_as_a_dataset(tmp_path):
    from llearn_torchrl.data import load_dataset

    result = _run(tmp_path, "+env=arm2dof", "algo=oracle", "env.test_trajectories=[quintic,fast_sine]", "save_dataset=true",
                  "logger=none", "plot=false", "progress=false")
    log = load_dataset(tmp_path / "dataset.npz")
    assert len(log) == result["test_steps"] == 480 + 480 and log.episode_ids.tolist() == [0, 1] and log.has_ground_truth
