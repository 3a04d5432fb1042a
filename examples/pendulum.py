"""L-Learning on a system of your own, from Python, without Hydra: a damped-free single pendulum.

The pendulum is defined here (not shipped): subclass ``LagrangianSystem`` with its ``terms``, wrap it in a
``RigidBodyTrackingEnv`` with a reference, then assemble the trio (DeLaN + DeLaNLoss, LyapunovController,
AnnealedGaussianNoise) with the factories and run Algorithm 1.

    python examples/pendulum.py --frames 3000
"""
from __future__ import annotations

import argparse

import torch

from llearn_torchrl import (
    DeLaNLoss,
    LagrangianSystem,
    LLearningTrainer,
    RigidBodyTrackingEnv,
    SineTrajectory,
    evaluate_tracking,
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


def main(frames: int = 3000, frames_per_batch: int = 500, updates: int = 200, seed: int = 0) -> dict:
    torch.manual_seed(seed)
    reference = SineTrajectory(amplitude=0.6, frequency=2.0, duration=6.0)

    def make_env(batch_size=()):
        return RigidBodyTrackingEnv(Pendulum(), reference, action_limit=5.0, batch_size=batch_size)

    eval_env = make_env()
    model = make_model(1, hidden_sizes=(32, 32))
    controller = make_controller(model, eval_env, Lambda=20.0, H=1.0)
    train_env = controller.wrap_env(make_env(batch_size=10))
    noise = make_noise(train_env, sigma_init=0.5, total_frames=frames, frames_per_batch=frames_per_batch)
    trainer = LLearningTrainer(
        collector=make_collector(train_env, controller, noise, frames_per_batch=frames_per_batch, total_frames=frames),
        loss_module=DeLaNLoss(model, control_dt=eval_env.control_dt),
        optimizer=make_optimizer(model, lr=3e-3),
        replay_buffer=make_replay_buffer(frames, batch_size=256),
        controller=controller, eval_env=controller.wrap_env(eval_env), updates_per_iteration=updates,
        progress=False,
    )
    summary = trainer.train()
    metrics, _ = evaluate_tracking(controller.wrap_env(eval_env), controller)
    oracle = make_controller(Pendulum(), eval_env, Lambda=20.0, H=1.0)
    oracle_metrics, _ = evaluate_tracking(oracle.wrap_env(eval_env), oracle)
    print(f"L-Learning after {summary['samples']} samples: RMSE {metrics['rmse']:.4g}, ITAE {metrics['itae']:.4g}")
    print(f"oracle (true model):            RMSE {oracle_metrics['rmse']:.4g}, ITAE {oracle_metrics['itae']:.4g}")
    return {"llearn": metrics, "oracle": oracle_metrics}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=3000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    main(frames=args.frames, seed=args.seed)
