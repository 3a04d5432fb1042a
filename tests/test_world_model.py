"""The world model (LagrangianWorldModel), the MPPI policy on it and algo=mppi's command."""
import json

import pytest
import torch
from _cli import run_in_process
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from llearn_torchrl.envs import Arm2DOFEnv, SineTrajectory, TwoLinkArm
from llearn_torchrl.evaluation import evaluate_suite
from llearn_torchrl.models import InverseDynamicsMLP
from llearn_torchrl.planning import LagrangianWorldModel, MPPIPolicy

torch.set_num_threads(1)


def _world(model=None, **kwargs):
    return LagrangianWorldModel(TwoLinkArm() if model is None else model, control_dt=1 / 48, action_low=-30.0,
                                action_high=30.0, **{"horizon": 4, **kwargs})


@pytest.mark.parametrize("integrator, substeps, tolerance", [("rk4", 5, 1e-5), ("euler", 1, 0.1)])
def test_steps_match_the_plant_given_the_true_model(integrator, substeps, tolerance):
    plant = Arm2DOFEnv("lissajous", batch_size=3)
    world = _world(integrator=integrator, substeps=substeps)  # no prior, action_scale 1: the action is the force
    plant.reset()
    gen = torch.Generator().manual_seed(0)
    worst = 0.0
    for _ in range(24):
        obs = plant.measure()
        u = 2.0 * torch.randn(3, 2, generator=gen)
        start = world.reset(TensorDict(dict(obs), batch_size=[3]))
        imagined = world.step(start.set("action", u))["next"]
        plant.advance(u)
        real = plant.measure()
        worst = max(worst, float((imagined["q"] - real["q"]).abs().max()), float((imagined["qdot"] - real["qdot"]).abs().max()))
        assert torch.allclose(imagined["time"], real["time"])
    assert worst < tolerance
    assert worst > 0 or integrator == "rk4"  # euler is an approximation: the comparison is not vacuous


def test_specs_and_an_inverse_only_model_is_refused():
    check_env_specs(_world(batch_size=(3,)))
    with pytest.raises(TypeError, match="ForwardDynamicsMLP"):
        _world(InverseDynamicsMLP(2))


def test_the_reward_is_minus_the_tracking_cost():
    world = _world(weights=(1.0, 0.0, 0.0))
    start = world.reset(TensorDict({"q_ref": torch.tensor([[0.3, -0.4]])}, batch_size=[1]))
    # the arm at rest hanging down under zero force stays put: the cost is the reference's distance from 0
    out = world.step(start.set("action", world.dynamics.prior or torch.zeros(1, 2)))["next"]
    assert out["reward"].item() == pytest.approx(-(0.3**2 + 0.4**2), rel=1e-4)


def test_the_planner_on_the_true_model_tracks_better_than_zero_torque():
    ref = SineTrajectory([0.4, 0.3], [1.0, 1.5], duration=0.5)
    world = _world(action_scale=10.0, horizon=4)
    policy = MPPIPolicy(world, num_candidates=64, top_k=8, optim_steps=3)
    planned = evaluate_suite(Arm2DOFEnv(ref, batch_size=1), policy).mean("rmse")
    idle = evaluate_suite(Arm2DOFEnv(ref, batch_size=1), lambda td: td.set("action", torch.zeros(1, 2))).mean("rmse")
    assert planned < 0.5 * idle


def test_tiny_mppi_run_writes_eval_json(tmp_path):
    out = run_in_process(
        tmp_path, "+env=arm2dof", "algo=mppi", "logger=none", "plot=false", "progress=false",
        "collector.total_frames=600", "algo.build.iterations=1", "algo.build.updates_per_iteration=5",
        "algo.build.planner.horizon=1", "algo.build.planner.optim_steps=1", "algo.build.planner.num_candidates=4",
        "algo.build.planner.top_k=2", "env.test_trajectories=[quintic]",
    )
    saved = json.loads((tmp_path / "eval.json").read_text())
    assert saved["algo"] == "mppi" and saved["rmse"] == out["rmse"] < 1.0
    assert saved["samples"] == saved["identification_steps"] + saved["collected"] + saved["validation_steps"] <= 600
    assert json.loads((tmp_path / "mppi.json").read_text())["world_model"] == "delan"


def test_the_doc_example_runs():
    from pathlib import Path

    text = (Path(__file__).parents[1] / "docs" / "world_model.md").read_text()
    namespace: dict = {}
    exec(compile(text.split("```python", 1)[1].split("```", 1)[0], "docs/world_model.md", "exec"), namespace)
    assert namespace["result"].plant_steps == 24
