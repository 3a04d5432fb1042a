"""Names of the shipped systems, so configs and checkpoints can refer to them."""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from llearn_torchrl.envs.arm2dof import ARM_PROTOCOL, ARM_TRAJECTORIES, Arm2DOFEnv, arm_trajectory
from llearn_torchrl.envs.crazyflie import (
    CRAZYFLIE_PROTOCOL,
    CRAZYFLIE_TRAJECTORIES,
    CrazyflieAttitude,
    CrazyflieEnv,
    crazyflie_trajectory,
)
from llearn_torchrl.envs.rigid_body import TwoLinkArm
from llearn_torchrl.envs.tracking import TrackingEnvBase
from llearn_torchrl.envs.trajectories import Trajectory
from llearn_torchrl.systems import LagrangianSystem


@dataclass(frozen=True)
class EnvEntry:
    """What the entry point needs of a shipped system.

    Attributes:
        build: ``build(trajectory, batch_size, **kwargs)`` -> the tracking env.
        true_model: ``true_model(**kwargs)`` -> the plant's own model (the oracle).
        reference: ``reference(name, batch_size)`` -> a named reference (a family needs the batch).
        trajectories: the reference names.
        angular: which coordinates are angles.
        protocol: the default ``train`` / ``validation`` / ``test`` reference names of the split protocol.
    """

    build: Callable[..., TrackingEnvBase]
    true_model: Callable[..., LagrangianSystem]
    reference: Callable[..., Trajectory]
    trajectories: tuple[str, ...]
    angular: tuple[bool, ...]
    protocol: dict


ENVS = {
    "arm2dof": EnvEntry(
        build=lambda trajectory, batch_size, **kw: Arm2DOFEnv(trajectory, batch_size=batch_size, **kw),
        true_model=lambda **kw: TwoLinkArm(payload=kw.get("payload", 0.0)),
        reference=lambda name, batch_size=(): arm_trajectory(name, batch_size=batch_size),
        trajectories=ARM_TRAJECTORIES, angular=(True, True), protocol=ARM_PROTOCOL,
    ),
    "crazyflie": EnvEntry(
        build=lambda trajectory, batch_size, **kw: CrazyflieEnv(trajectory, batch_size=batch_size, **kw),
        true_model=lambda **kw: CrazyflieAttitude.from_urdf(),
        reference=lambda name, batch_size=(): crazyflie_trajectory(name, batch_size=batch_size),
        trajectories=CRAZYFLIE_TRAJECTORIES, angular=(True, True, True), protocol=CRAZYFLIE_PROTOCOL,
    ),
}


def _entry(name: str) -> EnvEntry:
    if name not in ENVS:
        raise ValueError(f"Unknown env {name!r}: expected one of {sorted(ENVS)} (select one with +env=NAME).")
    return ENVS[name]


def reference(name: str, trajectory: str, batch_size=()) -> Trajectory:
    """The named reference ``trajectory`` of env ``name`` (a family gets one member per system of ``batch_size``)."""
    entry = _entry(name)
    if trajectory not in entry.trajectories:
        raise ValueError(f"Unknown trajectory {trajectory!r} for env {name!r}: expected one of {list(entry.trajectories)}.")
    return entry.reference(trajectory, batch_size)


def make_env(name: str, trajectory: str | Trajectory, batch_size=(), **kwargs) -> TrackingEnvBase:
    """Build a shipped tracking environment by name (``arm2dof``, ``crazyflie``) on a named or given reference."""
    label = trajectory if isinstance(trajectory, str) else None
    if label is not None:
        trajectory = reference(name, label, batch_size)
    env = _entry(name).build(trajectory, batch_size, **kwargs)
    if label is not None:
        env.trajectory_name = label
    return env


def true_model(name: str, **kwargs) -> LagrangianSystem:
    """The plant's own model, for the oracle controller."""
    return _entry(name).true_model(**kwargs)


def angular_coordinates(name: str) -> tuple[bool, ...]:
    return _entry(name).angular
