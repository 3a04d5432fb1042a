"""Reference trajectories q_d(t) with their first and second time derivatives.

A trajectory maps a batch of times ``t`` (shape ``[*B, 1]``) to ``(q_d, qdot_d, qddot_d)``, each of shape
``[*B, n]``. The Lyapunov controller needs all three (eqs. 15 and 19 of the paper), so every trajectory here is
differentiated analytically rather than numerically.

Three kinds live here:

* single references (:class:`SineTrajectory`, :class:`QuinticTrajectory`, :class:`StepTrajectory`,
  :class:`ChirpTrajectory`, :class:`SplineTrajectory`, :class:`MultiSineTrajectory`), the same for every system of
  a batched environment;
* :class:`RandomMultiSine`, :class:`RandomPointToPoint` and :class:`RandomMixture` of them, *families*: one random
  member per system of a batched environment, drawn anew each time that system's episode resets
  (:meth:`Trajectory.resample`), which is how training covers a workspace;
* :class:`TrajectoryStack`, several references side by side, element ``i`` of the batch tracking reference ``i``:
  a whole validation or test suite rolls out as one batched environment.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import torch

F64 = torch.float64


def _as_vector(value: float | Sequence[float], n_dof: int, name: str) -> torch.Tensor:
    t = torch.as_tensor(value, dtype=F64).flatten()
    if t.numel() == 1:
        t = t.expand(n_dof)
    if t.numel() != n_dof:
        raise ValueError(f"{name}: expected a scalar or {n_dof} values (one per coordinate), got {t.numel()}.")
    if not torch.isfinite(t).all():
        raise ValueError(f"{name}: expected finite values, got {t.tolist()}.")
    return t.clone()


def _positive_duration(cls: str, duration: float) -> float:
    if not duration > 0 or not math.isfinite(duration):
        raise ValueError(f"{cls}: expected a positive, finite duration in seconds, got {duration}.")
    return float(duration)


class Trajectory:
    """Base class: a reference ``q_d(t)`` of ``n_dof`` coordinates lasting ``duration`` seconds.

    A custom reference implements :meth:`evaluate` on float64 times of shape ``[*B, 1]`` and sets ``n_dof`` and
    ``duration``; calling the trajectory checks the shape and evaluates in float64 whatever the caller's dtype (a
    float32 time of 20 s loses the digits a 1e-4 rad error needs), then casts back.

    Examples:
        >>> import torch
        >>> class Ramp(Trajectory):
        ...     n_dof, duration = 1, 2.0
        ...     def evaluate(self, t):
        ...         return 0.5 * t, torch.full_like(t, 0.5), torch.zeros_like(t)
        >>> Ramp()(torch.tensor([[1.0]]))[0]
        tensor([[0.5000]])
    """

    n_dof: int
    duration: float
    #: Leading batch shape of the trajectory's own parameters: ``()`` for one reference shared by every system,
    #: ``(B,)`` for one reference per system (:class:`RandomMultiSine`, :class:`TrajectoryStack`).
    batch_shape: torch.Size = torch.Size()

    def __call__(self, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        if t.shape[-1:] != (1,):
            raise ValueError(f"Trajectory expects times of shape [*B, 1], got {tuple(t.shape)}.")
        # evaluated on the CPU, where the references keep their parameters, and handed back on t's device
        q, qd, qdd = self.evaluate(t.to("cpu", F64))
        return q.to(t.device, t.dtype), qd.to(t.device, t.dtype), qdd.to(t.device, t.dtype)

    def evaluate(self, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(q_d, qdot_d, qddot_d)`` at float64 times ``t`` of shape ``[*B, 1]``, each ``[*B, n_dof]``."""
        raise NotImplementedError(f"{type(self).__name__} must implement evaluate(t).")

    def durations(self) -> torch.Tensor:
        """Duration of each member, shape ``batch_shape`` (a 0-dim tensor for a single reference)."""
        return torch.full(self.batch_shape, self.duration, dtype=F64)

    def resample(self, mask: torch.Tensor, generator: torch.Generator) -> None:
        """Draw new members where ``mask`` (shape ``batch_shape``) is set; a no-op for a fixed reference."""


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
        self.n_dof, self.duration = int(n_dof), _positive_duration("SineTrajectory", duration)
        self.amplitude = _as_vector(amplitude, self.n_dof, "amplitude")
        self.frequency = _as_vector(frequency, self.n_dof, "frequency")
        self.phase = _as_vector(phase, self.n_dof, "phase")
        self.offset = _as_vector(offset, self.n_dof, "offset")
        self.rate = _as_vector(rate, self.n_dof, "rate")

    def evaluate(self, t):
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

    def evaluate(self, t):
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
        self.times = torch.as_tensor(times, dtype=F64).flatten()
        self.values = torch.as_tensor(values, dtype=F64)
        if self.values.ndim != 2 or self.values.shape[0] != self.times.numel():
            raise ValueError(
                f"StepTrajectory: expected one row of values per switching time, got {self.times.numel()} times "
                f"and values of shape {tuple(self.values.shape)}."
            )
        if self.times[0] != 0 or (self.times.diff() <= 0).any():
            raise ValueError(f"StepTrajectory: times must start at 0 and increase, got {self.times.tolist()}.")
        self.n_dof, self.duration = int(self.values.shape[1]), _positive_duration("StepTrajectory", duration)

    def evaluate(self, t):
        idx = torch.searchsorted(self.times, t.squeeze(-1).contiguous(), right=True) - 1
        q = self.values[idx.clamp(min=0)]
        zeros = torch.zeros_like(q)
        return q, zeros, zeros


