import json
import math
import sys
from pathlib import Path

import pytest
import torch
from _cli import ONE_VALIDATION, run_in_process

from llearn_torchrl.baselines import PIDPolicy, evaluate_pid, load_baseline, make_pid, pid_costs, train_pid, tune_pid
from llearn_torchrl.envs import Arm2DOFEnv, arm_trajectory
from llearn_torchrl.evaluation import evaluate_tracking

ROOT = Path(__file__).resolve().parents[1]
BASE = ["env.trajectory=quintic", "progress=false", "threads=1"]
TINY = {
    "pid": ["algo.popsize=1", "algo.maxiter=0"],  # the initial population only: 6 arms, one batched rollout
    "sac": ["collector.total_frames=96", "algo.frames_per_batch=48", "algo.init_random_frames=48", "algo.batch_size=32",
            "algo.hidden_sizes=[32,32]"],
    "sb3": ["collector.total_frames=96", "algo.learning_starts=48", "algo.batch_size=32", "algo.net_arch=[32,32]"],
}
TINY["td3"], TINY["sb3_sac"], TINY["sb3_td3"] = TINY["sac"], TINY["sb3"], TINY["sb3"]


def _run(tmp_path, *overrides):
    run_in_process(tmp_path, *overrides, f"hydra.run.dir={tmp_path}")
    return json.loads((tmp_path / "eval.json").read_text())


@pytest.fixture(autouse=True)
def _one_thread():
    # the batched rollouts are many tiny ops: on a shared 2-core machine a second thread only contends
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def _short_arm(batch_size=(), duration=1.0):
    return Arm2DOFEnv(arm_trajectory("quintic", move_time=min(0.5, duration), duration=duration), batch_size=batch_size)


@pytest.mark.parametrize("algo", ["pid", "sac", "td3", "sb3_sac", "sb3_td3"])
@pytest.mark.slow
def test_tiny_baseline_run_writes_the_common_outputs(tmp_path, algo):
    result = _run(tmp_path, "+env=arm2dof", f"algo={algo}", "logger=csv" if algo == "sac" else "logger=none",
                  *BASE, *TINY[algo])
    assert {"env", "trajectory", "algo", "seed", "samples", "rmse", "itae", "train_time_s"} <= result.keys()
    assert result["algo"] == algo and result["trajectory"] == "quintic" and result["train_time_s"] > 0
    assert (tmp_path / "tracking.png").stat().st_size > 10_000
    state = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    assert state["algo"] == algo and state["eval"]["rmse"] == result["rmse"]
    policy, eval_env, _ = load_baseline(tmp_path / "checkpoint.pt")  # the saved policy scores what eval.json says
    assert evaluate_tracking(eval_env, policy)[0]["rmse"] == pytest.approx(result["rmse"], rel=1e-5)
    if algo == "pid":
        # the saved gains reproduce the reported figures; samples count the steps the search simulated
        assert result["samples"] == result["de"]["nfev"] * 480
        metrics, _, _ = evaluate_pid(Arm2DOFEnv("quintic"), **state["baseline"]["gains"])
        assert metrics["rmse"] == pytest.approx(result["rmse"], rel=1e-5)
        assert metrics["rmse"] == pytest.approx(result["de"]["cost"], rel=1e-4)
    else:
        assert result["samples"] == 96
    if algo == "sac":
        assert list(tmp_path.rglob("*.csv")), "csv logger wrote nothing"
    if algo.startswith("sb3"):
        assert (tmp_path / f"{algo[4:]}.zip").is_file()


def test_tiny_td3_on_the_crazyflie(tmp_path):
    result = _run(tmp_path, "+env=crazyflie", "algo=td3", "env.trajectory=step", "env.num_envs=2", "logger=none",
                  "plot=false", "progress=false", "threads=1", *TINY["td3"])
    assert result["env"] == "crazyflie" and result["samples"] == 96


def test_de_beats_hand_tuned_gains_and_matches_the_evaluation():
    ranges = {"kp_range": [10.0, 3000.0], "ki_range": [1.0, 3000.0], "kd_range": [0.1, 100.0]}
    tuning = tune_pid(lambda b: _short_arm(b), 2, popsize=3, maxiter=4, seed=1, **ranges)
    hand = float(pid_costs(_short_arm(), [400.0, 200.0], [200.0, 100.0], [40.0, 15.0])[0])
    assert tuning.cost < hand
    assert tuning.nfev == 18 * (tuning.nit + 1) and tuning.steps == tuning.nfev * 48
    for name, key in (("Kp", "kp_range"), ("Ki", "ki_range"), ("Kd", "kd_range")):
        lo, hi = ranges[key]
        assert all(lo <= g <= hi for g in getattr(tuning, name))
    metrics, _, _ = evaluate_pid(_short_arm(), tuning.Kp, tuning.Ki, tuning.Kd)
    assert metrics["rmse"] == pytest.approx(tuning.cost, rel=1e-4)


