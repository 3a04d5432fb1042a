"""L-Learning on a system of your own, from Python, without Hydra: a damped-free single pendulum.

The pendulum is defined here (not shipped): subclass ``LagrangianSystem`` with its ``terms``, wrap it in a
``RigidBodyTrackingEnv``, then assemble the trio (DeLaN + DeLaNLoss, LyapunovController, AnnealedGaussianNoise)
with the factories and run Algorithm 1 with the references in three roles: a random family to train on, one
reference to select the model with, and a reference neither has seen to score it (with the oracle on the same
gains beside it).

    python examples/pendulum.py --frames 3000
"""
from __future__ import annotations

import argparse
from functools import partial

import torch

from llearn_torchrl import (
    ChirpTrajectory,
    DeLaNLoss,
    LagrangianSystem,
    LLearningTrainer,
    RandomMultiSine,
    RigidBodyTrackingEnv,
    SineTrajectory,
    SmoothStart,
    evaluate_tracking,
    lyapunov_gains,
    make_collector,
    make_controller,
    make_model,
    make_noise,
    make_optimizer,
    make_replay_buffer,
)


class Pendulum(LagrangianSystem):
    """Point mass ``m`` on a massless rod of length ``l``; ``q`` = angle from the downward vertical."""

    n_dof = 1

    def __init__(self, mass: float = 0.5, length: float = 0.8, g: float = 9.81) -> None:
        super().__init__()
        self.mass, self.length, self.g = mass, length, g

    def terms(self, q, qdot):
        D = torch.full((*q.shape[:-1], 1, 1), self.mass * self.length**2, dtype=q.dtype)
        C = torch.zeros_like(D)
        G = self.mass * self.g * self.length * torch.sin(q)
        return D, C, G


def main(frames: int = 3000, iterations: int = 6, updates: int = 200, seed: int = 0) -> dict:
    """Train on a random reference family, select on a validation reference, score on a reference never seen."""
    torch.manual_seed(seed)
    train_family = RandomMultiSine(1, duration=4.0, amplitude=1.0, frequency=(0.5, 3.0), offset=(-0.5, 0.5),
                                   batch_size=10)
    validation = SmoothStart(SineTrajectory(amplitude=0.5, frequency=1.5, duration=4.0, offset=0.2), 1.0)
    test = SmoothStart(ChirpTrajectory(amplitude=0.6, frequency_start=0.5, frequency_end=3.0, duration=6.0, n_dof=1), 1.0)

    def make_env(reference, batch_size=()):
        return RigidBodyTrackingEnv(Pendulum(), reference, action_limit=5.0, batch_size=batch_size)

    test_env, validation_env = make_env(test), make_env(validation)
    model = make_model(1, hidden_sizes=(32, 32), energy_scale=0.3)  # the pendulum's m l^2 is 0.32 kg m^2
    # the gains from the model (the rule of llearn_torchrl.modules.gains), re-derived after every update round
    # sized at the configurations the training family visits, with the learned inertia there
    workspace = torch.linspace(-1.5, 1.5, 31).unsqueeze(-1)
    rule = partial(lyapunov_gains, q=workspace, control_dt=test_env.control_dt)
    controller = make_controller(model, test_env, **rule(model))
    train_env = controller.wrap_env(make_env(train_family, batch_size=10))
    per_batch = (frames // iterations - validation_env.horizon) // 10 * 10  # plant steps per iteration, validation included
    noise = make_noise(train_env, sigma_init=0.75, total_frames=iterations * per_batch, frames_per_batch=per_batch)
    trainer = LLearningTrainer(
        collector=make_collector(train_env, controller, noise, frames_per_batch=per_batch,
                                 total_frames=iterations * per_batch),
        loss_module=DeLaNLoss(model, control_dt=test_env.control_dt),
        optimizer=make_optimizer(model, lr=3e-3),
        replay_buffer=make_replay_buffer(frames, batch_size=256),
        controller=controller, validation_env=controller.wrap_env(validation_env), updates_per_iteration=updates,
        gain_rule=rule, progress=False,
    )
    summary = trainer.train()
    metrics, _ = evaluate_tracking(controller.wrap_env(test_env), controller)
    gains = {k: v for k, v in controller.gains().items() if k in ("Lambda", "H", "A")}
    oracle = make_controller(Pendulum(), test_env, **gains)  # the same law and gains on the true model
    oracle_metrics, _ = evaluate_tracking(oracle.wrap_env(test_env), oracle)
    print(f"L-Learning after {summary['samples']} plant steps: test RMSE {metrics['rmse']:.4g}, ITAE {metrics['itae']:.4g}")
    print(f"oracle (true model, same gains):  test RMSE {oracle_metrics['rmse']:.4g}, ITAE {oracle_metrics['itae']:.4g}")
    return {"llearn": metrics, "oracle": oracle_metrics, "summary": summary}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=3000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    main(frames=args.frames, seed=args.seed)