class ChirpTrajectory(Trajectory):
    r"""A frequency sweep: ``q_d = offset + amplitude * sin(phi(t))``, :math:`\dot\phi` rising linearly.

    :math:`\phi(t) = \phi_0 + \omega_0 t + \tfrac12 (\omega_1 - \omega_0) t^2 / T` sweeps the angular frequency from
    ``frequency_start`` (:math:`\omega_0`) to ``frequency_end`` (:math:`\omega_1`) over the ``duration`` :math:`T`.

    Examples:
        >>> import torch
        >>> ref = ChirpTrajectory(amplitude=0.5, frequency_start=0.5, frequency_end=3.0, duration=20.0, n_dof=2)
        >>> ref(torch.tensor([[0.0]]))[1]  # qdot_d(0) = amplitude * omega_0
        tensor([[0.2500, 0.2500]])
    """

    def __init__(
        self, amplitude: float | Sequence[float], frequency_start: float | Sequence[float],
        frequency_end: float | Sequence[float], duration: float, *, n_dof: int | None = None,
        phase: float | Sequence[float] = 0.0, offset: float | Sequence[float] = 0.0,
    ) -> None:
        if n_dof is None:
            n_dof = max(torch.as_tensor(v).numel() for v in (amplitude, frequency_start, frequency_end, phase, offset))
        self.n_dof, self.duration = int(n_dof), _positive_duration("ChirpTrajectory", duration)
        self.amplitude = _as_vector(amplitude, self.n_dof, "amplitude")
        self.frequency_start = _as_vector(frequency_start, self.n_dof, "frequency_start")
        self.frequency_end = _as_vector(frequency_end, self.n_dof, "frequency_end")
        self.phase = _as_vector(phase, self.n_dof, "phase")
        self.offset = _as_vector(offset, self.n_dof, "offset")

    def evaluate(self, t):
        sweep = (self.frequency_end - self.frequency_start) / self.duration
        omega = self.frequency_start + sweep * t
        phi = self.phase + self.frequency_start * t + 0.5 * sweep * t**2
        s, c = torch.sin(phi), torch.cos(phi)
        a = self.amplitude
        return self.offset + a * s, a * omega * c, a * (sweep * c - omega**2 * s)