def test_batched_costs_are_per_system():
    env = _short_arm(batch_size=3)
    costs = pid_costs(env, torch.tensor([[400.0, 200.0], [0.0, 0.0], [400.0, 200.0]]), torch.zeros(3, 2),
                      torch.tensor([[40.0, 15.0], [0.0, 0.0], [40.0, 15.0]]))
    assert costs[0] == pytest.approx(costs[2]) and costs[1] > 3 * costs[0]  # row 1: no control, the arm hangs
    single = float(pid_costs(_short_arm(), [400.0, 200.0], [0.0, 0.0], [40.0, 15.0])[0])
    assert costs[0] == pytest.approx(single, rel=1e-5)


def test_pid_integral_resets_at_every_episode_start():
    env = _short_arm(duration=0.25)  # 12 steps per episode
    pid = make_pid(env, Kp=[50.0, 50.0], Ki=[500.0, 500.0], Kd=[5.0, 5.0])
    with torch.no_grad():
        rollout = pid.wrap_env(env).rollout(30, pid, break_when_any_done=False)
    starts = rollout["is_init"].squeeze(-1).nonzero().flatten().tolist()
    assert starts == [0, 12, 24]
    e = rollout["q_ref"] - rollout["q"]
    for k in starts:  # the integral starts again from zero: one step of e dt
        assert torch.allclose(rollout["next", "pid_integral"][k], e[k] * env.control_dt)
    assert torch.allclose(rollout["next", "pid_integral"][11], e[:12].sum(0) * env.control_dt, atol=1e-6)


def test_pid_errors_say_what_was_expected():
    env = Arm2DOFEnv("quintic")
    pid = make_pid(env, Kp=1.0, Ki=0.0, Kd=0.0)
    with pytest.raises(KeyError, match="wrap_env"):
        env.rollout(2, pid)
    with pytest.raises(ValueError, match="non-negative"):
        PIDPolicy([-1.0, 1.0], 0.0, 0.0, control_dt=0.02)
    with pytest.raises(ValueError, match="pass n_dof"):
        PIDPolicy(1.0, 0.0, 0.0, control_dt=0.02)
    with pytest.raises(ValueError, match="metric 'rmse' or 'itae'"):
        tune_pid(lambda b: _short_arm(b), 2, kp_range=[1, 2], ki_range=[1, 2], kd_range=[1, 2], metric="mse")
    with pytest.raises(ValueError, match="0 < low < high"):
        tune_pid(lambda b: _short_arm(b), 2, kp_range=[0, 2], ki_range=[1, 2], kd_range=[1, 2])
    with pytest.raises(ValueError, match="search_ranges.crazyflie"):
        train_pid(env_name="crazyflie", trajectory="step", search_ranges={"arm2dof": {}}, progress=False)


def test_interrupted_torchrl_run_resumes_without_repeating_a_sample():
    """Stop SAC after its second batch, restart from the saved state: the budget is met, no frame collected twice."""
    from llearn_torchrl.baselines.rl import train_rl

    kwargs = dict(env_name="arm2dof", trajectory="quintic", num_envs=2, total_frames=192, frames_per_batch=48,
                  init_random_frames=48, batch_size=32, hidden_sizes=[16], progress=False)
    saved = {}

    class Interrupted(Exception):
        pass

    def stop_after_two(frames, get_state):
        saved.update(get_state())
        assert saved["frames"] == frames
        if frames == 96:
            raise Interrupted

    with pytest.raises(Interrupted):
        train_rl("sac", **kwargs, on_batch=stop_after_two)
    seen = []
    run = train_rl("sac", **kwargs, resume_state=dict(saved), on_batch=lambda frames, get: seen.append(frames))
    assert seen == [144, 192] and run.summary["samples"] == 192
    assert run.summary["updates"] == 192  # utd 1 from the first batch on: the 48 random frames fill one batch


