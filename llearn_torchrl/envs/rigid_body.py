"""Rigid-body systems given by their Lagrangian terms, simulated with fixed-step RK4 under a zero-order hold."""
from __future__ import annotations

from collections.abc import Sequence

import torch

from llearn_torchrl.envs.tracking import TrackingEnvBase
from llearn_torchrl.envs.trajectories import Trajectory
from llearn_torchrl.systems import LagrangianSystem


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

    def forward_dynamics(self, q, qdot, u) -> torch.Tensor:
        """``D^{-1} (u - C qdot - G)`` in closed form (the 2x2 inverse): the simulator's inner loop, 20 calls a step."""
        a1, a2, a3, g1, g2 = self._constants(q)
        (a, b), (da, db), (u1, u2) = q.unbind(-1), qdot.unbind(-1), u.unbind(-1)
        a2cb = a2 * torch.cos(b)
        d11, d12 = torch.add(a1, a2cb, alpha=2.0), a3 + a2cb
        h = a2 * torch.sin(b)  # minus the Coriolis factor
        gravity2 = g2 * torch.sin(a + b)
        rhs1 = u1 + h * db * torch.add(db, da, alpha=2.0) - g1 * torch.sin(a) - gravity2
        rhs2 = u2 - h * da * da - gravity2
        det = d11 * a3 - d12 * d12
        return torch.stack([a3 * rhs1 - d12 * rhs2, d11 * rhs2 - d12 * rhs1], -1) / det.unsqueeze(-1)

    def _constants(self, like: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """The closed form's constants as 0-dim tensors of ``like``'s dtype (scalar-times-tensor costs a conversion)."""
        key = (like.dtype, like.device)
        if key not in self._cache:
            m1, m2, l1, lc1, lc2, g = self.m1, self.m2, self.l1, self.lc1, self.lc2, self.g
            a3 = m2 * lc2**2 + self.j2
            values = (m1 * lc1**2 + self.j1 + m2 * l1**2 + a3, m2 * l1 * lc2, a3, (m1 * lc1 + m2 * l1) * g, m2 * lc2 * g)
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

    def _extra_observations(self):
        return {"qddot_true": self.n_dof}

    def _acceleration(self, q, qdot, u):
        if self._frictionless:
            return self.system.forward_dynamics(q, qdot, u)
        return self.system.forward_dynamics(q, qdot, u - self.friction * qdot)

    def _simulate(self, u):
        # torch.add(x, y, alpha=c) rather than x + c * y: a Python scalar times a float32 tensor costs an extra
        # conversion op, and this loop runs 20 dynamics evaluations per control step
        h = self.control_dt / self.substeps
        q, v = self._q, self._qdot
        qddot_true = self._acceleration(q, v, u)
        add = torch.add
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
        self._q, self._qdot = q, v
        return {"qddot_true": qddot_true}