class MultiSineTrajectory(Trajectory):
    r"""A sum of sines per coordinate: :math:`q_{d,i} = o_i + r_i t + \sum_k a_{ik} \sin(\omega_{ik} t + \varphi_{ik})`.

    ``amplitude``, ``frequency`` and ``phase`` have shape ``[*P, n, K]`` (``K`` components) and ``offset``
    ``[*P, n]`` (so is the optional drift ``rate``), where ``*P`` is an optional batch of references (one per system;
    then times must be ``[*P, 1]``).
    A Lissajous curve is the ``K = 1`` case with incommensurate frequencies.

    Examples:
        >>> import torch
        >>> ref = MultiSineTrajectory(amplitude=[[0.3, 0.1]], frequency=[[1.0, 3.0]], phase=[[0.0, 0.0]], duration=5.0)
        >>> ref(torch.zeros(1, 1))[1]  # 0.3 * 1 + 0.1 * 3
        tensor([[0.6000]])
    """

    def __init__(self, amplitude, frequency, duration: float, *, phase=None, offset=None, rate=None) -> None:
        self.amplitude = torch.as_tensor(amplitude, dtype=F64)
        if self.amplitude.ndim < 2:
            raise ValueError(f"MultiSineTrajectory: expected amplitude of shape [*P, n, K], got {tuple(self.amplitude.shape)}.")
        shape = self.amplitude.shape
        self.frequency = torch.as_tensor(frequency, dtype=F64).expand(shape).clone()
        self.phase = torch.zeros(shape, dtype=F64) if phase is None else torch.as_tensor(phase, dtype=F64).expand(shape).clone()
        self.offset = (torch.zeros(shape[:-1], dtype=F64) if offset is None
                       else torch.as_tensor(offset, dtype=F64).expand(shape[:-1]).clone())
        self.rate = (torch.zeros(shape[:-1], dtype=F64) if rate is None
                     else torch.as_tensor(rate, dtype=F64).expand(shape[:-1]).clone())
        for name in ("amplitude", "frequency", "phase", "offset", "rate"):
            if not torch.isfinite(getattr(self, name)).all():
                raise ValueError(f"MultiSineTrajectory: {name} must be finite.")
        self.n_dof, self.duration = int(shape[-2]), _positive_duration("MultiSineTrajectory", duration)
        self.batch_shape = torch.Size(shape[:-2])

    def evaluate(self, t):
        arg = self.frequency * t.unsqueeze(-1) + self.phase  # [*B, n, K]
        s, c = torch.sin(arg), torch.cos(arg)
        a, w = self.amplitude, self.frequency
        drift = self.rate * t
        return self.offset + drift + (a * s).sum(-1), self.rate + (a * w * c).sum(-1), -(a * w * w * s).sum(-1)


class SplineTrajectory(Trajectory):
    """A clamped cubic spline through ``waypoints`` at ``times``: at rest at both ends, continuous acceleration.

    After the last waypoint the reference holds it until ``duration``. :func:`random_spline` draws waypoints
    uniformly inside a box (e.g. a joint range).

    Examples:
        >>> import torch
        >>> ref = SplineTrajectory(times=[0.0, 1.0, 2.0], waypoints=[[0.0], [0.5], [0.2]], duration=3.0)
        >>> q, qd, _ = ref(torch.tensor([[1.0], [2.5]]))
        >>> q.flatten(), qd[1]
        (tensor([0.5000, 0.2000]), tensor([0.]))
    """

    def __init__(self, times: Sequence[float], waypoints, duration: float | None = None) -> None:
        from scipy.interpolate import CubicSpline

        knots = torch.as_tensor(times, dtype=F64).flatten()
        points = torch.as_tensor(waypoints, dtype=F64)
        if points.ndim != 2 or points.shape[0] != knots.numel() or knots.numel() < 2:
            raise ValueError(
                f"SplineTrajectory: expected at least 2 times and one waypoint row [n] per time, got {knots.numel()} "
                f"times and waypoints of shape {tuple(points.shape)}."
            )
        if knots[0] != 0 or (knots.diff() <= 0).any():
            raise ValueError(f"SplineTrajectory: times must start at 0 and increase, got {knots.tolist()}.")
        spline = CubicSpline(knots.numpy(), points.numpy(), bc_type="clamped")
        self.knots = knots
        self.coefficients = torch.as_tensor(spline.c, dtype=F64)  # [4, segments, n], highest power first
        self.n_dof = int(points.shape[1])
        self.duration = _positive_duration("SplineTrajectory", float(knots[-1]) if duration is None else duration)
        if self.duration < float(knots[-1]):
            raise ValueError(f"SplineTrajectory: duration {self.duration} ends before the last waypoint at {float(knots[-1])}.")

    def evaluate(self, t):
        end = self.knots[-1]
        tc = t.clamp(0.0, float(end))
        idx = (torch.searchsorted(self.knots, tc.squeeze(-1).contiguous(), right=True) - 1).clamp(0, self.knots.numel() - 2)
        x = tc - self.knots[idx].unsqueeze(-1)
        c3, c2, c1, c0 = (self.coefficients[i][idx] for i in range(4))
        moving = (t <= end).to(F64)  # held after the last waypoint: velocity and acceleration zero
        q = ((c3 * x + c2) * x + c1) * x + c0
        qd = ((3 * c3 * x + 2 * c2) * x + c1) * moving
        qdd = (6 * c3 * x + 2 * c2) * moving
        return q, qd, qdd


