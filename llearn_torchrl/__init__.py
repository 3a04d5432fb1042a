"""llearn-torchrl: L-Learning (Lyapunov tracking on a learned Lagrangian) as a TorchRL agent.

The trio: :class:`DeLaN` (the dynamics model) trained by :class:`DeLaNLoss`, the :class:`LyapunovController`
policy that uses it, and the :class:`AnnealedGaussianNoise` exploration module; :class:`LLearningTrainer` runs
Algorithm 1 over a TorchRL collector and replay buffer. The references come in three roles (train, validation,
test), :func:`evaluate_suite` scores a whole suite at once, :func:`lyapunov_gains` sizes the gains from a model and
:func:`stability_report` checks the Lyapunov decrease along a real closed loop.
"""
from llearn_torchrl.checkpoint import load_controller
from llearn_torchrl.data import (
    RobotDataset,
    dataset_from_rollout,
    estimate_derivatives,
    load_dataset,
    save_dataset,
    split_episodes,
)
from llearn_torchrl.envs import (
    Arm2DOFEnv,
    ChirpTrajectory,
    MultiSineTrajectory,
    PointToPointTrajectory,
    QuinticTrajectory,
    RandomMixture,
    RandomMultiSine,
    RandomPointToPoint,
    RigidBodyTrackingEnv,
    SineTrajectory,
    SmoothStart,
    SplineTrajectory,
    StepTrajectory,
    TrackingEnvBase,
    TrackingTask,
    Trajectory,
    TrajectoryStack,
    TwoLinkArm,
    random_spline,
)
from llearn_torchrl.evaluation import (
    SuiteResult,
    evaluate_controllers,
    evaluate_suite,
    evaluate_tracking,
    tracking_metrics,
    tracking_rollout,
)
from llearn_torchrl.models import (
    AttitudeRegressor,
    DeLaN,
    ForwardDynamicsMLP,
    InverseDynamicsMLP,
    ModelFree,
    PlanarArmRegressor,
    RigidBodyModel,
    fit_inertial_parameters,
)
from llearn_torchrl.modules import (
    AnnealedGaussianNoise,
    ControllerStep,
    LyapunovController,
    inertia_noise_scale,
    lyapunov_gains,
)
from llearn_torchrl.objectives import DeLaNLoss
from llearn_torchrl.planning import LagrangianWorldModel, MPPIPolicy
from llearn_torchrl.stability import stability_report
from llearn_torchrl.systems import LagrangianSystem
from llearn_torchrl.trainers import (
    LLearningTrainer,
    estimate_scales,
    excite,
    make_collector,
    make_controller,
    make_lr_scheduler,
    make_model,
    make_noise,
    make_optimizer,
    make_replay_buffer,
    potential_unit,
)

__version__ = "0.1.0"

__all__ = [
    "ForwardDynamicsMLP", "LagrangianWorldModel", "MPPIPolicy",  # issue 9: DeLaN as a TorchRL world model (mppi)
    "AttitudeRegressor", "PlanarArmRegressor", "RigidBodyModel", "fit_inertial_parameters",  # issue 9: sysid/adaptive
    "AnnealedGaussianNoise", "Arm2DOFEnv", "ChirpTrajectory", "ControllerStep", "DeLaN", "DeLaNLoss",
    "InverseDynamicsMLP", "LLearningTrainer", "LagrangianSystem", "LyapunovController", "ModelFree",
    "MultiSineTrajectory", "PointToPointTrajectory", "QuinticTrajectory", "RandomMixture", "RandomMultiSine",
    "RandomPointToPoint", "RigidBodyTrackingEnv", "RobotDataset",
    "SineTrajectory", "SmoothStart", "SplineTrajectory", "StepTrajectory", "SuiteResult", "TrackingEnvBase", "TrackingTask",
    "Trajectory", "TrajectoryStack", "TwoLinkArm", "dataset_from_rollout", "estimate_derivatives", "estimate_scales",
    "evaluate_controllers", "evaluate_suite", "evaluate_tracking", "excite", "inertia_noise_scale", "load_controller",
    "load_dataset", "lyapunov_gains",
    "make_collector", "make_controller", "make_lr_scheduler", "make_model", "make_noise", "make_optimizer",
    "make_replay_buffer", "potential_unit", "random_spline", "save_dataset", "split_episodes", "stability_report",
    "tracking_metrics", "tracking_rollout",
]
