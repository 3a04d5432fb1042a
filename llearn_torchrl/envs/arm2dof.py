"""The paper's 2-DOF arm benchmark (Section IV, Table 2) as a batched TorchRL environment."""
from __future__ import annotations

import math

from llearn_torchrl.envs.rigid_body import RigidBodyTrackingEnv, TwoLinkArm
from llearn_torchrl.envs.trajectories import QuinticTrajectory, SineTrajectory, Trajectory

ARM_TRAJECTORIES = ("sine", "quintic")


def arm_trajectory(name: str, **overrides) -> Trajectory:
    """The arm's reference trajectories.

    * ``sine``: ``alpha_d = 0.5 sin(t)``, ``beta_d = 0.5 sin(1.5 t)``, 20 s.
    * ``quintic``: rest-to-rest from ``(0, 0)`` to ``(pi/4, pi/3)`` in 2 s, held until 10 s.

    Keyword overrides replace the defaults (e.g. ``amplitude=0.3`` or ``goal=[1.0, 0.5]``).
    """
    if name == "sine":
        return SineTrajectory(**{"amplitude": 0.5, "frequency": [1.0, 1.5], "duration": 20.0, **overrides})
    if name == "quintic":
        kwargs = {"start": [0.0, 0.0], "goal": [math.pi / 4, math.pi / 3], "move_time": 2.0, "duration": 10.0}
        return QuinticTrajectory(**{**kwargs, **overrides})
    raise ValueError(f"Unknown arm trajectory {name!r}: expected one of {list(ARM_TRAJECTORIES)}.")


class Arm2DOFEnv(RigidBodyTrackingEnv):
    """2-DOF arm tracking a reference: RK4 at 240 Hz, torques held over each 1/48 s control step, |u| <= 30 N m.

    The arm starts at rest at ``q = 0`` (hanging down). See :class:`~llearn_torchrl.envs.TwoLinkArm` for the
    coordinates and :class:`~llearn_torchrl.envs.TrackingEnvBase` for the keys.

    Args:
        trajectory: ``"sine"``, ``"quintic"`` or a :class:`~llearn_torchrl.envs.Trajectory`.
        batch_size: number of arms simulated side by side.
        torque_limit: per-joint torque limit in N m.
        payload: extra point mass at the tip of link 2 in kg (robustness studies).
        **kwargs: forwarded to :class:`~llearn_torchrl.envs.RigidBodyTrackingEnv`.

    Examples:
        >>> from torchrl.envs.utils import check_env_specs
        >>> env = Arm2DOFEnv("quintic", batch_size=4)
        >>> check_env_specs(env)
        >>> env.rollout(3)["next", "q"].shape
        torch.Size([4, 3, 2])
    """

    coordinate_names = ("alpha", "beta")

    def __init__(
        self, trajectory: str | Trajectory = "sine", *, batch_size=(), torque_limit: float = 30.0,
        payload: float = 0.0, control_dt: float = 1 / 48, substeps: int = 5, **kwargs,
    ) -> None:
        self.trajectory_name = trajectory if isinstance(trajectory, str) else type(trajectory).__name__
        if isinstance(trajectory, str):
            trajectory = arm_trajectory(trajectory)
        super().__init__(
            TwoLinkArm(payload=payload), trajectory, torque_limit, control_dt=control_dt, substeps=substeps,
            batch_size=batch_size, **kwargs,
        )