def random_spline(low, high, *, waypoints: int, duration: float, generator: torch.Generator,
                  start=None, hold: float = 0.0) -> SplineTrajectory:
    """A :class:`SplineTrajectory` through ``waypoints`` uniform random points in the box ``[low, high]``.

    The knots are evenly spaced over ``duration - hold`` and the reference holds the last point for ``hold`` s;
    ``start`` fixes the first point (default: the box's centre).

    Examples:
        >>> import torch
        >>> ref = random_spline([-1.0, -1.0], [1.0, 1.0], waypoints=5, duration=8.0, generator=torch.Generator().manual_seed(0))
        >>> ref.n_dof, ref.duration
        (2, 8.0)
    """
    low, high = torch.as_tensor(low, dtype=F64), torch.as_tensor(high, dtype=F64)
    if low.shape != high.shape or (high <= low).any():
        raise ValueError(f"random_spline: expected low < high of one shape, got {low.tolist()} and {high.tolist()}.")
    if waypoints < 2:
        raise ValueError(f"random_spline: expected at least 2 waypoints, got {waypoints}.")
    if not 0 <= hold < duration:
        raise ValueError(f"random_spline: the waypoints span duration - hold, so expected 0 <= hold < duration, got "
                         f"hold={hold} and duration={duration}.")
    points = low + (high - low) * torch.rand((waypoints, low.numel()), generator=generator, dtype=F64)
    points[0] = 0.5 * (low + high) if start is None else torch.as_tensor(start, dtype=F64)
    times = torch.linspace(0.0, duration - hold, waypoints, dtype=F64)
    return SplineTrajectory(times, points, duration)


class SmoothStart(Trajectory):
    r"""A reference blended in from rest: :math:`q_s = q(0) + w(t)\,(q(t) - q(0))` with a quintic ramp :math:`w`.

    :math:`w` rises from 0 to 1 over ``ramp_time`` with zero first and second derivatives at both ends, so the
    blended reference starts at rest at :math:`q(0)` (where the environment starts the system) and equals the
    original after the ramp: its error measures tracking, not a start transient.

    Examples:
        >>> import torch
        >>> ref = SmoothStart(SineTrajectory(amplitude=0.5, frequency=2.0, duration=5.0, n_dof=1), ramp_time=1.0)
        >>> ref(torch.zeros(1, 1))[1], ref(torch.tensor([[2.0]]))[0]  # at rest at 0; the sine itself after 1 s
        (tensor([[0.]]), tensor([[-0.3784]]))
    """

    def __init__(self, base: Trajectory, ramp_time: float) -> None:
        if not 0 < ramp_time <= base.duration:
            raise ValueError(f"SmoothStart: expected 0 < ramp_time <= duration ({base.duration}), got {ramp_time}.")
        self.base, self.ramp_time = base, float(ramp_time)
        self.n_dof, self.duration, self.batch_shape = base.n_dof, base.duration, base.batch_shape

    def evaluate(self, t):
        q, qd, qdd = self.base.evaluate(t)
        q0 = self.base.evaluate(torch.zeros_like(t))[0]
        s = (t / self.ramp_time).clamp(0.0, 1.0)
        w = s**3 * (10 - 15 * s + 6 * s**2)
        dw = 30 * s**2 * (1 - s) ** 2 / self.ramp_time
        ddw = 60 * s * (1 - s) * (1 - 2 * s) / self.ramp_time**2
        dq = q - q0
        return q0 + w * dq, dw * dq + w * qd, ddw * dq + 2 * dw * qd + w * qdd

    def durations(self):
        return self.base.durations()

    def resample(self, mask, generator):
        self.base.resample(mask, generator)


