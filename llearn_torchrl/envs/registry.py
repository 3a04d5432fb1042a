"""The shipped systems as :class:`~llearn_torchrl.envs.task.TrackingTask` factories, by name.

Each ``configs/env/<name>.yaml`` instantiates one with Hydra (``env.task._target_: llearn_torchrl.envs.registry.
make_task``); a user's own system is a ``TrackingTask`` subclass named the same way in a YAML of theirs. The
functions below the factories keep the shipped names usable from Python (and by the baselines) without a config.
"""
from __future__ import annotations

import math

import torch

from llearn_torchrl.envs.arm2dof import ARM_PROTOCOL, ARM_TRAJECTORIES, Arm2DOFEnv, arm_trajectory
from llearn_torchrl.envs.crazyflie import (
    CRAZYFLIE_PROTOCOL,
    CRAZYFLIE_TRAJECTORIES,
    CrazyflieAttitude,
    CrazyflieEnv,
    crazyflie_trajectory,
)
from llearn_torchrl.envs.rigid_body import TwoLinkArm
from llearn_torchrl.envs.task import TrackingTask
from llearn_torchrl.envs.tracking import TrackingEnvBase
from llearn_torchrl.envs.trajectories import (
    ChirpTrajectory,
    MultiSineTrajectory,
    RandomMixture,
    RandomMultiSine,
    RandomPointToPoint,
    SineTrajectory,
    SmoothStart,
    Trajectory,
    random_spline,
)
from llearn_torchrl.systems import LagrangianSystem


class _OptionsTask(TrackingTask):
    """A shipped task: ``options`` are the plant's settings (``env.kwargs``), given to its env and, where they
    change the plant, to its true model. A plain class (no closures), so collection workers can receive it."""

    def __init__(self, **options) -> None:
        self.options = options

    def make_env(self, trajectory, batch_size=(), **kwargs):
        return self._env(trajectory, batch_size, **{**self.options, **kwargs})


class Arm2DOFTask(_OptionsTask):
    """The paper's 2-DOF arm; ``options`` are :class:`~llearn_torchrl.envs.Arm2DOFEnv`'s (``torque_limit``, ...)."""

    name, trajectories, angular, protocol = "arm2dof", ARM_TRAJECTORIES, (True, True), ARM_PROTOCOL

    def _env(self, trajectory, batch_size, **kwargs):
        return Arm2DOFEnv(trajectory, batch_size=batch_size, **kwargs)

    def true_model(self):
        return TwoLinkArm(payload=self.options.get("payload", 0.0))

    def reference(self, name, batch_size=()):
        return arm_trajectory(name, batch_size=batch_size)


class CrazyflieTask(_OptionsTask):
    """The Crazyflie 2.0's attitude in PyBullet; ``options`` are :class:`~llearn_torchrl.envs.CrazyflieEnv`'s."""

    name, trajectories, angular, protocol = "crazyflie", CRAZYFLIE_TRAJECTORIES, (True, True, True), CRAZYFLIE_PROTOCOL

    def _env(self, trajectory, batch_size, **kwargs):
        return CrazyflieEnv(trajectory, batch_size=batch_size, **kwargs)

    def true_model(self):
        return CrazyflieAttitude.from_urdf()

    def reference(self, name, batch_size=()):
        return crazyflie_trajectory(name, batch_size=batch_size)


# -------------------------------------------------------------------------------------------- n-link arms
JOINT_SUITE = ("sine", "chirp", "spline", "lissajous", "fast_sine", "random_sine", "random_mix", "validation_sine",
               "validation_move")
JOINT_PROTOCOL = {"train": "random_mix", "validation": ["validation_sine", "validation_move"],
                  "test": ["sine", "chirp", "spline", "lissajous", "fast_sine"]}


