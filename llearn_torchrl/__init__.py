"""llearn-torchrl: L-Learning (Lyapunov tracking on a learned Lagrangian) as a TorchRL agent.

The trio: :class:`DeLaN` (the dynamics model) trained by :class:`DeLaNLoss`, the :class:`LyapunovController`
policy that uses it, and the :class:`AnnealedGaussianNoise` exploration module; :class:`LLearningTrainer` runs
Algorithm 1 over a TorchRL collector and replay buffer.
"""
from llearn_torchrl.checkpoint import load_controller
from llearn_torchrl.envs import (
    Arm2DOFEnv,
    LagrangianSystem,
    QuinticTrajectory,
    RigidBodyTrackingEnv,
    SineTrajectory,
    StepTrajectory,
    TrackingEnvBase,
    Trajectory,
    TwoLinkArm,
)
from llearn_torchrl.evaluation import evaluate_tracking, tracking_metrics, tracking_rollout
from llearn_torchrl.models import DeLaN
from llearn_torchrl.modules import AnnealedGaussianNoise, ControllerStep, LyapunovController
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

__version__ = "0.1.0"

__all__ = [
    "Arm2DOFEnv", "AnnealedGaussianNoise", "ControllerStep", "DeLaN", "DeLaNLoss", "LLearningTrainer", "LagrangianSystem",
    "LyapunovController", "QuinticTrajectory", "RigidBodyTrackingEnv", "SineTrajectory", "StepTrajectory",
    "TrackingEnvBase", "Trajectory", "TwoLinkArm", "evaluate_tracking", "load_controller", "make_collector",
    "make_controller", "make_lr_scheduler", "make_model", "make_noise", "make_optimizer", "make_replay_buffer",
    "tracking_metrics", "tracking_rollout",
]