class RandomMultiSine(Trajectory):
    r"""A family of random multi-sine references, one member per system, redrawn when its episode resets.

    Each coordinate ``i`` of each member is :math:`o_i + \sum_{k=1}^{K} a_{ik} \sin(\omega_{ik} t + \varphi_{ik})`
    blended in from rest (:class:`SmoothStart`), with :math:`\omega_{ik}` uniform in ``frequency``, phases uniform,
    amplitudes uniform in :math:`[0, 1]` rescaled so that :math:`\sum_k a_{ik}` is uniform in
    ``[amplitude_min, 1] * amplitude_i`` (so the reference stays inside ``offset_i +- amplitude_i``), and the offset
    uniform in ``[offset_low_i, offset_high_i]``. The training reference of the split protocol: it excites the
    whole box rather than one curve.

    Args:
        n_dof: coordinates.
        duration: seconds per member (an episode).
        amplitude: the largest excursion from the offset per coordinate (scalar or ``n`` values).
        frequency: ``(low, high)`` angular frequencies in rad/s.
        components: sines per coordinate ``K``.
        offset: ``(low, high)``, each a scalar or ``n`` values.
        rate: ``(low, high)`` of a linear drift ``rate * t`` per coordinate (a free rotation, like a drone's yaw,
            then visits every angle), each a scalar or ``n`` values; ``(0, 0)`` = none.
        amplitude_min: the smallest share of ``amplitude`` a member reaches.
        ramp_time: seconds of the blend from rest (``0``: no blend).
        batch_size: members (the environment's batch).
        seed: seed of the first draw; later draws use the environment's generator.

    Examples:
        >>> import torch
        >>> family = RandomMultiSine(2, duration=5.0, amplitude=[0.8, 1.0], batch_size=4)
        >>> q, qd, _ = family(torch.zeros(4, 1))
        >>> qd.abs().max().item()  # at rest at t = 0
        0.0
        >>> q_one = family(torch.ones(4, 1))[0]
        >>> family.resample(torch.tensor([True, False, False, False]), torch.Generator().manual_seed(1))
        >>> (family(torch.ones(4, 1))[0] != q_one).any(-1).tolist()  # only member 0 changed
        [True, False, False, False]
    """

    def __init__(
        self, n_dof: int, duration: float, *, amplitude: float | Sequence[float] = 0.5,
        frequency: tuple[float, float] = (0.5, 2.0), components: int = 3,
        offset: tuple[float | Sequence[float], float | Sequence[float]] = (0.0, 0.0),
        rate: tuple[float | Sequence[float], float | Sequence[float]] = (0.0, 0.0), amplitude_min: float = 0.5,
        ramp_time: float = 1.0, batch_size: int | Sequence[int] = (), seed: int = 0,
    ) -> None:
        self.n_dof, self.duration = int(n_dof), _positive_duration("RandomMultiSine", duration)
        self.amplitude = _as_vector(amplitude, self.n_dof, "amplitude")
        low, high = (float(f) for f in frequency)
        if not 0 <= low <= high:
            raise ValueError(f"RandomMultiSine: expected 0 <= frequency low <= high, got {frequency}.")
        if components < 1 or not 0 <= amplitude_min <= 1 or ramp_time < 0:
            raise ValueError(
                f"RandomMultiSine: expected components >= 1, 0 <= amplitude_min <= 1, ramp_time >= 0, got {components}, "
                f"{amplitude_min}, {ramp_time}."
            )
        self.frequency, self.components, self.amplitude_min = (low, high), int(components), float(amplitude_min)
        self.offset_low = _as_vector(offset[0], self.n_dof, "offset low")
        self.offset_high = _as_vector(offset[1], self.n_dof, "offset high")
        self.rate_low = _as_vector(rate[0], self.n_dof, "rate low")
        self.rate_high = _as_vector(rate[1], self.n_dof, "rate high")
        if (self.offset_high < self.offset_low).any() or (self.rate_high < self.rate_low).any():
            raise ValueError(f"RandomMultiSine: expected low <= high, got offset {offset} and rate {rate}.")
        self.ramp_time = min(float(ramp_time), self.duration)
        self.batch_shape = torch.Size([batch_size] if isinstance(batch_size, int) else batch_size)
        shape = (*self.batch_shape, self.n_dof, self.components)
        self._sines = MultiSineTrajectory(torch.zeros(shape), torch.zeros(shape), self.duration)
        self._sines.batch_shape = self.batch_shape
        self._curve: Trajectory = SmoothStart(self._sines, self.ramp_time) if self.ramp_time > 0 else self._sines
        self.resample(torch.ones(self.batch_shape, dtype=torch.bool), torch.Generator().manual_seed(seed))

    def resample(self, mask, generator):
        mask = torch.as_tensor(mask, dtype=torch.bool).reshape(self.batch_shape)
        m = int(mask.sum())
        if m == 0:
            return
        n, k = self.n_dof, self.components
        draw = lambda *shape: torch.rand(shape, generator=generator, dtype=F64)  # noqa: E731
        weights = draw(m, n, k)
        share = self.amplitude_min + (1 - self.amplitude_min) * draw(m, n, 1)
        amplitude = self.amplitude.unsqueeze(-1) * share * weights / weights.sum(-1, keepdim=True)
        low, high = self.frequency
        sines = self._sines
        sines.amplitude[mask] = amplitude
        sines.frequency[mask] = low + (high - low) * draw(m, n, k)
        sines.phase[mask] = 2 * math.pi * draw(m, n, k)
        sines.offset[mask] = self.offset_low + (self.offset_high - self.offset_low) * draw(m, n)
        sines.rate[mask] = self.rate_low + (self.rate_high - self.rate_low) * draw(m, n)

    def evaluate(self, t):
        return self._curve.evaluate(t)

    def member(self, index: int) -> Trajectory:
        """A copy of the current member ``index`` (of the flattened batch) as a single, fixed reference."""
        flat = lambda x: x.reshape(-1, *x.shape[len(self.batch_shape):])[index].clone()  # noqa: E731
        s = self._sines
        curve = MultiSineTrajectory(flat(s.amplitude), flat(s.frequency), self.duration, phase=flat(s.phase),
                                    offset=flat(s.offset), rate=flat(s.rate))
        return SmoothStart(curve, self.ramp_time) if self.ramp_time > 0 else curve


