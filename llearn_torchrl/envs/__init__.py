"""Systems and reference trajectories."""
from llearn_torchrl.envs.arm2dof import ARM_TRAJECTORIES, Arm2DOFEnv, arm_trajectory
from llearn_torchrl.envs.crazyflie import (
    CRAZYFLIE_TRAJECTORIES,
    CrazyflieAttitude,
    CrazyflieEnv,
    CrazyflieParameters,
    crazyflie_trajectory,
)
from llearn_torchrl.envs.gym import TrackingGymEnv, register_envs
from llearn_torchrl.envs.rigid_body import RigidBodyTrackingEnv, TwoLinkArm
from llearn_torchrl.envs.task import TrackingTask
from llearn_torchrl.envs.tracking import TrackingEnvBase
from llearn_torchrl.envs.trajectories import (
    ChirpTrajectory,
    MultiSineTrajectory,
    PointToPointTrajectory,
    QuinticTrajectory,
    RandomMixture,
    RandomMultiSine,
    RandomPointToPoint,
    SineTrajectory,
    SmoothStart,
    SplineTrajectory,
    StepTrajectory,
    Trajectory,
    TrajectoryStack,
    random_spline,
)
from llearn_torchrl.systems import LagrangianSystem  # re-exported: the protocol lives in llearn_torchrl.systems

__all__ = [
    "CRAZYFLIE_TRAJECTORIES", "CrazyflieAttitude", "CrazyflieEnv", "CrazyflieParameters", "crazyflie_trajectory",
    "ARM_TRAJECTORIES", "Arm2DOFEnv", "arm_trajectory", "LagrangianSystem", "RigidBodyTrackingEnv", "TwoLinkArm",
    "TrackingEnvBase", "TrackingGymEnv", "TrackingTask", "register_envs", "QuinticTrajectory", "SineTrajectory",
    "StepTrajectory", "Trajectory",
    "ChirpTrajectory", "MultiSineTrajectory", "PointToPointTrajectory", "RandomMixture", "RandomMultiSine",
    "RandomPointToPoint", "SmoothStart", "SplineTrajectory", "TrajectoryStack",
    "random_spline",
]
