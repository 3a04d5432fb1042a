"""A tracking *task*: a plant with its true model and its references in the protocol's three roles.

The entry point needs, of any system, the same few things: an environment on a given reference with a given number
of systems, the plant's own model (for the oracle row only), the references by name, which coordinates are angles,
and which references train, validate and test by default. :class:`TrackingTask` is that contract. The shipped
systems are tasks (``Arm2DOFTask``, ``CrazyflieTask``, ``PlanarArmTask``, ``IiwaTask`` in
:mod:`llearn_torchrl.envs.registry`), and a
user's robot becomes one by subclassing it next to a YAML that names it:

.. code-block:: yaml

    # my_robot.yaml, in a config directory added with hydra.searchpath=[file://DIR]
    # @package _global_
    env:
      name: my_robot
      task:
        _target_: my_package.MyRobotTask
        link_mass: 0.8
      ... (the rest as in configs/env/arm2dof.yaml)

``python -m llearn_torchrl.train +env=my_robot`` then trains it; docs/api.md shows a complete one.
"""
from __future__ import annotations

from llearn_torchrl.envs.tracking import TrackingEnvBase
from llearn_torchrl.envs.trajectories import Trajectory
from llearn_torchrl.systems import LagrangianSystem


class TrackingTask:
    """What the entry point needs of a system (subclass it for your own; every method takes plain arguments).

    Attributes:
        name: the system's name (``eval.json``'s ``env``).
        trajectories: the names :meth:`reference` accepts.
        angular: which coordinates are angles (DeLaN feeds those through ``sin``/``cos``).
        protocol: the default reference names of each role: ``{"train": str, "validation": [str], "test": [str]}``.

    Examples:
        >>> import torch
        >>> from llearn_torchrl.envs import RigidBodyTrackingEnv, SineTrajectory, TwoLinkArm
        >>> class Swing(TrackingTask):
        ...     name, trajectories, angular = "swing", ("slow",), (True, True)
        ...     protocol = {"train": "slow", "validation": ["slow"], "test": ["slow"]}
        ...     def make_env(self, trajectory, batch_size=(), **kwargs):
        ...         return RigidBodyTrackingEnv(TwoLinkArm(), trajectory, 30.0, batch_size=batch_size, **kwargs)
        ...     def true_model(self):
        ...         return TwoLinkArm()
        ...     def reference(self, name, batch_size=()):
        ...         return SineTrajectory(0.3, 1.0, 2.0, n_dof=2)
        >>> env = Swing().env("slow", batch_size=2)
        >>> env.batch_size, env.trajectory_name
        (torch.Size([2]), 'slow')
    """

    name: str = "task"
    trajectories: tuple[str, ...] = ()
    angular: tuple[bool, ...] = ()
    protocol: dict = {}

    def make_env(self, trajectory: Trajectory, batch_size=(), **kwargs) -> TrackingEnvBase:
        """The environment of ``batch_size`` systems tracking ``trajectory``; ``kwargs`` are env options
        (``max_tracking_error``, ``observation_noise``, ...)."""
        raise NotImplementedError

    def true_model(self) -> LagrangianSystem:
        """The plant's own model: the oracle row's, and nothing else's."""
        raise NotImplementedError

    def reference(self, name: str, batch_size=()) -> Trajectory:
        """The named reference (a family needs the number of systems it draws members for)."""
        raise NotImplementedError

    # -------------------------------------------------------------- shared
    def check(self, name: str) -> None:
        if name not in self.trajectories:
            raise ValueError(f"Unknown trajectory {name!r} for env {self.name!r}: expected one of {list(self.trajectories)}.")

    def env(self, trajectory: str | Trajectory, batch_size=(), **kwargs) -> TrackingEnvBase:
        """:meth:`make_env` on a named reference (checked) or on a given one."""
        label = trajectory if isinstance(trajectory, str) else None
        if label is not None:
            self.check(label)
            trajectory = self.reference(label, batch_size)
        env = self.make_env(trajectory, batch_size, **kwargs)
        if label is not None:
            env.trajectory_name = label
        return env


__all__ = ["TrackingTask"]