class PointToPointTrajectory(Trajectory):
    r"""Rest-to-rest minimum-jerk moves through fixed waypoints, one move per ``duration / moves`` seconds.

    :math:`q_d = p_k + (p_{k+1} - p_k)\,s(x)`, :math:`s(x) = 10x^3 - 15x^4 + 6x^5`, :math:`x = (t - kT)/T`; at rest
    at every waypoint, holding the last. A member of :class:`RandomPointToPoint` (``member``) is one.

    Args:
        waypoints: ``[*batch, moves + 1, n]`` positions (a single reference: ``[moves + 1, n]``).
        duration: seconds for all the moves.

    Examples:
        >>> import torch
        >>> ref = PointToPointTrajectory([[0.0, 0.0], [1.0, -1.0], [0.5, 0.5]], duration=2.0)
        >>> q, qd, _ = ref(torch.tensor([1.0]))
        >>> q.tolist(), qd.abs().max().item()  # at the second waypoint, at rest
        ([1.0, -1.0], 0.0)
    """

    def __init__(self, waypoints, duration: float) -> None:
        self.waypoints = torch.as_tensor(waypoints, dtype=F64)
        if self.waypoints.dim() < 2 or self.waypoints.shape[-2] < 2:
            raise ValueError(f"PointToPointTrajectory: expected waypoints [..., moves + 1 >= 2, n], got "
                             f"{tuple(self.waypoints.shape)}.")
        self.n_dof, self.moves = self.waypoints.shape[-1], self.waypoints.shape[-2] - 1
        self.duration = _positive_duration(type(self).__name__, duration)
        self.batch_shape = self.waypoints.shape[:-2]

    def evaluate(self, t):
        period = self.duration / self.moves
        k = (t / period).floor().clamp(0, self.moves - 1)  # [..., *B, 1]: the move under way (the last one holds)
        x = (t / period - k).clamp(0.0, 1.0)
        # the waypoints broadcast over t's leading dims (a time axis in front of the batch, for a reference table)
        points = self.waypoints.expand(*t.shape[:-1], self.moves + 1, self.n_dof)
        index = k.long().unsqueeze(-1).expand(*t.shape[:-1], 1, self.n_dof)
        start = points.gather(-2, index).squeeze(-2)
        delta = points.gather(-2, index + 1).squeeze(-2) - start
        s = x**3 * (10 - 15 * x + 6 * x**2)
        ds = 30 * x**2 * (1 - x) ** 2 / period
        dds = 60 * x * (1 - x) * (1 - 2 * x) / period**2
        return start + delta * s, delta * ds, delta * dds