def test_torchrl_state_is_saved_every_checkpoint_every_frames_and_at_the_end(tmp_path, monkeypatch):
    """A state holds the whole replay buffer: it is written when a multiple of algo.checkpoint_every frames is
    crossed and after the last batch, not after every 48-frame batch; a resume may change the cadence."""
    from hydra import compose, initialize_config_dir

    import llearn_torchrl.train as train

    saves, save = [], train.save_atomic

    def recording_save(obj, path):
        saves.append((Path(path).name, obj.get("trainer", {}).get("frames")))
        save(obj, path)

    monkeypatch.setattr(train, "save_atomic", recording_save)
    overrides = ["+env=arm2dof", "algo=td3", *BASE, *TINY["td3"], "collector.total_frames=240", "logger=none",
                 "plot=false"]
    with initialize_config_dir(str(ROOT / "llearn_torchrl" / "configs"), version_base="1.3"):
        train.run(compose("config", overrides=[*overrides, "algo.checkpoint_every=100"]), tmp_path)
        assert saves == [("state.pt", 144), ("state.pt", 240), ("checkpoint.pt", None)]
        (tmp_path / "eval.json").unlink()
        saves.clear()
        again = train.run(compose("config", overrides=[*overrides, "algo.checkpoint_every=50", "resume=true"]), tmp_path)
    assert again["samples"] == 240 and saves == [("checkpoint.pt", None)]  # nothing left to collect


@pytest.mark.parametrize("algo", ["td3", "sb3_td3"])
def test_resume_true_continues_a_baseline_from_its_state(tmp_path, algo):
    """A finished run's state.pt resumed with resume=true: nothing left to collect, same samples, same outputs."""
    tiny = [*BASE, *TINY[algo], "logger=none", "plot=false"] + (["algo.checkpoint_every=48"] if algo.startswith("sb3") else [])
    first = _run(tmp_path, "+env=arm2dof", f"algo={algo}", *tiny)
    assert (tmp_path / "state.pt").is_file()
    state = torch.load(tmp_path / "state.pt", weights_only=False)
    assert state["trainer"]["frames"] == 96
    (tmp_path / "eval.json").unlink()
    again = _run(tmp_path, "+env=arm2dof", f"algo={algo}", *tiny, "resume=true")
    assert again["samples"] == first["samples"] == 96
    assert again["train_time_s"] == pytest.approx(first["train_time_s"], rel=0.5)


def test_interrupted_sb3_run_keeps_its_progress_log(tmp_path):
    """SB3 reopens progress.csv with "w+": a resumed run must keep the rows up to its checkpoint, and none past it."""
    import csv
    import shutil

    from llearn_torchrl.baselines.sb3 import _MODEL_FILE, _REPLAY_FILE, train_sb3

    # a tight error bound ends the random warm-up's episodes within a few steps, so SB3 logs rows in 96 steps
    kwargs = dict(env_name="arm2dof", trajectory="quintic", env_kwargs={"max_tracking_error": 0.02}, total_frames=144,
                  learning_starts=48, batch_size=32, net_arch=[16], log_dir=tmp_path, checkpoint_every=48)
    first = {}

    class Killed(Exception):
        pass

    def kill_at_96(state):  # as if killed just before the 96-step checkpoint: the 48-step one is the last on disk
        if state["frames"] == 48:
            first.update(state)
            for name in (_MODEL_FILE, _REPLAY_FILE):
                shutil.copy(tmp_path / name, tmp_path / f"at48-{name}")
        if state["frames"] == 96:
            for name in (_MODEL_FILE, _REPLAY_FILE):
                shutil.move(tmp_path / f"at48-{name}", tmp_path / name)
            raise Killed

    def logged_steps():
        with (tmp_path / "sb3" / "progress.csv").open() as f:
            return [int(row["time/total_timesteps"]) for row in csv.DictReader(f)]

    with pytest.raises(Killed):
        train_sb3("td3", **kwargs, on_checkpoint=kill_at_96)
    before = logged_steps()
    kept = [s for s in before if s <= 48]
    assert kept and len(kept) < len(before), f"expected rows on both sides of the 48-step checkpoint, got {before}"
    run = train_sb3("td3", **kwargs, resume_state=first)
    after = logged_steps()
    assert run.summary["samples"] == 144 and after[:len(kept)] == kept
    assert after == sorted(after) and len(set(after)) == len(after) and after[-1] > 96


# ---- levelled RL (issue 9): the split protocol through algo.build, residual SAC, the sweep config
LEVEL_TINY = [ONE_VALIDATION, "collector.total_frames=400", "algo.frames_per_batch=48", "algo.init_random_frames=48",
              "algo.batch_size=32", "algo.hidden_sizes=[16]", "env.num_envs=2", "algo.build.validations=1",
              "env.test_trajectories=[quintic]", "progress=false", "plot=false", "threads=1", "logger=none"]


