"""Any robot through the command: the shipped tasks by name, and a user's own class and YAML with no code edited."""
import json
import sys
import textwrap
from pathlib import Path

import pytest
import torch
from _cli import CONFIGS, run_in_process

from llearn_torchrl import train
from llearn_torchrl.checkpoint import load_controller
from llearn_torchrl.envs.registry import ENVS, make_task
from llearn_torchrl.envs.task import TrackingTask

ROOT = Path(__file__).resolve().parents[1]

DOC = (ROOT / "docs" / "api.md").read_text().split("## Your own system", 1)[1]
USER_TASK = DOC.split("```python", 1)[1].split("```", 1)[0]  # the class of docs/api.md, as written there
USER_YAML = DOC.split("```yaml", 1)[1].split("```", 1)[0]


@pytest.mark.slow
def test_a_users_own_task_trains_from_the_command_with_a_yaml_beside_its_class(tmp_path, monkeypatch):
    """docs/api.md's "Your own system", as written there: the class, the YAML and the command."""
    (tmp_path / "my_robot.py").write_text(textwrap.dedent(USER_TASK))
    (tmp_path / "conf" / "env").mkdir(parents=True)
    (tmp_path / "conf" / "env" / "my_robot.yaml").write_text(textwrap.dedent(USER_YAML))
    # the command's entry point and Hydra's parsing (hydra.searchpath included) in this process, without a new
    # interpreter's imports: PYTHONPATH=<the user's folder> becomes sys.path; --config-path: the package's configs
    # by file, as `python -m` finds them; no logging setup in this process
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "my_robot", raising=False)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", [
        "train", f"--config-path={CONFIGS}", "+env=my_robot", f"hydra.searchpath=[file://{tmp_path / 'conf'}]",
        f"hydra.run.dir={tmp_path / 'run'}", "algo.ablations=[oracle,modelfree]", "algo.updates_per_iteration=100",
        # a fixed count of updates, no final fit: the command and the roles are under test, not the fit
        "algo.fit_tolerance=null", "algo.final_fit.chunks=0",
        "logger=none", "plot=false", "progress=false", "hydra/job_logging=disabled", "hydra/hydra_logging=disabled"])
    train.main()
    result = json.loads((tmp_path / "run" / "eval.json").read_text())
    # the roles came from the task's own defaults; the budget was spent and counted
    assert result["env"] == "pendulum" and result["train_trajectory"] == "family"
    assert result["test_trajectories"] == ["swing"] and result["samples"] == 1500
    assert result["rmse"] < result["ablations"]["modelfree"]["swing"]["rmse"], (result["rmse"], result["ablations"])


@pytest.mark.parametrize("name", sorted(ENVS))
def test_every_shipped_task_names_its_references_and_builds_its_envs(name):
    task = make_task(name)
    assert isinstance(task, TrackingTask) and task.protocol["train"] in task.trajectories
    for role in ("validation", "test"):
        assert set(task.protocol[role]) <= set(task.trajectories)
    env = task.env(task.protocol["train"], batch_size=2)
    assert env.batch_size == (2,) and env.n_dof == len(task.angular) == task.true_model().n_dof
    env.close()
    if "random_mix" in task.trajectories:  # the box-filling training family: members start at rest where the plant does
        env = task.env("random_mix", batch_size=4)
        td = env.reset()
        torch.testing.assert_close(td["q"], td["q_ref"])
        assert td["qdot_ref"].abs().max() == 0
        env.close()
    with pytest.raises(ValueError, match="Unknown trajectory"):
        task.env("zigzag")