class RandomPointToPoint(PointToPointTrajectory):
    r"""A family of random point-to-point references: rest-to-rest moves between waypoints drawn uniformly in a box.

    Each member starts at a random waypoint :math:`p_0` and makes ``moves`` minimum-jerk moves of equal length,
    :math:`q_d = p_k + (p_{k+1} - p_k)\,s(x)` with :math:`s(x) = 10x^3 - 15x^4 + 6x^5` and
    :math:`x = (t - kT)/T \in [0, 1]`, :math:`T` = ``duration / moves`` (at rest at every waypoint, peak speed
    :math:`1.875\,|\Delta p| / T`, peak acceleration :math:`5.77\,|\Delta p| / T^2`). Where a sine family's
    positions pile up about its offsets (a sine spends most of its time near its extremes, and the sum of
    independent offsets and excursions rarely reaches a corner of the box), the waypoints fill the box uniformly,
    so its corners are visited as often as its centre: the positions a model of ``D(q)`` and ``G(q)`` is fitted on.

    Args:
        n_dof: coordinates.
        duration: seconds per member (an episode).
        low, high: the box of the waypoints, each a scalar or ``n`` values.
        moves: moves per member (``moves + 1`` waypoints).
        batch_size: members (the environment's batch).
        seed: seed of the first draw; later draws use the environment's generator.

    Examples:
        >>> import torch
        >>> family = RandomPointToPoint(2, duration=4.0, low=-1.0, high=1.0, moves=2, batch_size=3)
        >>> q, qd, _ = family(torch.tensor([[0.0], [2.0], [4.0]]))
        >>> qd.abs().max().item(), bool((q.abs() <= 1).all())  # at rest at the waypoints, inside the box
        (0.0, True)
    """

    def __init__(self, n_dof: int, duration: float, *, low: float | Sequence[float], high: float | Sequence[float],
                 moves: int = 2, batch_size: int | Sequence[int] = (), seed: int = 0) -> None:
        self.n_dof, self.duration = int(n_dof), _positive_duration("RandomPointToPoint", duration)
        self.low, self.high = _as_vector(low, self.n_dof, "low"), _as_vector(high, self.n_dof, "high")
        if (self.high <= self.low).any() or moves < 1:
            raise ValueError(f"RandomPointToPoint: expected low < high and moves >= 1, got {self.low.tolist()}, "
                             f"{self.high.tolist()} and {moves}.")
        self.moves = int(moves)
        self.batch_shape = torch.Size([batch_size] if isinstance(batch_size, int) else batch_size)
        self.waypoints = torch.zeros((*self.batch_shape, self.moves + 1, self.n_dof), dtype=F64)
        self.resample(torch.ones(self.batch_shape, dtype=torch.bool), torch.Generator().manual_seed(seed))

    @classmethod
    def covering(cls, sines: RandomMultiSine, moves: int = 4, seed: int = 0) -> RandomPointToPoint:
        """The family over the box ``sines`` reaches (its offset range widened by its amplitude), with its members'
        duration and batch shape: the point-to-point half of a box-filling :class:`RandomMixture`."""
        return cls(sines.n_dof, sines.duration, low=(sines.offset_low - sines.amplitude).tolist(),
                   high=(sines.offset_high + sines.amplitude).tolist(), moves=moves, batch_size=sines.batch_shape,
                   seed=seed)

    def resample(self, mask, generator):
        mask = torch.as_tensor(mask, dtype=torch.bool).reshape(self.batch_shape)
        m = int(mask.sum())
        if m:
            u = torch.rand((m, self.moves + 1, self.n_dof), generator=generator, dtype=F64)
            self.waypoints[mask] = self.low + (self.high - self.low) * u

    def member(self, index: int) -> PointToPointTrajectory:
        """A copy of the current member ``index`` (of the flattened batch) as a single, fixed reference."""
        return PointToPointTrajectory(self.waypoints.reshape(-1, self.moves + 1, self.n_dof)[index].clone(),
                                      self.duration)


class RandomMixture(Trajectory):
    """A family whose members are drawn from several families: each system picks one at random at every reset.

    The families must share ``n_dof``, ``duration`` and ``batch_shape``; every family is evaluated and each member
    reads the one it picked (``probabilities``, default uniform).

    Examples:
        >>> import torch
        >>> sines = RandomMultiSine(2, duration=5.0, amplitude=0.5, batch_size=6)
        >>> moves = RandomPointToPoint(2, duration=5.0, low=-1.0, high=1.0, batch_size=6)
        >>> mix = RandomMixture([sines, moves])
        >>> t = torch.ones(6, 1)
        >>> mix.choice.tolist()  # which family each member follows
        [1, 1, 0, 1, 1, 1]
        >>> torch.equal(mix(t)[0][mix.choice == 1], moves(t)[0][mix.choice == 1])
        True
    """

    def __init__(self, families: Sequence[Trajectory], probabilities: Sequence[float] | None = None,
                 seed: int = 0) -> None:
        self.families = list(families)
        keys = {(f.n_dof, f.duration, tuple(f.batch_shape)) for f in self.families}
        if not self.families or len(keys) != 1:
            raise ValueError(f"RandomMixture: expected families of one n_dof, duration and batch_shape, got {sorted(keys)}.")
        first = self.families[0]
        self.n_dof, self.duration, self.batch_shape = first.n_dof, first.duration, first.batch_shape
        p = torch.ones(len(self.families), dtype=F64) if probabilities is None else torch.as_tensor(probabilities, dtype=F64)
        if p.shape != (len(self.families),) or (p < 0).any() or p.sum() <= 0:
            raise ValueError(f"RandomMixture: expected {len(self.families)} non-negative probabilities, got {p.tolist()}.")
        self.probabilities = p / p.sum()
        self.choice = torch.zeros(self.batch_shape, dtype=torch.long)
        self._pick(torch.ones(self.batch_shape, dtype=torch.bool), torch.Generator().manual_seed(seed))

    def _pick(self, mask, generator):
        m = int(mask.sum())
        if m:
            self.choice[mask] = torch.multinomial(self.probabilities, m, replacement=True, generator=generator)

    def resample(self, mask, generator):
        mask = torch.as_tensor(mask, dtype=torch.bool).reshape(self.batch_shape)
        for family in self.families:
            family.resample(mask, generator)
        self._pick(mask, generator)

    def evaluate(self, t):
        outs = [f.evaluate(t) for f in self.families]
        pick = self.choice.unsqueeze(-1)  # [*B, 1]: broadcasts over t's leading dims and the coordinates
        result = outs[0]
        for j, out in enumerate(outs[1:], start=1):
            result = tuple(torch.where(pick == j, o, r) for o, r in zip(out, result))
        return result

    def durations(self):
        return self.families[0].durations()


