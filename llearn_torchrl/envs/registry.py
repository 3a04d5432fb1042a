"""Names of the shipped systems, so configs and checkpoints can refer to them."""
from __future__ import annotations

from llearn_torchrl.envs.arm2dof import ARM_TRAJECTORIES, Arm2DOFEnv
from llearn_torchrl.envs.crazyflie import CRAZYFLIE_TRAJECTORIES, CrazyflieAttitude, CrazyflieEnv
from llearn_torchrl.envs.rigid_body import TwoLinkArm
from llearn_torchrl.envs.tracking import TrackingEnvBase
from llearn_torchrl.systems import LagrangianSystem


def _arm(trajectory: str, batch_size, **kwargs) -> TrackingEnvBase:
    return Arm2DOFEnv(trajectory, batch_size=batch_size, **kwargs)


def _arm_model(**kwargs) -> LagrangianSystem:
    return TwoLinkArm(payload=kwargs.get("payload", 0.0))


def _crazyflie(trajectory: str, batch_size, **kwargs) -> TrackingEnvBase:
    return CrazyflieEnv(trajectory, batch_size=batch_size, **kwargs)


def _crazyflie_model(**kwargs) -> LagrangianSystem:
    return CrazyflieAttitude.from_urdf()


# name -> (env builder, true-model builder for the oracle, trajectories, which coordinates are angles)
ENVS = {
    "arm2dof": (_arm, _arm_model, ARM_TRAJECTORIES, (True, True)),
    "crazyflie": (_crazyflie, _crazyflie_model, CRAZYFLIE_TRAJECTORIES, (True, True, True)),
}


def _check(name: str) -> None:
    if name not in ENVS:
        raise ValueError(f"Unknown env {name!r}: expected one of {sorted(ENVS)} (select one with +env=NAME).")


def make_env(name: str, trajectory: str, batch_size=(), **kwargs) -> TrackingEnvBase:
    """Build a shipped tracking environment by name (``arm2dof``, ``crazyflie``)."""
    _check(name)
    builder, _, trajectories, _ = ENVS[name]
    if trajectory not in trajectories:
        raise ValueError(f"Unknown trajectory {trajectory!r} for env {name!r}: expected one of {list(trajectories)}.")
    return builder(trajectory, batch_size, **kwargs)


def true_model(name: str, **kwargs) -> LagrangianSystem:
    """The plant's own model, for the oracle controller."""
    _check(name)
    return ENVS[name][1](**kwargs)


def angular_coordinates(name: str) -> tuple[bool, ...]:
    _check(name)
    return ENVS[name][3]