@pytest.mark.slow
def test_planar_three_links_from_the_command(tmp_path, monkeypatch, capsys):
    """With the options beyond the paper for chains (inertia-shaped noise, a learned energy factor, the multilinear
    potential basis) switched on; the same run then goes through benchmarks/refit_diagnosis.py (its buffer refitted
    fresh and warm, each model scored on the run's validation references with its gains), benchmarks/term_swap.py and
    benchmarks/buffer_fit.py (fresh fits on the buffer's slices, whose row counts must match the run's own counts)."""
    result = run_in_process(tmp_path, "+env=planar", "env.n_links=3", "collector.total_frames=1500", "collector.iterations=2",
                            "algo.updates_per_iteration=20", "env.test_trajectories=[fast_sine]",
                            "algo.noise_shape=inertia", "algo.model.learn_energy_scale=true",
                            "algo.model.potential_basis=multilinear", "algo.ablations=[oracle]",
                            "algo.fit_tolerance=null", "algo.final_fit.chunks=0",  # the fit is not under test here
                            "logger=none", "plot=false", "progress=false")
    assert result["env"] == "planar" and len(result["gains"]["Lambda"]) == 3
    assert result["samples"] == result["identification_steps"] + result["collected"] + result["validation_steps"] <= 1500
    assert result["ablations"]["oracle"]["fast_sine"]["rmse"] < 0.01
    trainer = torch.load(tmp_path / "state.pt", weights_only=False)["trainer"]
    assert "log_energy_gain" in trainer["model"]
    selected = torch.load(tmp_path / "checkpoint.pt", weights_only=False)["model_state"]["log_energy_gain"]
    assert result["energy_unit"] == pytest.approx(result["scales"]["inertia_scale"] * float(selected.exp()), rel=1e-5)
    # the basis's 27 weights trained (zero at first) and travel with the checkpoint, which rebuilds the same model
    kept_model, kept_state = load_controller(tmp_path / "checkpoint.pt")
    assert kept_state["model_kwargs"]["potential_basis"] == "multilinear"
    assert kept_model.model.potential_weights.shape == (27,) and kept_model.model.potential_weights.abs().sum() > 0
    assert result["noise_sigma_init"] == pytest.approx(trainer["noise"]["sigma_init"].tolist())
    # the noise is one acceleration for every joint, re-derived from the model (not 15 % of the 46 N m limits)
    sigma = trainer["noise"]["sigma_init"]
    assert torch.isfinite(sigma).all() and (sigma > 0).all() and (sigma == sigma[0]).all()
    assert not torch.isclose(sigma[0], torch.tensor(0.15 * 46.35), rtol=0.01)
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import refit_diagnosis

    kept, fresh, warm = refit_diagnosis.diagnose(tmp_path, updates=5)
    # the kept model is the run's: its validation RMSE is the one the run selected it by
    assert kept["updates"] == result["updates"] and kept["validation_rmse"] == pytest.approx(result["validation"]["rmse"])
    assert (fresh["model"], warm["model"]) == ("fresh refit of its buffer", "warm refit of its buffer")
    assert all(r["updates"] == 5 and r["validation_rmse"] > 0 for r in (fresh, warm))
    # benchmarks/term_swap.py on the same run: the rows, and hybrids that really take the true model's terms
    import term_swap

    rows = term_swap.diagnose(tmp_path, seeds=[7], refits=[(0.001, 5)], swaps=("", "G", "DCG"), spline_duration=3.0)
    assert [r["model"] for r in rows] == ["learned (the kept model)", "true G", "true D, C, G",
                                          "learned, refitted warm: 5 updates at lr 0.001"]
    learned, true_g, everything, refit = rows
    assert max(true_g["gravity_error"]) < 1e-5 < min(learned["gravity_error"])
    assert everything["ratios"]["spline_7"] == pytest.approx(1.0, rel=1e-3)  # every term the true model's: the oracle
    assert learned["ratios"]["spline_7"] > 0 and learned["fit_error"] > 0 and refit["fit_error"] > 0
    assert refit["gravity_error"] != learned["gravity_error"]  # the refit changed the model it scores
    # benchmarks/buffer_fit.py: fresh fits on the buffer's slices and on the true model's closed loop
    import buffer_fit

    model_free, untrained, kept_row, *fits = buffer_fit.diagnose(tmp_path, updates=[3], seeds=[7], spline_duration=3.0)
    # the ablation rows: no model predicts no torque (error 1 along the splines) and has no loss to score
    assert model_free["model"] == buffer_fit.MODEL_FREE and model_free["reference_error"] == pytest.approx(1.0)
    assert all(v is None for v in model_free["force_error"].values())
    assert all(v > 0 for v in untrained["force_error"].values()) and untrained["updates"] == 0
    assert [r["model"] for r in fits] == ["fresh fit on whole buffer", "fresh fit on without the identification",
                                          "fresh fit on without the identification and iteration 1",
                                          f"fresh fit on {buffer_fit.TRUE_LOOP}"]
    whole, no_id, late, true_loop = (r["rows"] for r in fits)
    assert whole == result["transitions_stored"] and 0 < true_loop <= whole
    iteration_diverged = sum(h["diverged"] for h in trainer["history"])
    assert whole - no_id == result["identification_steps"] - (result["diverged_transitions"] - iteration_diverged)
    assert 0 < late < no_id < whole
    # the kept row scores the kept model on the same batches as term_swap's learned row
    assert kept_row["updates"] == result["updates"] and all(r["updates"] == 3 for r in fits)
    assert kept_row["force_error"]["whole buffer"] == pytest.approx(learned["fit_error"])
    assert kept_row["ratios"]["spline_7"] == pytest.approx(learned["ratios"]["spline_7"])
    assert kept_row["gravity_error"] == pytest.approx(learned["gravity_error"])  # G-hat at the same positions
    # along the splines: the true model's own inverse dynamics scores 0, the learned ones do not
    states = [torch.zeros(4, 3, dtype=torch.float64), torch.zeros(4, 3, dtype=torch.float64),
              torch.ones(4, 3, dtype=torch.float64)]
    true = make_task("planar", {"n_links": 3}).true_model()
    assert buffer_fit.reference_error(true, true, states) < 1e-6
    assert all(r["reference_error"] > 0 for r in (kept_row, *fits))
    table = buffer_fit.render([model_free, untrained, kept_row, *fits], seeds=[7]).splitlines()
    label = f"| `{tmp_path.parent.name}/{tmp_path.name}`"
    assert sum(line.startswith(label) for line in table) == 7 and "force error: whole buffer" in table[4]
    discriminates = model_free["ratios"]["spline_7"] >= 3.0
    assert table[-1].startswith("Discriminating splines") and ("['spline_7']; not" in table[-1]) == discriminates
    # a model variant beside the run's own DeLaN, on one data set: the chain inertia basis, the same fresh networks
    label, overrides = buffer_fit.parse_model("chain=inertia_basis:chain,inertia_rank:3,inertia_rows:null")
    assert (label, overrides) == ("chain", {"inertia_basis": "chain", "inertia_rank": 3, "inertia_rows": None})
    *_, own, chain = buffer_fit.diagnose(tmp_path, updates=[3], seeds=[7], spline_duration=3.0,
                                         models={label: overrides}, keep=["whole buffer"])
    assert (own["model"], chain["model"]) == ("fresh fit on whole buffer", "fresh fit on whole buffer, chain")
    assert own["ratios"] == pytest.approx(fits[0]["ratios"]) and chain["ratios"] != own["ratios"]
    assert list(chain["force_error"]) == ["whole buffer"] and chain["rows"] == whole
    kept, meta = load_controller(tmp_path / "checkpoint.pt")
    built = buffer_fit.variant(refit_diagnosis.fresh_copy(kept), meta["model_kwargs"], overrides).model
    assert built.inertia_basis == "chain" and torch.equal(built.mass_net[0].weight,
                                                          refit_diagnosis.fresh_copy(kept).model.mass_net[0].weight)
    with pytest.raises(ValueError, match="--sets"):
        buffer_fit.diagnose(tmp_path, updates=[3], seeds=[7], keep=["the whole buffer"])
    with pytest.raises(ValueError, match="--model"):
        buffer_fit.parse_model("chain=inertia_basis")