def joint_reference(name: str, nominal, *, amplitude: float, offset: float, frequency=(0.3, 3.0), batch_size=(),
                    duration: float = 20.0, spline_seed: int = 11, spline_duration: float = 15.0) -> Trajectory:
    """The n-joint references of the split protocol, about ``nominal`` (``n`` rad), scaled by ``amplitude``.

    * ``sine``: joint ``i`` follows ``amplitude * sin(w_i t)``, ``w_i`` = 1.0, 1.3, 1.6, ... rad/s (blended in from rest).
    * ``chirp``: ``0.8 * amplitude``, a sweep from 0.3 to 3 rad/s.
    * ``spline``: 8 random waypoints within ``nominal +- (offset + amplitude / 2)`` (seed ``spline_seed``, 11 for
      the suite's; another seed draws a fresh spline the same way, as the held-out diagnoses do), ``spline_duration``
      (15 s in the suite).
    * ``lissajous``: ``amplitude`` at incommensurate 1.3-2.6 rad/s, phases spread.
    * ``fast_sine``: ``0.6 * amplitude`` at 2 to 3 rad/s, 10 s.
    * ``random_sine``: a training family, 5 s members of three sines per joint within ``frequency``, excursions
      up to ``amplitude`` about offsets within ``nominal +- offset``; ``validation_sine``: one fixed member (seed 1000).
    * ``validation_move``: one fixed member (seed 1000) of ``random_mix``'s point-to-point half.
    * ``random_mix``: the training family that fills the box ``random_sine`` reaches, ``nominal +- (offset +
      amplitude)``: each 5 s member is a ``random_sine`` member or (even odds) four rest-to-rest moves between
      waypoints uniform in that box (:class:`~llearn_torchrl.envs.trajectories.RandomPointToPoint`): the waypoints
      reach the box's corners, which the sum of a random offset and a random excursion per joint rarely does.

    Examples:
        >>> import torch
        >>> ref = joint_reference("chirp", [0.0, 0.0, 0.0], amplitude=0.5, offset=0.8)
        >>> ref.n_dof, ref(torch.zeros(1, 1))[1].abs().max().item()  # starts at rest
        (3, 0.0)
    """
    nominal = torch.as_tensor(nominal, dtype=torch.float64)
    n = nominal.numel()
    ramp = lambda ref: SmoothStart(ref, 1.0)  # noqa: E731
    steps = torch.arange(n, dtype=torch.float64)
    if name == "sine":
        return ramp(SineTrajectory(amplitude, (1.0 + 0.3 * steps).tolist(), duration, offset=nominal.tolist()))
    if name == "chirp":
        return ramp(ChirpTrajectory(0.8 * amplitude, 0.3, 3.0, duration, n_dof=n, offset=nominal.tolist()))
    if name == "spline":
        half = offset + amplitude / 2
        return random_spline((nominal - half).tolist(), (nominal + half).tolist(), waypoints=8,
                             duration=spline_duration, hold=2.0, start=nominal.tolist(),
                             generator=torch.Generator().manual_seed(int(spline_seed)))
    if name == "lissajous":
        frequency_i = (1.3 + 1.3 * steps / max(n - 1, 1)).unsqueeze(-1)
        phase = (math.pi * steps / n).unsqueeze(-1)
        return ramp(MultiSineTrajectory(torch.full((n, 1), amplitude), frequency_i, duration, phase=phase,
                                        offset=nominal))
    if name == "fast_sine":
        return ramp(SineTrajectory(0.6 * amplitude, (2.0 + steps / max(n - 1, 1)).tolist(), 10.0, offset=nominal.tolist()))
    family = {"n_dof": n, "duration": 5.0, "amplitude": amplitude, "frequency": frequency, "components": 3,
              "offset": ((nominal - offset).tolist(), (nominal + offset).tolist()), "ramp_time": 1.0}
    if name == "random_sine":
        return RandomMultiSine(**family, batch_size=batch_size)
    if name == "random_mix":
        sines = RandomMultiSine(**family, batch_size=batch_size)
        return RandomMixture([sines, RandomPointToPoint.covering(sines)])
    if name == "validation_sine":
        return RandomMultiSine(**family, batch_size=1, seed=1000).member(0)
    if name == "validation_move":
        return RandomPointToPoint.covering(RandomMultiSine(**family, batch_size=1), seed=1000).member(0)
    raise ValueError(f"Unknown joint reference {name!r}: expected one of {list(JOINT_SUITE)}.")


