"""Rigid-body systems given by their Lagrangian terms, simulated with fixed-step RK4 under a zero-order hold."""
from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

from llearn_torchrl.envs.tracking import TrackingEnvBase
from llearn_torchrl.envs.trajectories import Trajectory
from llearn_torchrl.systems import LagrangianSystem


def _axpy(x, y, alpha=1.0):
    """``x + alpha y`` on numpy arrays, ``torch.add``'s signature."""
    return x + alpha * y


class TwoLinkArm(LagrangianSystem):
    r"""The planar 2-DOF arm of the paper's Section IV (Table 2).

    ``q = (alpha, beta)``: ``alpha`` of link 1 from the downward vertical, ``beta`` of link 2 relative to link 1,
    counter-clockwise positive; ``q = 0`` hangs straight down. Uniform links with centre of mass at ``l / 2`` and
    inertia ``J`` about it. ``payload`` adds a point mass at the tip of link 2 (robustness studies).

    Examples:
        >>> import torch
        >>> D, C, G = TwoLinkArm().terms(torch.zeros(1, 2), torch.zeros(1, 2))
        >>> D
        tensor([[[2.6660, 0.8330],
                 [0.8330, 0.3330]]])
    """

    n_dof = 2

    def __init__(
        self, m1: float = 1.0, m2: float = 1.0, l1: float = 1.0, l2: float = 1.0, inertia: float = 0.083,
        gravity_constant: float = 9.81, payload: float = 0.0,
    ) -> None:
        super().__init__()
        for name, v in dict(m1=m1, m2=m2, l1=l1, l2=l2).items():
            if v <= 0:
                raise ValueError(f"TwoLinkArm: expected {name} > 0, got {v}.")
        if inertia < 0 or payload < 0:
            raise ValueError(f"TwoLinkArm: expected inertia >= 0 and payload >= 0, got {inertia}, {payload}.")
        self.m1, self.l1, self.j1, self.g = m1, l1, inertia, gravity_constant
        # Link 2 with a tip payload is one rigid body: total mass, shifted centre of mass, parallel-axis inertia.
        self.m2 = m2 + payload
        self.lc1 = l1 / 2
        self.lc2 = (m2 * l2 / 2 + payload * l2) / self.m2
        self.j2 = inertia + m2 * (l2 / 2 - self.lc2) ** 2 + payload * (l2 - self.lc2) ** 2
        self._cache: dict = {}

    #: :meth:`forward_dynamics` also takes numpy arrays: :class:`RigidBodyTrackingEnv` simulates up to this many
    #: systems in numpy on the CPU (2-3x torch's speed at every batch in ``benchmarks/perf.py``, "plant step")
    numpy_max_batch = math.inf

    def forward_dynamics(self, q, qdot, u):
        """``D^{-1} (u - C qdot - G)`` in closed form (the 2x2 inverse): the simulator's inner loop, 20 calls a step.

        One expression for torch tensors and numpy arrays of one dtype (the result is of the inputs' kind).
        """
        xp = np if isinstance(q, np.ndarray) else torch
        a1, a2, a3, g1, g2 = self._constants(q)
        a, b, da, db = q[..., 0], q[..., 1], qdot[..., 0], qdot[..., 1]
        a2cb = a2 * xp.cos(b)
        d11, d12 = a1 + 2.0 * a2cb, a3 + a2cb
        h = a2 * xp.sin(b)  # minus the Coriolis factor
        gravity2 = g2 * xp.sin(a + b)
        rhs1 = u[..., 0] + h * db * (db + 2.0 * da) - g1 * xp.sin(a) - gravity2
        rhs2 = u[..., 1] - h * da * da - gravity2
        det = d11 * a3 - d12 * d12
        first, second = (a3 * rhs1 - d12 * rhs2)[..., None], (d11 * rhs2 - d12 * rhs1)[..., None]
        return xp.concatenate([first, second], axis=-1) / det[..., None]  # numpy's stack costs twice this

    def _constants(self, like) -> tuple:
        """The closed form's constants as scalars of ``like``'s dtype: 0-dim tensors for a tensor (a Python float
        times a tensor costs a conversion op), numpy scalars for an array (a float would promote float32)."""
        key = (like.dtype, getattr(like, "device", None))
        if key not in self._cache:
            m1, m2, l1, lc1, lc2, g = self.m1, self.m2, self.l1, self.lc1, self.lc2, self.g
            a3 = m2 * lc2**2 + self.j2
            values = (m1 * lc1**2 + self.j1 + m2 * l1**2 + a3, m2 * l1 * lc2, a3, (m1 * lc1 + m2 * l1) * g, m2 * lc2 * g)
            if isinstance(like, np.ndarray):
                self._cache[key] = tuple(like.dtype.type(v) for v in values)
            else:
                self._cache[key] = tuple(torch.tensor(v, dtype=like.dtype, device=like.device) for v in values)
        return self._cache[key]

    def terms(self, q, qdot):
        a, b = q[..., 0], q[..., 1]
        cb, sb = torch.cos(b), torch.sin(b)
        m1, m2, l1, lc1, lc2 = self.m1, self.m2, self.l1, self.lc1, self.lc2
        d11 = m1 * lc1**2 + self.j1 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * cb) + self.j2
        d12 = m2 * (lc2**2 + l1 * lc2 * cb) + self.j2
        d22 = (m2 * lc2**2 + self.j2) * torch.ones_like(cb)
        D = torch.stack([torch.stack([d11, d12], -1), torch.stack([d12, d22], -1)], -2)
        h = -m2 * l1 * lc2 * sb
        da, db = qdot[..., 0], qdot[..., 1]
        C = torch.stack([torch.stack([h * db, h * (da + db)], -1), torch.stack([-h * da, torch.zeros_like(h)], -1)], -2)
        sab = torch.sin(a + b)
        G = torch.stack([(m1 * lc1 + m2 * l1) * self.g * torch.sin(a) + m2 * lc2 * self.g * sab, m2 * lc2 * self.g * sab], -1)
        return D, C, G


