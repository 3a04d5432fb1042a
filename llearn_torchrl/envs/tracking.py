"""Batched trajectory-tracking environments for fully actuated systems in generalised coordinates.

Every system in this package (the 2-DOF arm, the Crazyflie's attitude, a user's own system) is exposed as the same
TorchRL environment contract, so one collector, one loss and one controller work on all of them:

* observations ``q``, ``qdot`` (the generalised coordinates and velocities), the reference ``q_ref``, ``qdot_ref``,
  ``qddot_ref`` at the current time, ``time`` (seconds since the episode started) and ``observation``, a flat vector
  for black-box RL baselines (kinematics, tracking errors, normalised time);
* action ``action``: the generalised force ``u`` of eq. (4), bounded by the actuator limits;
* ``reward``: a weighted sum of exponentials of negative squared tracking errors (used by the RL baselines only);
* ``terminated`` when the simulation diverges (non-finite or runaway state), ``truncated`` at the end of the
  reference.
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from llearn_torchrl.envs.trajectories import Trajectory


class TrackingEnvBase(EnvBase):
    """Common specs, references, reward and bookkeeping of a batched tracking environment.

    Subclasses implement :meth:`_simulate` (and may override :meth:`_initial_state`) on plain batched tensors; this
    class turns them into a TorchRL ``EnvBase`` with partial resets. The state lives in the environment (like a
    physics engine), not in the tensordict. Each episode starts at rest at the reference's start ``q_ref(0)``.
    :meth:`reset_systems`, :meth:`advance` and :meth:`measure` are the same episode on plain tensors, without
    TensorDict bookkeeping (the evaluation's fast path).

    Args:
        trajectory: the reference to track; its ``duration`` sets the episode length. A family
            (:class:`~llearn_torchrl.envs.RandomMultiSine`) or a :class:`~llearn_torchrl.envs.TrajectoryStack`
            gives each system its own reference and episode length.
        action_low, action_high: generalised-force limits, one per coordinate (or a scalar).
        control_dt: seconds per control step (the action is held over it).
        batch_size: number of independent systems simulated side by side.
        reward_scales: ``(position, velocity)`` error scales of the reward's exponentials.
        reward_weights: ``(position, velocity)`` weights of the reward's exponentials.
        max_velocity: a state with ``|qdot|`` above this (or non-finite) counts as diverged and ends the episode.
        max_tracking_error: a state with ``|q_ref - q|`` above this in any coordinate also ends the episode
            (``terminated``); ``None`` = no bound. For RL on a system that can tumble: without it, random
            exploration fills the replay buffer with states no policy recovers from, all of reward ~0.
        observation_noise: ``(q, qdot)`` standard deviations of Gaussian sensor noise added to the observations.

    Examples:
        >>> import torch
        >>> from llearn_torchrl.envs import SineTrajectory
        >>> class Integrator(TrackingEnvBase):  # qddot = u
        ...     def _simulate(self, u):
        ...         self._q = self._q + self.control_dt * self._qdot
        ...         self._qdot = self._qdot + self.control_dt * u
        >>> env = Integrator(SineTrajectory(0.1, 1.0, duration=1.0), -1.0, 1.0, control_dt=0.1)
        >>> env.rollout(20)["next", "truncated"].sum()
        tensor(1)
    """

    batch_locked = True
    coordinate_names: tuple[str, ...] | None = None
    #: a simulator outside torch (PyBullet) keeps its state on the CPU whatever ``device`` is: :meth:`measure` and
    #: :meth:`advance` move what crosses the boundary, so the policy sees ``device`` tensors either way
    host_simulation: bool = False
    #: the most reference values (control steps x systems x coordinates) an episode's reference table may hold;
    #: beyond it the reference is evaluated at every step instead (see :meth:`reset_systems`)
    reference_table_limit: int = 1 << 21

    def __init__(
        self,
        trajectory: Trajectory,
        action_low: float | Sequence[float],
        action_high: float | Sequence[float],
        *,
        control_dt: float,
        batch_size: int | Sequence[int] = (),
        reward_scales: tuple[float, float] = (0.1, 1.0),
        reward_weights: tuple[float, float] = (1.0, 0.2),
        max_velocity: float = 100.0,
        max_tracking_error: float | None = None,
        observation_noise: tuple[float, float] = (0.0, 0.0),
        dtype: torch.dtype = torch.float32,
        device: torch.device | str | None = None,
    ) -> None:
        batch_size = torch.Size([batch_size] if isinstance(batch_size, int) else batch_size)
        super().__init__(batch_size=batch_size, device=device)
        if control_dt <= 0:
            raise ValueError(f"control_dt: expected a positive number of seconds, got {control_dt}.")
        self.n_dof = trajectory.n_dof
        self.control_dt = float(control_dt)
        self.dtype = dtype
        self._sim_device = torch.device("cpu") if self.host_simulation or self.device is None else self.device
        self._steps = torch.zeros((*self.batch_size, 1), dtype=torch.long, device=self._sim_device)
        self._table: torch.Tensor | None = None
        self._last_step = 0  # the largest entry of _steps, kept on the host: no device sync per step
        self._tabulable = True  # False once a reference could not be evaluated on a whole episode's times at once
        self.trajectory = trajectory
        self.reward_scales = tuple(float(s) for s in reward_scales)
        self.reward_weights = tuple(float(w) for w in reward_weights)
        self.max_velocity = float(max_velocity)
        if max_tracking_error is not None and not max_tracking_error > 0:
            raise ValueError(f"max_tracking_error: expected a positive bound or None, got {max_tracking_error}.")
        self.max_tracking_error = None if max_tracking_error is None else float(max_tracking_error)
        self.observation_noise = tuple(float(s) for s in observation_noise)
        self._rng = torch.Generator().manual_seed(0)
        low = torch.as_tensor(action_low, dtype=dtype).expand(self.n_dof).clone()
        high = torch.as_tensor(action_high, dtype=dtype).expand(self.n_dof).clone()
        if (high <= low).any():
            raise ValueError(f"action limits: expected low < high, got low={low.tolist()}, high={high.tolist()}.")
        self._make_specs(low, high)
        shape = (*self.batch_size, self.n_dof)
        self._q = torch.zeros(shape, dtype=dtype, device=self._sim_device)
        self._qdot = torch.zeros(shape, dtype=dtype, device=self._sim_device)

    # ------------------------------------------------------------- reference
    @property
    def trajectory(self) -> Trajectory:
        """The reference; assigning a new one (of the same ``n_dof``) takes effect at the next reset."""
        return self._trajectory

    @trajectory.setter
    def trajectory(self, trajectory: Trajectory) -> None:
        if trajectory.n_dof != self.n_dof:
            raise ValueError(f"trajectory: expected {self.n_dof} coordinates, got a reference with {trajectory.n_dof}.")
        if trajectory.batch_shape and trajectory.batch_shape != self.batch_size:
            raise ValueError(
                f"trajectory: a reference batched as {tuple(trajectory.batch_shape)} needs an env of that batch_size, "
                f"got batch_size {tuple(self.batch_size)}."
            )
        self._trajectory = trajectory
        self._table = None  # the new reference is evaluated step by step until the next reset tabulates it
        steps = torch.round(trajectory.durations() / self.control_dt).to(torch.long)
        #: control steps of each system's episode ([*B, 1]); ``horizon`` is the longest
        self.horizons = steps.expand(self.batch_size).unsqueeze(-1).to(self._sim_device, copy=True)
        self.horizon = int(self.horizons.max()) if self.horizons.numel() else int(steps.max())

    # ------------------------------------------------------------------ specs
    def _make_specs(self, low: torch.Tensor, high: torch.Tensor) -> None:
        b, n = self.batch_size, self.n_dof
        vec = lambda k: Unbounded(shape=(*b, k), dtype=self.dtype, device=self.device)  # noqa: E731
        self.observation_spec = Composite(
            q=vec(n), qdot=vec(n), q_ref=vec(n), qdot_ref=vec(n), qddot_ref=vec(n), time=vec(1),
            observation=vec(4 * n + 1), u_applied=vec(n),
            **{k: vec(d) for k, d in self._extra_observations().items()}, shape=b, device=self.device,
        )
        self.action_spec = Bounded(
            low=low.expand(*b, n).clone(), high=high.expand(*b, n).clone(), shape=(*b, n), dtype=self.dtype,
            device=self.device,
        )
        self.reward_spec = Unbounded(shape=(*b, 1), dtype=self.dtype, device=self.device)
        flag = lambda: Categorical(2, shape=(*b, 1), dtype=torch.bool, device=self.device)  # noqa: E731
        self.done_spec = Composite(done=flag(), terminated=flag(), truncated=flag(), shape=b, device=self.device)

    @property
    def action_low(self) -> torch.Tensor:
        return self.action_spec.space.low[(0,) * len(self.batch_size)]

    @property
    def action_high(self) -> torch.Tensor:
        return self.action_spec.space.high[(0,) * len(self.batch_size)]

    # ------------------------------------------------------- subclass hooks
    def _extra_observations(self) -> dict[str, int]:
        """Names and sizes of extra per-step entries a subclass's :meth:`_simulate` returns (zeros at reset)."""
        return {}

    def _initial_state(self, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(q, qdot)`` for the ``mask.sum()`` systems being reset: at rest at their reference's start ``q_ref(0)``."""
        q0 = self.trajectory(torch.zeros((*self.batch_size, 1), dtype=torch.float64, device=self._sim_device))[0]
        q0 = q0.to(self.dtype)
        q0 = q0.expand(*self.batch_size, self.n_dof)[mask]
        return q0, torch.zeros_like(q0)

    def _simulate(self, u: torch.Tensor) -> None:
        """Advance ``self._q``, ``self._qdot`` by one control step under the held generalised force ``u``."""
        raise NotImplementedError

    # ----------------------------------------------------------- env logic
    def measure(self) -> dict[str, torch.Tensor]:
        """The measured state and the reference now, as plain tensors: ``q``, ``qdot`` (with the sensor noise),
        ``q_ref``, ``qdot_ref``, ``qddot_ref`` and ``time`` (seconds since each system's episode started)."""
        time = self._steps.to(self.dtype) * self.control_dt
        q_ref, qdot_ref, qddot_ref = self._reference(time)
        # Copies: the state is updated in place at reset, which must not rewrite data already handed out.
        q, qdot = self._q.clone(), self._qdot.clone()
        sq, sqd = self.observation_noise
        if sq > 0 or sqd > 0:  # drawn on the CPU generator: the same noise on every device
            q = q + sq * torch.randn(q.shape, generator=self._rng, dtype=q.dtype).to(q.device)
            qdot = qdot + sqd * torch.randn(qdot.shape, generator=self._rng, dtype=q.dtype).to(q.device)
        return self._to_device(
            {"q": q, "qdot": qdot, "q_ref": q_ref, "qdot_ref": qdot_ref, "qddot_ref": qddot_ref, "time": time})

    def _to_device(self, tensors: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """A host simulator's tensors on the env's ``device`` (a no-op where the simulation runs there)."""
        if self.device is None or self._sim_device == self.device:
            return tensors
        return {k: v.to(self.device) for k, v in tensors.items()}

    def _observe(self, extra: dict | None = None) -> TensorDict:
        out = self.measure()
        q, qdot, time = out["q"], out["qdot"], out["time"]
        out["observation"] = torch.cat([q, qdot, out["q_ref"] - q, out["qdot_ref"] - qdot,
                                        time / self.trajectory.duration], -1)
        if extra:
            out.update(extra)
        return TensorDict(out, batch_size=self.batch_size, device=self.device)

    def reset_systems(self, mask: torch.Tensor | None = None) -> None:
        """Start the episode of the systems in ``mask`` (``[*B]``, default all): a family reference draws new
        members for them, and they start at rest at their reference's ``q_ref(0)`` (:meth:`_initial_state`)."""
        mask = torch.ones(self.batch_size, dtype=torch.bool) if mask is None else mask
        if not mask.any():
            return
        self.trajectory.resample(mask.cpu(), self._rng)  # references hold their parameters on the CPU
        mask = mask.to(self._sim_device)
        q0, qdot0 = self._initial_state(mask)
        self._q[mask] = q0.to(self.dtype)
        self._qdot[mask] = qdot0.to(self.dtype)
        self._steps[mask] = 0
        self._last_step = int(self._steps.max())
        self._tabulate()
        self._on_reset(mask)

    def _tabulate(self) -> None:
        """Evaluate the reference at every control step of the episode at once, for :meth:`measure` to look up.

        A reference is a function of time alone between resets, and the control steps are known in advance, so one
        evaluation on ``[horizon + 1, *B, 1]`` times replaces one per step (a stack of references costs a call per
        member and step otherwise). The times are computed exactly as :meth:`measure` computes them, so the values
        are the same. A reference that cannot take the leading time dimension (a custom ``evaluate`` that indexes
        its input) is evaluated step by step, as is one whose table would exceed :attr:`reference_table_limit`.
        """
        self._table = None
        systems = self.batch_size.numel()
        rows = self.horizon + 1
        if not self._tabulable or rows * systems * self.n_dof > self.reference_table_limit:
            return
        # a reference shared by every system is evaluated once per step and broadcast
        shared = not self.trajectory.batch_shape
        width = 1 if shared else systems
        k = torch.arange(rows, device=self._sim_device).to(self.dtype)
        time = (k * self.control_dt).reshape(rows, *([1] * len(self.batch_size)), 1)
        if not shared:
            time = time.expand(rows, *self.batch_size, 1).contiguous()
        try:
            values = self.trajectory(time)
        except Exception:  # a probe of the reference's shapes only: a real fault recurs in the step-by-step call
            self._tabulable = False
            return
        expected = (rows, *([1] * len(self.batch_size) if shared else self.batch_size), self.n_dof)
        if any(tuple(v.shape) != expected for v in values):
            self._tabulable = False
            return
        table = torch.cat(values, -1).reshape(rows, width, 3 * self.n_dof)
        self._table = table.expand(rows, systems, 3 * self.n_dof) if shared else table
        self._systems = torch.arange(systems, device=self._sim_device)

    def _reference(self, time: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(q_ref, qdot_ref, qddot_ref)`` at the current step, whose ``time`` is given: from the episode's table
        while every system is within it, else evaluated."""
        if self._table is None or self._last_step >= self._table.shape[0]:
            return self.trajectory(time)
        now = self._table[self._steps.reshape(-1), self._systems].reshape(*self.batch_size, 3 * self.n_dof)
        return now.split(self.n_dof, -1)

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is not None:
            mask = mask.reshape(*self.batch_size, -1).any(-1)
        self.reset_systems(mask)
        zeros = lambda d: torch.zeros((*self.batch_size, d), dtype=self.dtype, device=self.device)  # noqa: E731
        out = self._observe({"u_applied": zeros(self.n_dof), **{k: zeros(d) for k, d in self._extra_observations().items()}})
        false = torch.zeros((*self.batch_size, 1), dtype=torch.bool, device=self.device)
        out.update({"done": false, "terminated": false.clone(), "truncated": false.clone()})
        return out

    def _on_reset(self, mask: torch.Tensor) -> None:
        """Hook for subclasses whose simulator keeps state of its own (e.g. a physics engine)."""

    def advance(self, u: torch.Tensor) -> tuple[dict[str, torch.Tensor], torch.Tensor, torch.Tensor]:
        """One control step on plain tensors, without TensorDict bookkeeping (the fast path of evaluation).

        Clips ``u`` to the actuator limits, simulates, and returns ``(extra, terminated, truncated)``: ``extra``
        holds ``u_applied`` (the force applied) and the subclass's extra entries; ``terminated`` (``[*B, 1]``) marks
        a diverged system (non-finite state or ``|qdot| > max_velocity``, its state then zeroed to stay finite) or
        one beyond ``max_tracking_error``; ``truncated`` one at the end of its reference. Read the new state with
        :meth:`measure`.
        """
        if u.shape[-1] != self.n_dof:
            raise ValueError(f"action: expected {self.n_dof} generalised forces per system, got shape {tuple(u.shape)}.")
        u = torch.nan_to_num(u.to(self._sim_device, self.dtype), nan=0.0)
        u = torch.maximum(torch.minimum(u, self.action_high.to(u.device)), self.action_low.to(u.device))
        extra = {"u_applied": u, **(self._simulate(u) or {})}
        self._steps += 1
        self._last_step += 1
        diverged = ~(torch.isfinite(self._q).all(-1) & torch.isfinite(self._qdot).all(-1))
        diverged |= (self._qdot.abs() > self.max_velocity).any(-1)
        if diverged.any():
            # Keep the data finite for whoever stores it; the episode ends and the collector resets it.
            self._q.copy_(torch.nan_to_num(self._q, nan=0.0, posinf=0.0, neginf=0.0))
            self._qdot.copy_(torch.nan_to_num(self._qdot, nan=0.0, posinf=0.0, neginf=0.0).clamp(
                -self.max_velocity, self.max_velocity))
        terminated = diverged.unsqueeze(-1)
        if self.max_tracking_error is not None:
            time = self._steps.to(self.dtype) * self.control_dt
            lost = ((self._reference(time)[0] - self._q).abs() > self.max_tracking_error).any(-1, keepdim=True)
            terminated = terminated | lost
        flags = self._to_device({"terminated": terminated, "truncated": self._steps >= self.horizons})
        return self._to_device(extra), flags["terminated"], flags["truncated"]

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        extra, terminated, truncated = self.advance(tensordict.get("action"))
        out = self._observe(extra)
        out.update({
            "reward": self._reward(out),
            "terminated": terminated, "truncated": truncated, "done": terminated | truncated,
        })
        return out

    def _reward(self, td: TensorDictBase) -> torch.Tensor:
        (sp, sv), (wp, wv) = self.reward_scales, self.reward_weights
        ep = (td["q_ref"] - td["q"]).pow(2).sum(-1, keepdim=True)
        ev = (td["qdot_ref"] - td["qdot"]).pow(2).sum(-1, keepdim=True)
        return wp * torch.exp(-ep / sp**2) + wv * torch.exp(-ev / sv**2)

    def _set_seed(self, seed: int | None) -> None:
        self._rng.manual_seed(0 if seed is None else int(seed))