class PlanarArmTask(_OptionsTask):
    """A planar ``n_links`` arm (:class:`~llearn_torchrl.envs.planar.PlanarArmEnv`; ``options``: ``masses``,
    ``lengths``, ``inertias``, ``payload``, ``torque_limit``, ``friction``, ...), references about the hanging pose
    with excursions up to 0.5 rad (:func:`joint_reference`)."""

    name, trajectories, protocol = "planar", JOINT_SUITE, JOINT_PROTOCOL

    def __init__(self, n_links: int = 3, **options) -> None:
        super().__init__(**options)
        self.n_links = int(n_links)
        self.angular = (True,) * self.n_links

    def _env(self, trajectory, batch_size, **kwargs):
        from llearn_torchrl.envs.planar import PlanarArmEnv

        return PlanarArmEnv(self.n_links, trajectory, batch_size=batch_size, **kwargs)

    def true_model(self):
        from llearn_torchrl.envs.planar import PlanarArm

        keys = ("masses", "lengths", "inertias", "payload", "gravity_constant")
        return PlanarArm(self.n_links, **{k: self.options[k] for k in keys if k in self.options})

    def reference(self, name, batch_size=(), **kwargs):
        """``kwargs``: :func:`joint_reference`'s (e.g. ``spline_seed``)."""
        return joint_reference(name, [0.0] * self.n_links, amplitude=0.5, offset=0.8, batch_size=batch_size,
                               **kwargs)


class IiwaTask(_OptionsTask):
    """The KUKA iiwa 7-DOF of ``pybullet_data`` (:class:`~llearn_torchrl.envs.urdf.URDFArmEnv`, torque control;
    ``options`` are its, ``urdf_path`` another URDF of the same joints), references about its nominal bent pose
    inside its joint, velocity and torque limits (:func:`joint_reference`)."""

    name, trajectories, angular, protocol = "iiwa", JOINT_SUITE, (True,) * 7, JOINT_PROTOCOL

    def __init__(self, urdf_path: str | None = None, **options) -> None:
        from llearn_torchrl.envs.urdf import iiwa_urdf_path

        super().__init__(**options)
        self.urdf_path = urdf_path or iiwa_urdf_path()

    def _env(self, trajectory, batch_size, **kwargs):
        from llearn_torchrl.envs.urdf import URDFArmEnv

        return URDFArmEnv(self.urdf_path, trajectory, batch_size=batch_size, **kwargs)

    def true_model(self):
        from llearn_torchrl.envs.urdf import URDFArm

        return URDFArm(self.urdf_path)

    def reference(self, name, batch_size=(), **kwargs):
        """``kwargs``: :func:`joint_reference`'s (e.g. ``spline_seed``)."""
        from llearn_torchrl.envs.urdf import IIWA_NOMINAL

        return joint_reference(name, IIWA_NOMINAL, amplitude=0.25, offset=0.3, frequency=(0.3, 1.5),
                               batch_size=batch_size, **kwargs)


ENVS = {"arm2dof": Arm2DOFTask, "crazyflie": CrazyflieTask, "planar": PlanarArmTask, "iiwa": IiwaTask}


def make_task(name: str, options: dict | None = None) -> TrackingTask:
    """The shipped task ``name`` with its ``options`` (the ``_target_`` of ``configs/env/<name>.yaml``)."""
    if name not in ENVS:
        raise ValueError(f"Unknown env {name!r}: expected one of {sorted(ENVS)} (select one with +env=NAME).")
    return ENVS[name](**dict(options or {}))


def reference(name: str, trajectory: str, batch_size=()) -> Trajectory:
    """The named reference ``trajectory`` of the shipped env ``name``."""
    task = make_task(name)
    task.check(trajectory)
    return task.reference(trajectory, batch_size)


def make_env(name: str, trajectory: str | Trajectory, batch_size=(), **kwargs) -> TrackingEnvBase:
    """A shipped tracking environment by name on a named or given reference (``kwargs``: the env's options)."""
    return make_task(name, kwargs).env(trajectory, batch_size)


def true_model(name: str, **kwargs) -> LagrangianSystem:
    """The shipped plant's own model, for the oracle controller."""
    return make_task(name, kwargs).true_model()


def angular_coordinates(name: str) -> tuple[bool, ...]:
    return make_task(name).angular