@pytest.mark.slow
def test_the_iiwa_from_the_command(tmp_path):
    """The iiwa task end to end through the command: the oracle at the rule's gains tracks the test suite; and an
    L-Learning run identifies the plant. (Open-loop excitation at 15 % of this URDF's 300 N m effort limits spins the
    1e-3 kg m^2 wrist past the 1 rad bound within a step, so the excitation backs off, lightest joints first, and
    the collection noise is capped where it ended.)"""
    result = run_in_process(tmp_path / "oracle", "+env=iiwa", "algo=oracle", "env.test_trajectories=[fast_sine]",
                            "logger=none", "plot=false", "progress=false")
    assert result["env"] == "iiwa" and len(result["gains"]["H"]) == 7
    assert result["test"]["fast_sine"]["rmse"] < 0.01
    run = run_in_process(tmp_path / "llearn", "+env=iiwa", "env.num_workers=1", "env.num_envs=2",
                         "collector.total_frames=1200", "collector.iterations=1", "algo.updates_per_iteration=300",
                         "algo.identification_fraction=0.2", "env.test_trajectories=[fast_sine]", "algo.ablations=[]",
                         # a fixed 300 updates per round at the former lr 0.003: this test is about identification (at
                         # lr 0.01, 300 updates leave a model whose validation rollouts diverge on this plant)
                         "algo.fit_tolerance=null", "algo.optim.lr=0.003", "algo.final_fit.chunks=0",
                         # no chain inertia basis: at n = 7 its eager updates doubled this test's time, and they are
                         # not what is under test
                         "algo.model.large_inertia_basis=null",
                         # force noise: what is capped where the excitation ended (an inertia-shaped one is sized
                         # from the model instead)
                         "algo.noise_shape=force", "logger=none", "plot=false", "progress=false")
    limit_share = 0.15 * 300.0
    assert run["identification_steps"] == 240 and max(run["excitation_sigma"]) > 0.5 * limit_share  # shoulder
    assert run["excitation_sigma"][-1] < 0.01 * limit_share  # the wrist, 1e-3 kg m^2
    assert run["noise_sigma_init"] == pytest.approx(run["excitation_sigma"])