class TrajectoryStack(Trajectory):
    """Several references side by side: batch element ``i`` follows ``trajectories[i]`` (one suite, one env).

    Members are single references of one ``n_dof``. The stack lasts as long as its longest member; each member's
    own duration is in :meth:`durations` (an environment ends each system's episode there). After its end a member
    is evaluated past its duration (it is never scored there).

    Args:
        trajectories: the references, in batch order (a dict keeps its names in :attr:`names`).

    Examples:
        >>> import torch
        >>> slow, fast = SineTrajectory(0.1, 1.0, 4.0, n_dof=2), SineTrajectory(0.1, 3.0, 2.0, n_dof=2)
        >>> stack = TrajectoryStack({"slow": slow, "fast": fast})
        >>> stack.names, stack.durations().tolist()
        (['slow', 'fast'], [4.0, 2.0])
        >>> stack(torch.zeros(2, 1))[1][:, 0]
        tensor([0.1000, 0.3000])
    """

    def __init__(self, trajectories: Sequence[Trajectory] | dict[str, Trajectory]) -> None:
        if isinstance(trajectories, dict):
            self.names, members = [str(k) for k in trajectories], list(trajectories.values())
        else:
            members = list(trajectories)
            self.names = [f"reference_{i}" for i in range(len(members))]
        if not members:
            raise ValueError("TrajectoryStack: expected at least one trajectory.")
        n = {m.n_dof for m in members}
        if len(n) != 1:
            raise ValueError(f"TrajectoryStack: every member must have the same n_dof, got {sorted(n)}.")
        if any(m.batch_shape for m in members):
            raise ValueError("TrajectoryStack: members must be single references (batch_shape ()), not families.")
        self.members = members
        self.n_dof = n.pop()
        self.duration = max(m.duration for m in members)
        self.batch_shape = torch.Size([len(members)])

    def evaluate(self, t):
        if t.dim() < 2 or t.shape[-2] != len(self.members):
            raise ValueError(f"TrajectoryStack of {len(self.members)} references expects times [..., {len(self.members)}, 1], "
                             f"got {tuple(t.shape)}.")
        outs = [m.evaluate(t[..., i : i + 1, :]) for i, m in enumerate(self.members)]
        return tuple(torch.cat(parts, -2) for parts in zip(*outs))

    def durations(self):
        return torch.tensor([m.duration for m in self.members], dtype=F64)


def make_trajectory(name: str, **kwargs) -> Trajectory:
    """Build a trajectory by class name: ``sine``, ``quintic``, ``step``, ``chirp``, ``spline``, ``multisine``."""
    kinds = {"sine": SineTrajectory, "quintic": QuinticTrajectory, "step": StepTrajectory, "chirp": ChirpTrajectory,
             "spline": SplineTrajectory, "multisine": MultiSineTrajectory}
    if name not in kinds:
        raise ValueError(f"Unknown trajectory {name!r}: expected one of {sorted(kinds)}.")
    return kinds[name](**kwargs)


__all__ = [
    "ChirpTrajectory", "MultiSineTrajectory", "PointToPointTrajectory", "QuinticTrajectory", "RandomMultiSine",
    "SineTrajectory", "SmoothStart",
    "SplineTrajectory", "StepTrajectory", "Trajectory", "TrajectoryStack", "make_trajectory", "random_spline",
]
