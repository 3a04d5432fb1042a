"""Reference trajectories q_d(t) with their first and second time derivatives.

A trajectory maps a batch of times ``t`` (shape ``[*B, 1]``) to ``(q_d, qdot_d, qddot_d)``, each of shape
``[*B, n]``. The Lyapunov controller needs all three (eqs. 15 and 19 of the paper), so every trajectory here is
differentiated analytically rather than numerically.
"""
from __future__ import annotations

from collections.abc import Sequence

import torch


def _as_vector(value: float | Sequence[float], n_dof: int, name: str) -> torch.Tensor:
    t = torch.as_tensor(value, dtype=torch.float64).flatten()
    if t.numel() == 1:
        t = t.expand(n_dof)
    if t.numel() != n_dof:
        raise ValueError(f"{name}: expected a scalar or {n_dof} values (one per coordinate), got {t.numel()}.")
    if not torch.isfinite(t).all():
        raise ValueError(f"{name}: expected finite values, got {t.tolist()}.")
    return t.clone()


class Trajectory:
    """Base class: a reference ``q_d(t)`` of ``n_dof`` coordinates lasting ``duration`` seconds.

    Subclasses implement ``_evaluate(t)`` on float64 times of shape ``[*B, 1]``.

    Examples:
        >>> import torch
        >>> class Ramp(Trajectory):
        ...     n_dof, duration = 1, 2.0
        ...     def _evaluate(self, t):
        ...         return 0.5 * t, torch.full_like(t, 0.5), torch.zeros_like(t)
        >>> Ramp()(torch.tensor([[1.0]]))[0]
        tensor([[0.5000]])
    """

    n_dof: int
    duration: float

    def __call__(self, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        if t.shape[-1:] != (1,):
            raise ValueError(f"Trajectory expects times of shape [*B, 1], got {tuple(t.shape)}.")
        q, qd, qdd = self._evaluate(t.to(torch.float64))
        return q.to(t.dtype), qd.to(t.dtype), qdd.to(t.dtype)

    def _evaluate(self, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        raise NotImplementedError


class SineTrajectory(Trajectory):
    r"""``q_d(t) = offset + rate * t + amplitude * sin(frequency * t + phase)``, per coordinate.

    The arm's default ``sine`` reference is ``amplitude=0.5, frequency=(1, 1.5)``; a linear ``rate`` gives the
    Crazyflie's yaw ramp.

    Examples:
        >>> import torch
        >>> ref = SineTrajectory(amplitude=0.5, frequency=[1.0, 1.5], duration=20.0)
        >>> q, qd, qdd = ref(torch.zeros(1, 1))
        >>> qd
        tensor([[0.5000, 0.7500]])
    """

    def __init__(
        self,
        amplitude: float | Sequence[float],
        frequency: float | Sequence[float],
        duration: float,
        *,
        n_dof: int | None = None,
        phase: float | Sequence[float] = 0.0,
        offset: float | Sequence[float] = 0.0,
        rate: float | Sequence[float] = 0.0,
    ) -> None:
        if n_dof is None:
            n_dof = max(torch.as_tensor(v).numel() for v in (amplitude, frequency, phase, offset, rate))
        if duration <= 0:
            raise ValueError(f"SineTrajectory: expected a positive duration, got {duration}.")
        self.n_dof, self.duration = int(n_dof), float(duration)
        self.amplitude = _as_vector(amplitude, self.n_dof, "amplitude")
        self.frequency = _as_vector(frequency, self.n_dof, "frequency")
        self.phase = _as_vector(phase, self.n_dof, "phase")
        self.offset = _as_vector(offset, self.n_dof, "offset")
        self.rate = _as_vector(rate, self.n_dof, "rate")

    def _evaluate(self, t):
        arg = self.frequency * t + self.phase
        s, c = torch.sin(arg), torch.cos(arg)
        q = self.offset + self.rate * t + self.amplitude * s
        qd = self.rate + self.amplitude * self.frequency * c
        qdd = -self.amplitude * self.frequency**2 * s
        return q, qd.expand_as(q), qdd


class QuinticTrajectory(Trajectory):
    r"""Quintic rest-to-rest polynomial from ``start`` to ``goal`` in ``move_time`` seconds, then held.

    With ``s = t / move_time``, ``q_d = start + (goal - start)(10 s^3 - 15 s^4 + 6 s^5)``: zero velocity and
    acceleration at both ends.

    Examples:
        >>> import math, torch
        >>> ref = QuinticTrajectory(start=[0.0, 0.0], goal=[math.pi / 4, math.pi / 3], move_time=2.0, duration=10.0)
        >>> q, qd, qdd = ref(torch.tensor([[1.0], [5.0]]))
        >>> q[1]
        tensor([0.7854, 1.0472])
    """

    def __init__(
        self,
        start: float | Sequence[float],
        goal: float | Sequence[float],
        move_time: float,
        duration: float,
        *,
        n_dof: int | None = None,
    ) -> None:
        if n_dof is None:
            n_dof = max(torch.as_tensor(v).numel() for v in (start, goal))
        if move_time <= 0 or duration < move_time:
            raise ValueError(
                f"QuinticTrajectory: expected 0 < move_time <= duration, got move_time={move_time}, "
                f"duration={duration}."
            )
        self.n_dof, self.duration, self.move_time = int(n_dof), float(duration), float(move_time)
        self.start = _as_vector(start, self.n_dof, "start")
        self.goal = _as_vector(goal, self.n_dof, "goal")

    def _evaluate(self, t):
        tf = self.move_time
        s = (t / tf).clamp(0.0, 1.0)
        delta = self.goal - self.start
        q = self.start + delta * (10 * s**3 - 15 * s**4 + 6 * s**5)
        qd = delta * (30 * s**2 - 60 * s**3 + 30 * s**4) / tf
        qdd = delta * (60 * s - 180 * s**2 + 120 * s**3) / tf**2
        return q, qd, qdd


class StepTrajectory(Trajectory):
    """Piecewise-constant reference: ``values[i]`` from ``times[i]`` on (velocity and acceleration zero).

    Examples:
        >>> import torch
        >>> ref = StepTrajectory(times=[0.0, 2.0], values=[[0.0, 0.0], [0.2, 0.2]], duration=4.0)
        >>> ref(torch.tensor([[1.0], [3.0]]))[0]
        tensor([[0.0000, 0.0000],
                [0.2000, 0.2000]])
    """

    def __init__(self, times: Sequence[float], values: Sequence[Sequence[float]], duration: float) -> None:
        self.times = torch.as_tensor(times, dtype=torch.float64).flatten()
        self.values = torch.as_tensor(values, dtype=torch.float64)
        if self.values.ndim != 2 or self.values.shape[0] != self.times.numel():
            raise ValueError(
                f"StepTrajectory: expected one row of values per switching time, got {self.times.numel()} times "
                f"and values of shape {tuple(self.values.shape)}."
            )
        if self.times[0] != 0 or (self.times.diff() <= 0).any():
            raise ValueError(f"StepTrajectory: times must start at 0 and increase, got {self.times.tolist()}.")
        self.n_dof, self.duration = int(self.values.shape[1]), float(duration)

    def _evaluate(self, t):
        idx = torch.searchsorted(self.times, t.squeeze(-1).contiguous(), right=True) - 1
        q = self.values[idx.clamp(min=0)]
        zeros = torch.zeros_like(q)
        return q, zeros, zeros


def make_trajectory(name: str, **kwargs) -> Trajectory:
    """Build a trajectory by name: ``sine``, ``quintic`` or ``step``, with that class's keyword arguments."""
    kinds = {"sine": SineTrajectory, "quintic": QuinticTrajectory, "step": StepTrajectory}
    if name not in kinds:
        raise ValueError(f"Unknown trajectory {name!r}: expected one of {sorted(kinds)}.")
    return kinds[name](**kwargs)


__all__ = ["Trajectory", "SineTrajectory", "QuinticTrajectory", "StepTrajectory", "make_trajectory"]