def _ones_view(**kwargs):
    from llearn_torchrl.baselines.common import LevelledView

    ones = [1.0, 1.0]
    return LevelledView({"position": ones, "velocity": ones, "acceleration": ones}, **kwargs)


def test_levelled_view_sees_the_reference_ahead_and_its_reward_does_not_saturate():
    from torchrl.envs import TransformedEnv

    env = TransformedEnv(Arm2DOFEnv("sine"), _ones_view(center=[0.0, 1.0], half_range=[5.0, 2.0], lookahead=2,
                                                        lookahead_stride=3, reward="abs", reward_scale=0.05))
    td = env.reset()
    base = env.base_env
    h = 3 * base.control_dt
    expected = (base.trajectory(td["time"].double() + h)[0].float() - td["q_ref"]) / h
    torch.testing.assert_close(td["observation"][14:16], expected)  # the first lookahead point, (q_d(t+h) - q_d) / h
    nxt = env.step(td.set("action", torch.tensor([1.0, -1.0])))["next"]
    torch.testing.assert_close(nxt["u_applied"], torch.tensor([5.0, -1.0]))  # u = center + half_range * a
    # linear in the error: 0.05 rad costs 1 / n per coordinate against 0; the old exp(-e^2/0.5^2) differs by 1 %
    view = env.transform
    small = view._error_cost(torch.tensor([[0.05, 0.0]]), 0.05) - view._error_cost(torch.zeros(1, 2), 0.05)
    assert float(small) == pytest.approx(0.5)
    view.reward = "log"  # the default: log(1 + |e| / s), as sharp at 0 and bounded in growth
    assert float(view._error_cost(torch.tensor([[0.05, 0.0]]), 0.05)) == pytest.approx(0.5 * math.log(2.0))
    # a terminated step is worth staying there forever, so ending the episode never pays
    lost = nxt.clone().set("terminated", torch.ones(1, dtype=torch.bool))
    assert float(view._call(lost)["reward"]) == pytest.approx(float(view._call(nxt.clone())["reward"]) / (1 - 0.99))


def test_residual_view_adds_the_action_to_the_law():
    from torchrl.envs import TransformedEnv

    from llearn_torchrl.models import ModelFree
    from llearn_torchrl.modules import LyapunovController

    law = LyapunovController(ModelFree(2), 20.0, 5.0, action_low=-30, action_high=30)
    env = TransformedEnv(Arm2DOFEnv("sine"), _ones_view(center=[0.0, 0.0], half_range=[1.0, 1.0], law=law))
    td = env.reset()
    td["q"] = td["q"] + 0.1  # off the reference: the law pushes back
    u_law = law.control(*(td[k] for k in ("q", "qdot", "q_ref", "qdot_ref", "qddot_ref")))[0]
    applied = env.transform._inv_call(td.clone().set("action", torch.tensor([0.5, -0.5])))["action"]
    torch.testing.assert_close(applied, u_law + torch.tensor([0.5, -0.5]))
    assert u_law.abs().min() > 1.0


def _check_levelled(result: dict, algo: str) -> None:
    assert result["protocol"] == "split" and result["algo"] == algo and list(result["test"]) == ["quintic"]
    assert result["samples"] == result["identification_steps"] + result["collected"] + result["validation_steps"]
    assert result["samples"] <= 400 and 0 < result["validation_steps"] <= 240 and "rmse" in result["validation"]
    assert ("law_gains" in result["scales"]) == (algo == "residual_sac")


@pytest.mark.parametrize("algo", [("algo=sac", "algo.level=true"), ("algo=residual_sac",), ("algo=td3", "algo.level=true")],
                         ids=["sac", "residual_sac", "td3"])
def test_tiny_levelled_rl_on_the_crazyflie_counts_every_plant_step(tmp_path, algo):
    """Issue 9's levelled RL (and residual SAC, on the model-free law) on the drone: the split protocol through
    algo.build on the PyBullet quadrotor, with every plant step counted: excitation, collection and the validation
    rollout (which may end early when the actor loses the attitude, so the run can report fewer steps than it was
    allowed)."""
    result = _run(tmp_path, "+env=crazyflie", *algo, "collector.total_frames=400",
                  "algo.frames_per_batch=48", "algo.init_random_frames=48", "algo.batch_size=32", "algo.utd_ratio=0.1",
                  "algo.hidden_sizes=[16]", "env.num_envs=2", "algo.build.validations=1", "env.test_trajectories=[sine]",
                  "progress=false", "plot=false", "threads=1", "logger=none")
    assert result["env"] == "crazyflie" and result["protocol"] == "split" and list(result["test"]) == ["sine"]
    assert result["validation_trajectory"] == ["validation_attitude"] and result["train_trajectory"] == "random_attitude"
    assert result["samples"] == result["identification_steps"] + result["collected"] + result["validation_steps"]
    assert 0 < result["identification_steps"] and 0 < result["validation_steps"] and result["samples"] <= 400
    assert result["collected"] > 0 and result["updates"] > 0 and "rmse" in result["validation"]
    assert ("law_gains" in result["scales"]) == (algo[0] == "algo=residual_sac")


