"""The ``device`` option: the CPU path here, CUDA where a GPU exists (those tests skip without one)."""
import json

import pytest
import torch
from _cli import run_in_process

from llearn_torchrl.envs import Arm2DOFEnv, RigidBodyTrackingEnv, SineTrajectory, TrajectoryStack, TwoLinkArm
from llearn_torchrl.evaluation import evaluate_suite
from llearn_torchrl.modules import LyapunovController
from llearn_torchrl.objectives import DeLaNLoss
from llearn_torchrl.trainers import (
    LLearningTrainer,
    make_collector,
    make_controller,
    make_model,
    make_noise,
    make_optimizer,
    make_replay_buffer,
)
from llearn_torchrl.trainers.factories import resolve_device

# the paper's protocol at a tiny budget (as tests/test_train.py's TINY)
TINY = ["+env=arm2dof", "protocol=paper", "collector.total_frames=96", "env.paper.iterations=2",
        "env.paper.updates_per_iteration=3", "env.trajectory=quintic", "algo.ablations=[]", "progress=false",
        "plot=false", "logger=none"]
cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


def test_resolve_device():
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(ValueError, match="expected one of"):
        resolve_device("tpu")


@pytest.mark.skipif(torch.cuda.is_available(), reason="the message is for machines without CUDA")
def test_cuda_without_a_gpu_is_one_clear_message(tmp_path):
    with pytest.raises(SystemExit, match="sees no CUDA device; use device=cpu"):
        run_in_process(tmp_path, *TINY, "device=cuda")


def _tiny_training(device):
    """Algorithm 1 at a doctest's budget with every component on ``device`` (``None``: the factories' defaults)."""
    torch.manual_seed(0)
    on = {} if device is None else {"device": device}
    ref = SineTrajectory(amplitude=0.3, frequency=1.0, duration=0.5, n_dof=2)
    make_env = lambda b=(): RigidBodyTrackingEnv(TwoLinkArm(), ref, action_limit=30.0, batch_size=b, **on)  # noqa: E731
    model = make_model(2, hidden_sizes=(8,)).to(device)
    controller = make_controller(model, make_env(), Lambda=20.0, H=5.0, A=0.01).to(device)
    env = controller.wrap_env(make_env(4))
    noise = make_noise(env, sigma_init=1.0, total_frames=96, frames_per_batch=48).to(device)
    trainer = LLearningTrainer(
        collector=make_collector(env, controller, noise, frames_per_batch=48, total_frames=96),
        loss_module=DeLaNLoss(model, control_dt=1 / 48).to(device), optimizer=make_optimizer(model, lr=1e-3),
        replay_buffer=make_replay_buffer(200, 32, **on), controller=controller,
        validation_env=controller.wrap_env(make_env()), updates_per_iteration=2, progress=False)
    trainer.collector.set_seed(0)
    summary = trainer.train()
    return summary, trainer.history[-1]["loss"], model


def test_tiny_training_on_device_auto_matches_the_default():
    """``device=auto`` trains where it resolves (the CPU here: the same figures as no device at all)."""
    device = resolve_device("auto")
    summary, loss, model = _tiny_training(device)
    reference, reference_loss, _ = _tiny_training(None)
    assert {p.device.type for p in model.parameters()} == {device.type}
    assert summary["samples"] == reference["samples"] == 144
    tolerance = 0 if device.type == "cpu" else 1e-3
    assert summary["rmse"] == pytest.approx(reference["rmse"], rel=tolerance)
    assert loss == pytest.approx(reference_loss, rel=tolerance)


def _suite_on(device):
    refs = TrajectoryStack({"slow": SineTrajectory(0.2, 1.0, 0.5, n_dof=2), "fast": SineTrajectory(0.2, 3.0, 0.25, n_dof=2)})
    env = Arm2DOFEnv(refs, batch_size=2, observation_noise=(1e-3, 1e-2), **({} if device is None else {"device": device}))
    controller = LyapunovController(TwoLinkArm(), 20.0, 5.0, A=0.01, action_low=-30, action_high=30)
    return env, evaluate_suite(env, controller.to(device or "cpu"))


def test_env_on_an_explicit_device_matches_the_default():
    """The torch plant built on ``resolve_device("auto")`` tracks as the default one (identically on the CPU)."""
    device = resolve_device("auto")
    env, on_device = _suite_on(device)
    _, default = _suite_on(None)
    assert env.measure()["q"].device.type == device.type
    assert on_device.plant_steps == default.plant_steps == 36
    for name, metrics in default.metrics.items():
        assert on_device.metrics[name]["rmse"] == pytest.approx(metrics["rmse"], rel=0 if device.type == "cpu" else 1e-4)


@cuda
def test_tiny_run_on_cuda_matches_the_cpu_run(tmp_path):
    on_gpu = run_in_process(tmp_path / "cuda", *TINY, "device=cuda")
    on_cpu = run_in_process(tmp_path / "cpu", *TINY, "device=cpu")
    assert on_gpu["samples"] == on_cpu["samples"]
    # float32 kernels differ between devices; a 2-iteration run stays within a few per cent of the CPU's
    assert on_gpu["rmse"] == pytest.approx(on_cpu["rmse"], rel=0.05)
    assert json.loads((tmp_path / "cuda" / "eval.json").read_text())["samples"] == on_gpu["samples"]


@cuda
def test_host_simulator_hands_cuda_observations():
    from llearn_torchrl.envs.registry import make_env

    env = make_env("crazyflie", "step", batch_size=2, device="cuda")
    obs = env.measure()
    assert obs["q"].device.type == "cuda" and env._q.device.type == "cpu"
    extra, terminated, truncated = env.advance(torch.zeros(2, 3, device="cuda"))
    assert terminated.device.type == truncated.device.type == extra["u_applied"].device.type == "cuda"
    assert env.rollout(3)["next", "q"].device.type == "cuda"
    env.close()
