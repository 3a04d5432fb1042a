"""The system protocol every layer shares: a mechanical plant or model in generalised coordinates (eq. 4).

Plants (``envs/``), learned models (``models/``), the controller (``modules/``) and the baselines all speak this one
interface, so it lives outside any of them.
"""
from __future__ import annotations

import torch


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
    #: the most systems :class:`~llearn_torchrl.envs.RigidBodyTrackingEnv` simulates in numpy on the CPU; nonzero
    #: only where :meth:`forward_dynamics` also takes numpy arrays (``TwoLinkArm``, ``PlanarArm``)
    numpy_max_batch: float = 0

    def terms(self, q: torch.Tensor, qdot: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Return ``(mass_matrix [*B, n, n], coriolis [*B, n, n], gravity [*B, n])``."""
        raise NotImplementedError

    def mass_matrix(self, q: torch.Tensor) -> torch.Tensor:
        return self.terms(q, torch.zeros_like(q))[0]

    def gravity(self, q: torch.Tensor) -> torch.Tensor:
        return self.terms(q, torch.zeros_like(q))[2]

    def coriolis(self, q: torch.Tensor, qdot: torch.Tensor) -> torch.Tensor:
        return self.terms(q, qdot)[1]

    def tracking_force(self, q, qdot, qdot_r, qddot_r) -> torch.Tensor:
        r"""The model part of the control law eq. (19): :math:`D(q) \ddot q_r + C(q, \dot q) \dot q_r + G(q)`.

        The controller calls only this, so any model that provides it can drive the law: a black-box inverse model
        returns :math:`f(q, \dot q, \ddot q_r)` (:class:`~llearn_torchrl.models.InverseDynamicsMLP`), the model-free
        ablation zero (:class:`~llearn_torchrl.models.ModelFree`).
        """
        D, C, G = self.terms(q, qdot)
        return (D @ qddot_r.unsqueeze(-1) + C @ qdot_r.unsqueeze(-1)).squeeze(-1) + G

    def inverse_dynamics(self, q, qdot, qddot) -> torch.Tensor:
        """``u = D qddot + C qdot + G`` (eq. 4)."""
        D, C, G = self.terms(q, qdot)
        return (D @ qddot.unsqueeze(-1) + C @ qdot.unsqueeze(-1)).squeeze(-1) + G

    def forward_dynamics(self, q, qdot, u) -> torch.Tensor:
        """``qddot = D^{-1} (u - C qdot - G)``."""
        D, C, G = self.terms(q, qdot)
        rhs = u - (C @ qdot.unsqueeze(-1)).squeeze(-1) - G
        return torch.linalg.solve(D, rhs)


__all__ = ["LagrangianSystem"]