def test_the_rl_sweep_composes_and_scores_on_validation():
    pytest.importorskip("hydra_plugins.hydra_optuna_sweeper")  # the [sweep] extra: its config group comes with it
    from _cli import CONFIGS
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=CONFIGS, version_base="1.3"):
        cfg = compose("config", overrides=["+env=arm2dof", "algo=sac", "algo.level=true", "+sweep=rl"],
                      return_hydra_config=True)
    assert cfg.objective == "validation.rmse" and cfg.protocol == "split" and cfg.hydra.sweeper.n_trials == 20
    assert {"algo.lr", "algo.batch_size", "algo.tau", "algo.build.reward_scale"} <= set(cfg.hydra.sweeper.params)
    assert "optuna" in cfg.hydra.sweeper._target_.lower()


@pytest.mark.parametrize("algo, sweep", [(("algo=sac", "algo.level=true"), "rl"), (("algo=residual_sac",), "rl"),
                                         (("algo=td3", "algo.level=true"), "rl"), (("algo=llearn",), "llearn")])
def test_every_swept_setting_is_a_key_of_its_method_and_the_budget_is_shared(algo, sweep):
    """A typo in a sweep's search space would add a key no run reads (Hydra's `+` is not needed for a sweeper param
    that does not exist, so nothing else catches it): every swept key must exist in the method's own config."""
    pytest.importorskip("hydra_plugins.hydra_optuna_sweeper")
    from _cli import CONFIGS
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    with initialize_config_dir(config_dir=CONFIGS, version_base="1.3"):
        plain = compose("config", overrides=["+env=arm2dof", *algo])
        cfg = compose("config", overrides=["+env=arm2dof", *algo, f"+sweep={sweep}"], return_hydra_config=True)
    missing = [key for key in cfg.hydra.sweeper.params if OmegaConf.select(plain, key) is None]
    assert not missing, f"configs/sweep/{sweep}.yaml sweeps keys that algo {algo} does not have: {missing}"
    assert cfg.collector.total_frames == 10000 and cfg.objective == "validation.rmse" and cfg.seed == plain.seed


@pytest.mark.slow
def test_two_trial_residual_sac_sweep_selects_on_validation_with_every_step_counted(tmp_path, monkeypatch):
    # each trial is a tiny levelled run end to end (algo.build, split protocol, the test references scored); the
    # residual one, so the law is under test too (the plain levelled SAC differs only by the LevelledView's center)
    pytest.importorskip("hydra_plugins.hydra_optuna_sweeper")
    from _cli import CONFIGS

    from llearn_torchrl import train

    # in-process (no new interpreter's imports); --config-path: the package's configs by file, as `python -m` finds them
    monkeypatch.setattr(sys, "argv", ["train", "--multirun", f"--config-path={CONFIGS}", "+env=arm2dof",
                                      "algo=residual_sac", "+sweep=rl", *LEVEL_TINY, "hydra.sweeper.n_trials=2",
                                      "hydra.sweeper.sampler.n_startup_trials=2",
                                      f"hydra.sweep.dir={tmp_path / 'sweep'}", "hydra/job_logging=disabled",
                                      "hydra/hydra_logging=disabled"])
    train.main()
    best = (tmp_path / "sweep" / "optimization_results.yaml").read_text()
    trials = [json.loads((d / "eval.json").read_text()) for d in sorted((tmp_path / "sweep").glob("[0-9]*"))]
    assert len(trials) == 2 and "best_value" in best
    for trial in trials:
        _check_levelled(trial, "residual_sac")
    state = torch.load(next((tmp_path / "sweep").glob("0/checkpoint.pt")), weights_only=False)
    assert state["kind"] == "levelled_rl" and state["residual"]
    assert min(t["validation"]["rmse"] for t in trials) == pytest.approx(float(best.split("best_value:")[1].split()[0]))
