r"""Deep Lagrangian Network (DeLaN), Section III-B of the paper.

The learned Lagrangian is eq. (9),

.. math::

    \hat L(q, \dot q) = \tfrac12 \dot q^\top \hat D_\vartheta(q) \dot q - \hat P_\xi(q), \qquad
    \hat D_\vartheta = \hat R_\vartheta \hat R_\vartheta^\top + \epsilon I,

with :math:`\hat R_\vartheta` lower triangular with a positive diagonal, so :math:`\hat D` is symmetric positive
definite by construction. Two derivative paths give the same dynamics:

* the *hessian* path differentiates :math:`\hat L` itself with ``torch.func`` (eq. 10-11 for the inverse model,
  eqs. 13-15 of Proposition 1 for :math:`\hat D, \hat C, \hat G`);
* the *structured* path propagates the Jacobian of each network through its layers in forward mode and assembles
  :math:`\hat C` from Christoffel symbols of :math:`\partial \hat D / \partial q` — no nested autograd, a fraction of
  the cost. The tests check that both paths agree to float tolerance.
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn
from torch.func import grad, jacfwd, vmap

from llearn_torchrl.envs.rigid_body import LagrangianSystem

_ACTIVATIONS = {
    "softplus": (F.softplus, torch.sigmoid),
    "tanh": (torch.tanh, lambda z: 1 - torch.tanh(z) ** 2),
}


class DeLaN(LagrangianSystem):
    r"""A Lagrangian :math:`\hat L_{\vartheta,\xi}(q, \dot q)` learned by two smooth MLPs (eq. 9).

    Args:
        n_dof: number of generalised coordinates ``n``.
        hidden_sizes: widths of the hidden layers of both networks.
        activation: ``"softplus"`` or ``"tanh"`` (smooth: the dynamics need derivatives of the networks).
        angular: which coordinates are angles; those enter the networks as ``(sin q, cos q)``, which makes the
            learned model periodic in them. A bool applies to all coordinates.
        epsilon: the small constant :math:`\epsilon` (the paper's :math:`\tau`) added to the diagonal of :math:`\hat D`.
        diagonal_shift: constant added to the raw diagonal outputs before the softplus, which sets the scale of
            :math:`\hat D` at initialisation (``softplus(shift)**2 + epsilon``).
        diagonal_min: lower bound added to the diagonal of :math:`\hat R` after the softplus, so
            :math:`\hat D \succeq (\text{diagonal\_min}^2 + \epsilon) I` and :math:`\hat R = 0` (a saddle of
            :math:`\hat R \hat R^\top`) cannot be reached.

    Examples:
        >>> import torch
        >>> model = DeLaN(n_dof=2)
        >>> q, qdot = torch.randn(5, 2), torch.randn(5, 2)
        >>> D, C, G = model.terms(q, qdot)
        >>> D.shape, C.shape, G.shape
        (torch.Size([5, 2, 2]), torch.Size([5, 2, 2]), torch.Size([5, 2]))
        >>> bool((torch.linalg.eigvalsh(D) > 0).all())
        True
    """

    def __init__(
        self,
        n_dof: int,
        hidden_sizes: Sequence[int] = (64, 64),
        activation: str = "softplus",
        angular: bool | Sequence[bool] = True,
        epsilon: float = 1e-3,
        diagonal_shift: float = 0.0,
        diagonal_min: float = 0.0,
    ) -> None:
        super().__init__()
        if n_dof < 1:
            raise ValueError(f"DeLaN: expected n_dof >= 1, got {n_dof}.")
        if activation not in _ACTIVATIONS:
            raise ValueError(f"DeLaN: unknown activation {activation!r}, expected one of {sorted(_ACTIVATIONS)}.")
        if epsilon <= 0:
            raise ValueError(f"DeLaN: epsilon must be > 0 to keep the mass matrix positive definite, got {epsilon}.")
        if diagonal_min < 0:
            raise ValueError(f"DeLaN: diagonal_min must be >= 0, got {diagonal_min}.")
        self.diagonal_shift, self.diagonal_min = float(diagonal_shift), float(diagonal_min)
        angular = [bool(angular)] * n_dof if isinstance(angular, bool) else [bool(a) for a in angular]
        if len(angular) != n_dof:
            raise ValueError(f"DeLaN: expected {n_dof} entries in angular, got {len(angular)}.")
        self.n_dof, self.epsilon, self.activation = n_dof, float(epsilon), activation
        self.hidden_sizes = tuple(int(h) for h in hidden_sizes)
        self.register_buffer("angular", torch.tensor(angular))
        n_features = n_dof + int(sum(angular))
        n_tril = n_dof * (n_dof + 1) // 2
        self.mass_net = self._mlp(n_features, n_tril)
        self.potential_net = self._mlp(n_features, 1)
        # Scatter matrix from the packed lower triangle to the flattened n x n factor, diagonal entries first.
        rows, cols = torch.tril_indices(n_dof, n_dof)
        order = torch.cat([torch.nonzero(rows == cols).flatten(), torch.nonzero(rows != cols).flatten()])
        scatter = torch.zeros(n_tril, n_dof * n_dof)
        scatter[torch.arange(n_tril), (rows * n_dof + cols)[order]] = 1.0
        self.register_buffer("_scatter", scatter)

    def _mlp(self, n_in: int, n_out: int) -> nn.ModuleList:
        sizes = (n_in, *self.hidden_sizes, n_out)
        return nn.ModuleList(nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:]))

    # ------------------------------------------------------------- networks
    def _features(self, q: torch.Tensor, with_jacobian: bool):
        ang = self.angular
        x = torch.cat([torch.sin(q[..., ang]), torch.cos(q[..., ang]), q[..., ~ang]], -1)
        if not with_jacobian:
            return x, None
        # d(sin q_i)/dq_i = cos q_i, d(cos q_i)/dq_i = -sin q_i, d q_j/dq_j = 1, arranged as x's rows.
        eye = torch.eye(self.n_dof, dtype=q.dtype, device=q.device)
        jac = torch.cat([
            eye[ang] * torch.cos(q[..., ang]).unsqueeze(-1),
            -eye[ang] * torch.sin(q[..., ang]).unsqueeze(-1),
            eye[~ang].expand(*q.shape[:-1], -1, -1),
        ], -2)
        return x, jac

    def _run(self, layers: nn.ModuleList, x: torch.Tensor, jac: torch.Tensor | None):
        """Forward an MLP; with ``jac = dx/dq`` also return ``d out / dq`` (forward-mode, layer by layer)."""
        act, dact = _ACTIVATIONS[self.activation]
        for layer in layers[:-1]:
            z = layer(x)
            x = act(z)
            if jac is not None:
                jac = dact(z).unsqueeze(-1) * (layer.weight @ jac)
        out = layers[-1](x)
        return out, (None if jac is None else layers[-1].weight @ jac)

    def _factor(self, q: torch.Tensor, with_jacobian: bool):
        """Lower-triangular ``R(q)`` (and ``dR/dq`` of shape ``[*B, n, n, n]``, derivative index last)."""
        n = self.n_dof
        x, jx = self._features(q, with_jacobian)
        raw, jraw = self._run(self.mass_net, x, jx)
        diag = raw[..., :n] + self.diagonal_shift
        packed = torch.cat([F.softplus(diag) + self.diagonal_min, raw[..., n:]], -1)
        R = (packed @ self._scatter).unflatten(-1, (n, n))
        if not with_jacobian:
            return R, None
        jpacked = torch.cat([torch.sigmoid(diag).unsqueeze(-1) * jraw[..., :n, :], jraw[..., n:, :]], -2)
        dR = (jpacked.transpose(-1, -2) @ self._scatter).unflatten(-1, (n, n)).movedim(-3, -1)
        return R, dR

    # --------------------------------------------------------- public terms
    def mass_matrix(self, q: torch.Tensor) -> torch.Tensor:
        r""":math:`\hat D(q) = \hat R \hat R^\top + \epsilon I` (eq. 13), ``[*B, n, n]``."""
        R, _ = self._factor(q, with_jacobian=False)
        return R @ R.transpose(-1, -2) + self.epsilon * torch.eye(self.n_dof, dtype=q.dtype, device=q.device)

    def potential(self, q: torch.Tensor) -> torch.Tensor:
        r"""Potential energy :math:`\hat P_\xi(q)`, ``[*B]``."""
        return self._run(self.potential_net, self._features(q, False)[0], None)[0].squeeze(-1)

    def lagrangian(self, q: torch.Tensor, qdot: torch.Tensor) -> torch.Tensor:
        r""":math:`\hat L = \tfrac12 \dot q^\top \hat D(q) \dot q - \hat P(q)` (eq. 9), ``[*B]``."""
        D = self.mass_matrix(q)
        return 0.5 * (qdot.unsqueeze(-2) @ D @ qdot.unsqueeze(-1)).squeeze(-1).squeeze(-1) - self.potential(q)

    def terms(self, q: torch.Tensor, qdot: torch.Tensor):
        r"""Structured path: ``(D, C, G)`` of eq. (4) from the networks' forward-mode Jacobians.

        :math:`C_{ij} = \sum_k \tfrac12 (\partial_{q_k} D_{ij} + \partial_{q_j} D_{ik} - \partial_{q_i} D_{jk})
        \dot q_k`, which is eq. (14) since :math:`\partial^3 \hat L / \partial q_k \partial \dot q_i \partial \dot q_j
        = \partial_{q_k} \hat D_{ij}`; :math:`G = \partial \hat P / \partial q` (eq. 15).
        """
        R, dR = self._factor(q, with_jacobian=True)
        D = R @ R.transpose(-1, -2) + self.epsilon * torch.eye(self.n_dof, dtype=q.dtype, device=q.device)
        RdRt = torch.einsum("...ijk,...lj->...ilk", dR, R)
        dD = RdRt + RdRt.transpose(-2, -3)  # dD[..., i, j, k] = d D_ij / d q_k
        dD_qdot = dD @ qdot.unsqueeze(-1).unsqueeze(-3)  # [..., i, j, 1]: sum_k dD_ijk qdot_k
        C = 0.5 * (dD_qdot.squeeze(-1) + (dD.transpose(-1, -2) @ qdot.unsqueeze(-1).unsqueeze(-3)).squeeze(-1)
                   - torch.einsum("...jki,...k->...ij", dD, qdot))
        _, jP = self._run(self.potential_net, *self._features(q, True))
        return D, C, jP.squeeze(-2)

    def inverse_dynamics(self, q, qdot, qddot, method: str = "structured") -> torch.Tensor:
        r"""The generalised force :math:`\hat u` that produces ``qddot`` at ``(q, qdot)`` (eq. 11).

        ``method="structured"`` computes :math:`\hat D \ddot q + \hat C \dot q + \hat G`;
        ``method="hessian"`` evaluates eq. (11) literally with ``torch.func`` Hessians of :math:`\hat L`:
        :math:`\partial^2_{\dot q} \hat L \, \ddot q + \partial_q \partial_{\dot q} \hat L \, \dot q
        - \partial_q \hat L`.
        """
        if method == "structured":
            return super().inverse_dynamics(q, qdot, qddot)
        if method != "hessian":
            raise ValueError(f"inverse_dynamics: unknown method {method!r}, expected 'structured' or 'hessian'.")
        batch = q.shape[:-1]
        flat = lambda x: x.reshape(-1, self.n_dof)  # noqa: E731
        u = vmap(self._inverse_dynamics_single)(flat(q), flat(qdot), flat(qddot))
        return u.reshape(*batch, self.n_dof)

    def _lagrangian_single(self, q, qdot):
        return self.lagrangian(q.unsqueeze(0), qdot.unsqueeze(0)).squeeze(0)

    def _inverse_dynamics_single(self, q, qdot, qddot):
        dL_dqdot = grad(self._lagrangian_single, argnums=1)
        hess_qdot, cross = jacfwd(dL_dqdot, argnums=(1, 0))(q, qdot)  # d2L/dqdot2, d2L/(dqdot dq)
        dL_dq = grad(self._lagrangian_single, argnums=0)(q, qdot)
        return hess_qdot @ qddot + cross @ qdot - dL_dq

    def terms_from_lagrangian(self, q: torch.Tensor, qdot: torch.Tensor):
        r"""Proposition 1 literally: ``(D, C, G)`` from ``torch.func`` derivatives of :math:`\hat L` (eqs. 13-15).

        The reference for the structured :meth:`terms`; slower, and used by the tests to prove they agree.
        """
        batch = q.shape[:-1]
        D, C, G = vmap(self._terms_single)(q.reshape(-1, self.n_dof), qdot.reshape(-1, self.n_dof))
        n = self.n_dof
        return D.reshape(*batch, n, n), C.reshape(*batch, n, n), G.reshape(*batch, n)

    def _terms_single(self, q, qdot):
        L = self._lagrangian_single
        hess = jacfwd(grad(L, argnums=1), argnums=1)  # D_ij = d2L / dqdot_i dqdot_j (eq. 13)
        D = hess(q, qdot)
        T = jacfwd(hess, argnums=0)(q, qdot)  # T[i, j, k] = d3L / dqdot_i dqdot_j dq_k
        # eq. (14): C_ij = sum_k 1/2 (T_ijk + T_ikj - T_jki) qdot_k, with T symmetric in its first two indices.
        C = 0.5 * (T @ qdot + T.transpose(1, 2) @ qdot - torch.einsum("jki,k->ij", T, qdot))

        def reduced(q_, qdot_):  # L - 1/2 sum_i qdot_i dL/dqdot_i (eq. 15)
            return L(q_, qdot_) - 0.5 * qdot_ @ grad(L, argnums=1)(q_, qdot_)

        G = -grad(reduced, argnums=0)(q, qdot)
        return D, C, G
