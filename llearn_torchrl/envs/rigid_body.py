"""Rigid-body systems given by their Lagrangian terms, simulated with fixed-step RK4 under a zero-order hold."""
from __future__ import annotations

from collections.abc import Sequence

import torch

from llearn_torchrl.envs.tracking import TrackingEnvBase
from llearn_torchrl.envs.trajectories import Trajectory


class LagrangianSystem(torch.nn.Module):
    r"""A mechanical system ``D(q) qddot + C(q, qdot) qdot + G(q) = u`` (eq. 4), batched over leading dims.

    Subclasses implement :meth:`terms`. The same interface is implemented by the learned
    :class:`~llearn_torchrl.models.DeLaN`, so the controller runs on either (the true model gives the oracle).

    Examples:
        >>> import torch
        >>> class PointMass(LagrangianSystem):
        ...     n_dof = 1
        ...     def terms(self, q, qdot):
        ...         D = torch.full((*q.shape[:-1], 1, 1), 2.0)
        ...         return D, torch.zeros_like(D), torch.zeros_like(q)
        >>> PointMass().forward_dynamics(torch.zeros(1, 1), torch.zeros(1, 1), torch.ones(1, 1))
        tensor([[0.5000]])
    """

    n_dof: int

    def terms(self, q: torch.Tensor, qdot: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Return ``(mass_matrix [*B, n, n], coriolis [*B, n, n], gravity [*B, n])``."""
        raise NotImplementedError

    def mass_matrix(self, q: torch.Tensor) -> torch.Tensor:
        return self.terms(q, torch.zeros_like(q))[0]

    def gravity(self, q: torch.Tensor) -> torch.Tensor:
        return self.terms(q, torch.zeros_like(q))[2]

    def coriolis(self, q: torch.Tensor, qdot: torch.Tensor) -> torch.Tensor:
        return self.terms(q, qdot)[1]

    def inverse_dynamics(self, q, qdot, qddot) -> torch.Tensor:
        """``u = D qddot + C qdot + G`` (eq. 4)."""
        D, C, G = self.terms(q, qdot)
        return (D @ qddot.unsqueeze(-1) + C @ qdot.unsqueeze(-1)).squeeze(-1) + G

    def forward_dynamics(self, q, qdot, u) -> torch.Tensor:
        """``qddot = D^{-1} (u - C qdot - G)``."""
        D, C, G = self.terms(q, qdot)
        rhs = u - (C @ qdot.unsqueeze(-1)).squeeze(-1) - G
        return torch.linalg.solve(D, rhs)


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
        self.friction = torch.as_tensor(friction, dtype=self.dtype).expand(self.n_dof).clone()

    def _extra_observations(self):
        return {"qddot_true": self.n_dof}

    def _acceleration(self, q, qdot, u):
        return self.system.forward_dynamics(q, qdot, u - self.friction * qdot)

    def _simulate(self, u):
        h = self.control_dt / self.substeps
        q, v = self._q, self._qdot
        qddot_true = self._acceleration(q, v, u)
        for i in range(self.substeps):
            k1q, k1v = v, qddot_true if i == 0 else self._acceleration(q, v, u)
            k2q, k2v = v + h / 2 * k1v, self._acceleration(q + h / 2 * k1q, v + h / 2 * k1v, u)
            k3q, k3v = v + h / 2 * k2v, self._acceleration(q + h / 2 * k2q, v + h / 2 * k2v, u)
            k4q, k4v = v + h * k3v, self._acceleration(q + h * k3q, v + h * k3v, u)
            q = q + h / 6 * (k1q + 2 * k2q + 2 * k3q + k4q)
            v = v + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        self._q, self._qdot = q, v
        return {"qddot_true": qddot_true}