class RigidBodyTrackingEnv(TrackingEnvBase):
    """Tracking env for any :class:`LagrangianSystem`: RK4 at ``control_dt / substeps``, the force held constant.

    Args:
        system: the plant.
        trajectory: the reference.
        action_limit: symmetric generalised-force limit (scalar or one per coordinate).
        control_dt: control period in seconds; ``substeps`` RK4 steps are taken within it.
        friction: viscous joint friction coefficients (robustness studies); the force applied is ``u - friction qdot``.
        **kwargs: forwarded to :class:`TrackingEnvBase` (``batch_size``, reward settings, sensor noise, ...).

    Besides the common keys each step reports ``qddot_true``: the simulator's own acceleration at the start of the
    step. It exists for a labelled ablation only; L-Learning trains on finite differences of the observed velocities.

    Examples:
        >>> from llearn_torchrl.envs import SineTrajectory
        >>> ref = SineTrajectory(amplitude=[0.3, 0.2], frequency=1.0, duration=1.0)
        >>> env = RigidBodyTrackingEnv(TwoLinkArm(), ref, action_limit=30.0, batch_size=2)
        >>> env.horizon, env.rollout(5)["next", "qdot"].shape
        (48, torch.Size([2, 5, 2]))
    """

    def __init__(
        self, system: LagrangianSystem, trajectory: Trajectory, action_limit: float | Sequence[float], *,
        control_dt: float = 1 / 48, substeps: int = 5, friction: float | Sequence[float] = 0.0, **kwargs,
    ) -> None:
        if trajectory.n_dof != system.n_dof:
            raise ValueError(
                f"trajectory has {trajectory.n_dof} coordinates but the system has {system.n_dof}."
            )
        if substeps < 1:
            raise ValueError(f"substeps: expected >= 1, got {substeps}.")
        limit = torch.as_tensor(action_limit, dtype=torch.float64)
        if (limit <= 0).any():
            raise ValueError(f"action_limit: expected positive limits, got {limit.tolist()}.")
        super().__init__(trajectory, -limit, limit, control_dt=control_dt, **kwargs)
        self.system = system
        self.substeps = int(substeps)
        self.friction = torch.as_tensor(friction, dtype=self.dtype).expand(self.n_dof).to(self._sim_device, copy=True)
        self._frictionless = bool((self.friction == 0).all())  # skips two ops in each of the 20 evaluations a step
        # A system whose forward dynamics takes numpy arrays (``numpy_max_batch``, 0 by default) is simulated in numpy
        # on the CPU: the same arithmetic at about a third of torch's per-op cost (benchmarks/perf.py, "plant step")
        systems = math.prod(self.batch_size)
        self._numpy = self._sim_device.type == "cpu" and systems <= getattr(system, "numpy_max_batch", 0)

    def _extra_observations(self):
        return {"qddot_true": self.n_dof}

    def _acceleration(self, q, qdot, u):
        if self._frictionless:
            return self.system.forward_dynamics(q, qdot, u)
        friction = self.friction.numpy() if isinstance(q, np.ndarray) else self.friction
        return self.system.forward_dynamics(q, qdot, u - friction * qdot)

    def _simulate(self, u):
        if not self._numpy:
            self._q, self._qdot, qddot_true = self._rk4(self._q, self._qdot, u, torch.add)
            return {"qddot_true": qddot_true}
        with np.errstate(all="ignore"):  # a diverging system overflows; advance() ends its episode
            q, v, qddot_true = self._rk4(self._q.numpy(), self._qdot.numpy(), u.detach().numpy(), _axpy)
        self._q, self._qdot = torch.from_numpy(q), torch.from_numpy(v)
        return {"qddot_true": torch.from_numpy(qddot_true)}

    def _rk4(self, q, v, u, add):
        """``substeps`` RK4 steps of ``control_dt / substeps`` under the held ``u``, on tensors (``add`` is
        ``torch.add``) or arrays; returns the new ``q``, ``qdot`` and the acceleration at the start."""
        # add(x, y, alpha=c) rather than x + c * y: a Python scalar times a float32 tensor costs an extra
        # conversion op, and this loop runs 20 dynamics evaluations per control step
        h = self.control_dt / self.substeps
        qddot_true = self._acceleration(q, v, u)
        for i in range(self.substeps):
            k1q, k1v = v, qddot_true if i == 0 else self._acceleration(q, v, u)
            k2q = add(v, k1v, alpha=h / 2)
            k2v = self._acceleration(add(q, k1q, alpha=h / 2), k2q, u)
            k3q = add(v, k2v, alpha=h / 2)
            k3v = self._acceleration(add(q, k2q, alpha=h / 2), k3q, u)
            k4q = add(v, k3v, alpha=h)
            k4v = self._acceleration(add(q, k3q, alpha=h), k4q, u)
            q = add(q, add(add(k1q, k4q), add(k2q, k3q), alpha=2.0), alpha=h / 6)
            v = add(v, add(add(k1v, k4v), add(k2v, k3v), alpha=2.0), alpha=h / 6)
        return q, v, qddot_true
