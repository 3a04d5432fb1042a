"""The paper's 2-DOF arm benchmark (Section IV, Table 2) as a batched TorchRL environment."""
from __future__ import annotations

import math

import torch

from llearn_torchrl.envs.rigid_body import RigidBodyTrackingEnv, TwoLinkArm
from llearn_torchrl.envs.trajectories import (
    ChirpTrajectory,
    MultiSineTrajectory,
    QuinticTrajectory,
    RandomMixture,
    RandomMultiSine,
    RandomPointToPoint,
    SineTrajectory,
    SmoothStart,
    Trajectory,
    random_spline,
)

ARM_TRAJECTORIES = (
    "sine", "quintic", "chirp", "spline", "lissajous", "fast_sine", "random_sine", "random_mix", "validation_sine",
    "validation_move",
)
#: The split protocol's references (``configs/env/arm2dof.yaml``): the training family, the validation references
#: (a fixed draw of another seed of its sine half and a fixed point-to-point move) and the scored suite: the paper's
#: two plus four families of which no member is trained on or selected with.
ARM_PROTOCOL = {
    "train": "random_mix", "validation": ["validation_sine", "validation_move"],
    "test": ["sine", "quintic", "chirp", "spline", "lissajous", "fast_sine"],
}


def arm_trajectory(name: str, *, batch_size=(), **overrides) -> Trajectory:
    """The arm's references, by name.

    The paper's (Section IV):

    * ``sine``: ``alpha_d = 0.5 sin(t)``, ``beta_d = 0.5 sin(1.5 t)``, 20 s (starts moving: ``qdot_d(0) != 0``).
    * ``quintic``: rest-to-rest from ``(0, 0)`` to ``(pi/4, pi/3)`` in 2 s, held until 10 s.

    Test families (each starts at rest, :class:`~llearn_torchrl.envs.SmoothStart`, so its error measures tracking):

    * ``chirp``: amplitudes ``(0.5, 0.4)``, a frequency sweep from 0.3 to 3 rad/s over 20 s.
    * ``spline``: a clamped cubic spline through 8 random waypoints in ``[-1, 1]^2`` rad (seed 11), 15 s.
    * ``lissajous``: ``(0.6 sin 1.3 t, 0.5 sin(2.1 t + 1))``, 20 s.
    * ``fast_sine``: ``0.6 sin(2 t)``, ``0.6 sin(3 t)``, 10 s (about half the torque limit at its peak).

    Training and validation (never scored):

    * ``random_sine``: a :class:`~llearn_torchrl.envs.RandomMultiSine` family, 5 s members of three sines per joint
      between 0.3 and 3 rad/s, excursions up to 0.6 rad about offsets in ``[-1.3, 1.3]`` per joint, one member per
      system (``batch_size``), redrawn at every episode start. The offsets span the arm's working range (about
      +-1 rad) with a margin, because a learned model is least accurate where its data thin out: with offsets in
      ``[-1, 1]`` the data were sparse near the quintic's goal, and so was the model (docs/results.md, commentary).
    * ``random_mix``: the family that fills the box ``random_sine`` reaches (``[-1.9, 1.9]`` per joint): each 5 s
      member is a ``random_sine`` member or (even odds) four rest-to-rest moves between waypoints uniform in that box
      (:class:`~llearn_torchrl.envs.RandomPointToPoint`), as for the n-link arms.
    * ``validation_sine``: one fixed member of the ``random_sine`` family drawn with another seed (1000).
    * ``validation_move``: one fixed member of ``random_mix``'s point-to-point half, drawn with seed 1000: four
      rest-to-rest moves between waypoints in that box.

    Keyword overrides replace a reference's defaults (e.g. ``amplitude=0.3`` or ``goal=[1.0, 0.5]``).
    """
    if name == "sine":
        return SineTrajectory(**{"amplitude": 0.5, "frequency": [1.0, 1.5], "duration": 20.0, **overrides})
    if name == "quintic":
        kwargs = {"start": [0.0, 0.0], "goal": [math.pi / 4, math.pi / 3], "move_time": 2.0, "duration": 10.0}
        return QuinticTrajectory(**{**kwargs, **overrides})
    if name == "chirp":
        kwargs = {"amplitude": [0.5, 0.4], "frequency_start": 0.3, "frequency_end": 3.0, "duration": 20.0}
        return SmoothStart(ChirpTrajectory(**{**kwargs, **overrides}), 1.0)
    if name == "spline":
        kwargs = {"waypoints": 8, "duration": 15.0, "hold": 2.0, "start": [0.0, 0.0], "seed": 11}
        kwargs.update(overrides)
        generator = torch.Generator().manual_seed(kwargs.pop("seed"))
        return random_spline([-1.0, -1.0], [1.0, 1.0], generator=generator, **kwargs)
    if name == "lissajous":
        kwargs = {"amplitude": [[0.6], [0.5]], "frequency": [[1.3], [2.1]], "phase": [[0.0], [1.0]], "duration": 20.0}
        return SmoothStart(MultiSineTrajectory(**{**kwargs, **overrides}), 1.0)
    if name == "fast_sine":
        return SmoothStart(SineTrajectory(**{"amplitude": 0.6, "frequency": [2.0, 3.0], "duration": 10.0, **overrides}), 1.0)
    family = {"n_dof": 2, "duration": 5.0, "amplitude": 0.6, "frequency": (0.3, 3.0), "components": 3,
              "offset": (-1.3, 1.3), "ramp_time": 1.0}
    if name == "random_sine":
        return RandomMultiSine(**{**family, "batch_size": batch_size, **overrides})
    if name == "random_mix":
        sines = RandomMultiSine(**{**family, "batch_size": batch_size, **overrides})
        return RandomMixture([sines, RandomPointToPoint.covering(sines)])
    if name == "validation_sine":
        return RandomMultiSine(**{**family, "batch_size": 1, "seed": 1000, **overrides}).member(0)
    if name == "validation_move":
        return RandomPointToPoint.covering(RandomMultiSine(**{**family, "batch_size": 1, **overrides}), seed=1000).member(0)
    raise ValueError(f"Unknown arm trajectory {name!r}: expected one of {list(ARM_TRAJECTORIES)}.")


class Arm2DOFEnv(RigidBodyTrackingEnv):
    """2-DOF arm tracking a reference: RK4 at 240 Hz, torques held over each 1/48 s control step, |u| <= 30 N m.

    The arm starts at rest at ``q = 0`` (hanging down). See :class:`~llearn_torchrl.envs.TwoLinkArm` for the
    coordinates and :class:`~llearn_torchrl.envs.TrackingEnvBase` for the keys.

    Args:
        trajectory: a name of :func:`arm_trajectory` or a :class:`~llearn_torchrl.envs.Trajectory`.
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
            trajectory = arm_trajectory(trajectory, batch_size=batch_size)
        super().__init__(
            TwoLinkArm(payload=payload), trajectory, torque_limit, control_dt=control_dt, substeps=substeps,
            batch_size=batch_size, **kwargs,
        )
