r"""Rigid-body models with known kinematics, linear in their inertial parameters: the "structure known" peers.

Inverse dynamics of a rigid-body chain is linear in its inertial parameters :math:`\theta`,

.. math::

    D(q)\,\ddot q_r + C(q, \dot q)\,\dot q_r + G(q) = Y(q, \dot q, \dot q_r, \ddot q_r)\,\theta ,

with :math:`C` the Christoffel-symbol Coriolis matrix, so one regressor :math:`Y` serves least-squares
identification (:math:`\dot q_r = \dot q`, :math:`\ddot q_r = \ddot q`: the inverse dynamics of eq. 4) and Slotine-Li
adaptive control (the reference velocity and acceleration of eq. 16). Each family below is batched and torch-native
(the control loop evaluates it at every step for a batch of systems) and evaluates the same linear maps with a
single parameter vector, a batch of them (one per system) or the unit vectors (which gives :math:`Y` itself):

* :class:`PlanarArmRegressor`: planar n-link arms in a vertical plane (:class:`~llearn_torchrl.envs.PlanarArm`,
  :class:`~llearn_torchrl.envs.TwoLinkArm`), four parameters per link;
* :class:`AttitudeRegressor`: a rigid body's attitude in ZYX Euler angles (the Crazyflie), the six entries of the
  body inertia :math:`J`.

Physical consistency. :meth:`physical` maps unconstrained coordinates onto parameters that a real body has
(positive masses, positive-definite inertias, for the attitude the triangle inequalities too), and :meth:`project`
maps any parameter vector onto that set; :func:`fit_inertial_parameters` fits :math:`\theta` by least squares in
those coordinates. :class:`RigidBodyModel` is the :class:`~llearn_torchrl.systems.LagrangianSystem` of a parameter
vector, ready for :class:`~llearn_torchrl.modules.LyapunovController` and :func:`~llearn_torchrl.modules.lyapunov_gains`.
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from llearn_torchrl.systems import LagrangianSystem


class PlanarArmRegressor(nn.Module):
    r"""The regressor of a planar n-link arm in a vertical plane (the conventions of :class:`~llearn_torchrl.envs.PlanarArm`).

    Link :math:`i`'s parameters are :math:`\pi_i = (m_i,\; m_i c_{x,i},\; m_i c_{y,i},\; I_i)`: its mass, its first
    moment about joint :math:`i` along the link (towards joint :math:`i+1`) and across it (counter-clockwise), and its
    inertia about the joint axis. A tip payload is part of the last link. With the absolute angles :math:`\vartheta = S q`
    the mass matrix is :math:`\bar D_{jk} = \alpha_{jk} \cos(\vartheta_j - \vartheta_k) + \gamma_{jk}
    \sin(\vartheta_j - \vartheta_k)`, :math:`\alpha` symmetric and :math:`\gamma` antisymmetric, both linear in
    :math:`\pi`:

    .. math::

        \alpha_{jk} \mathrel{+}= m_i l_j l_k \;(j, k < i), \quad \alpha_{ij} = \alpha_{ji} \mathrel{+}= m_i c_{x,i} l_j
        \;(j < i), \quad \alpha_{ii} \mathrel{+}= I_i, \quad \gamma_{ji} = -\gamma_{ij} \mathrel{+}= m_i c_{y,i} l_j
        \;(j < i),

    and the potential is :math:`P = g \sum_i (-m_i \sum_{j<i} l_j \cos\vartheta_j - m_i c_{x,i} \cos\vartheta_i +
    m_i c_{y,i} \sin\vartheta_i)`. The Christoffel symbols of such a :math:`\bar D` give :math:`\bar C_{jk} =
    (\alpha_{jk} \sin(\vartheta_j - \vartheta_k) - \gamma_{jk} \cos(\vartheta_j - \vartheta_k)) \dot\vartheta_k`,
    and :math:`u = S^\top (\bar D S \ddot q_r + \bar C S \dot q_r + \nabla P)` (the module docstring of
    :mod:`llearn_torchrl.envs.planar`). Link 1's mass and the first moments an outboard mass shares with the link
    before it do not enter the dynamics apart: :math:`Y` has fewer independent columns than parameters (the base
    parameters), which leaves the fit's predictions and the model's :math:`D, C, G` unaffected.

    Args:
        lengths: the link lengths in m (the kinematics; the last one never enters the dynamics).
        gravity_constant: :math:`g` in m/s^2, along the ``q = 0`` direction.

    Examples:
        >>> import torch
        >>> from llearn_torchrl.envs import TwoLinkArm
        >>> Y = PlanarArmRegressor([1.0, 1.0])
        >>> # the paper's arm: uniform links of 1 kg, 1 m, inertia 0.083 about the centre of mass
        >>> theta = torch.tensor([1.0, 0.5, 0.0, 0.083 + 0.25, 1.0, 0.5, 0.0, 0.083 + 0.25])
        >>> q, qdot, qddot = torch.randn(3, 5, 2)
        >>> torch.allclose(Y(q, qdot, qdot, qddot) @ theta, TwoLinkArm().inverse_dynamics(q, qdot, qddot), atol=1e-4)
        True
    """

    def __init__(self, lengths: Sequence[float], gravity_constant: float = 9.81) -> None:
        super().__init__()
        lengths = torch.as_tensor(lengths, dtype=torch.float64).flatten()
        n = lengths.numel()
        if n < 1 or not torch.isfinite(lengths).all() or (lengths <= 0).any():
            raise ValueError(f"PlanarArmRegressor: expected one positive length per link, got {lengths.tolist()}.")
        self.n_dof, self.n_parameters, self.g = n, 4 * n, float(gravity_constant)
        alpha, gamma = torch.zeros(4 * n, n, n, dtype=torch.float64), torch.zeros(4 * n, n, n, dtype=torch.float64)
        g_sin, g_cos = torch.zeros(4 * n, n, dtype=torch.float64), torch.zeros(4 * n, n, dtype=torch.float64)
        for i in range(n):  # the basis maps, built once (n is the number of links, not of samples)
            m, mx, my, inertia = 4 * i, 4 * i + 1, 4 * i + 2, 4 * i + 3
            inner = lengths[:i]
            alpha[m, :i, :i] = inner.unsqueeze(-1) * inner
            g_sin[m, :i] = inner  # dP/d(theta_j) of -m_i l_j cos(theta_j): m_i l_j sin(theta_j)
            alpha[mx, i, :i] = alpha[mx, :i, i] = inner
            g_sin[mx, i] = 1.0
            gamma[my, :i, i], gamma[my, i, :i] = inner, -inner
            g_cos[my, i] = 1.0
            alpha[inertia, i, i] = 1.0
        for name, value in (("alpha", alpha), ("gamma", gamma), ("g_sin", g_sin), ("g_cos", g_cos)):
            self.register_buffer(name, value)

    def _absolute(self, q, *rates):
        """``cos, sin`` of the absolute angles' differences ``[*B, n, n]``, their sines and cosines, and the rates in
        absolute angles (the cumulative sums)."""
        theta = q.cumsum(-1)
        c, s = torch.cos(theta), torch.sin(theta)
        cos_d = c.unsqueeze(-1) * c.unsqueeze(-2) + s.unsqueeze(-1) * s.unsqueeze(-2)  # cos(theta_j - theta_k)
        sin_d = s.unsqueeze(-1) * c.unsqueeze(-2) - c.unsqueeze(-1) * s.unsqueeze(-2)  # sin(theta_j - theta_k)
        return cos_d, sin_d, s, c, [r.cumsum(-1) for r in rates]

    def forward(self, q, qdot, qdot_r, qddot_r) -> torch.Tensor:
        r""":math:`Y(q, \dot q, \dot q_r, \ddot q_r)` ``[*B, n, 4n]``."""
        alpha, gamma, g_sin, g_cos = (b.to(q.dtype) for b in (self.alpha, self.gamma, self.g_sin, self.g_cos))
        cos_d, sin_d, s, c, (w, wr, ar) = self._absolute(q, qdot, qdot_r, qddot_r)
        velocity = w * wr  # C_jk's factor theta-dot_k times theta-dot_r,k
        # alpha_jk (cos_jk a_r,k + sin_jk w_k w_r,k) + gamma_jk (sin_jk a_r,k - cos_jk w_k w_r,k), summed over k
        by_alpha = cos_d * ar.unsqueeze(-2) + sin_d * velocity.unsqueeze(-2)
        by_gamma = sin_d * ar.unsqueeze(-2) - cos_d * velocity.unsqueeze(-2)
        y_abs = (torch.einsum("pjk,...jk->...jp", alpha, by_alpha) + torch.einsum("pjk,...jk->...jp", gamma, by_gamma)
                 + self.g * (s.unsqueeze(-1) * g_sin.mT + c.unsqueeze(-1) * g_cos.mT))
        return y_abs.flip(-2).cumsum(-2).flip(-2)  # u = S^T u-bar: u_j = sum_{i >= j} u-bar_i

    def tracking_force(self, q, qdot, qdot_r, qddot_r, theta) -> torch.Tensor:
        r""":math:`Y \theta` without forming :math:`Y`: ``theta`` is ``[P]`` or one vector per system ``[*B, P]``."""
        D, C, G = self.terms(q, qdot, theta)
        return (D @ qddot_r.unsqueeze(-1) + C @ qdot_r.unsqueeze(-1)).squeeze(-1) + G

    def terms(self, q, qdot, theta) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(D, C, G)`` of eq. (4) for the parameters ``theta`` (``[P]`` or ``[*B, P]``)."""
        theta = theta.to(q.dtype)
        alpha = torch.einsum("...p,pjk->...jk", theta, self.alpha.to(q.dtype))
        gamma = torch.einsum("...p,pjk->...jk", theta, self.gamma.to(q.dtype))
        cos_d, sin_d, s, c, (w,) = self._absolute(q, qdot)
        D_abs = alpha * cos_d + gamma * sin_d
        C_abs = (alpha * sin_d - gamma * cos_d) * w.unsqueeze(-2)
        G_abs = self.g * (s * (theta @ self.g_sin.to(q.dtype)) + c * (theta @ self.g_cos.to(q.dtype)))
        S = torch.tril(torch.ones(self.n_dof, self.n_dof, dtype=q.dtype, device=q.device))
        return S.mT @ D_abs @ S, S.mT @ C_abs @ S, G_abs @ S

    # ------------------------------------------------------------ physical consistency
    def physical(self, z: torch.Tensor) -> torch.Tensor:
        r"""Parameters from unconstrained ``z = (log m, c_x, c_y, log I_c)`` per link: :math:`m > 0` and the inertia
        about the centre of mass :math:`I_c > 0` (so :math:`I = I_c + m (c_x^2 + c_y^2)`)."""
        log_m, cx, cy, log_ic = z.unflatten(-1, (self.n_dof, 4)).unbind(-1)
        m = log_m.exp()
        return torch.stack([m, m * cx, m * cy, log_ic.exp() + m * (cx * cx + cy * cy)], -1).flatten(-2)

    def unconstrained(self, theta: torch.Tensor, floor: float) -> torch.Tensor:
        """A ``z`` of :meth:`physical` near ``theta``: each mass raised, if need be, until the first moment fits inside
        the inertia about the joint (link 1's mass, which the dynamics do not see, is set so), then masses and
        centre-of-mass inertias floored at ``floor``."""
        m, mx, my, inertia = theta.unflatten(-1, (self.n_dof, 4)).unbind(-1)
        m = torch.maximum(m, (mx * mx + my * my) / (inertia - floor).clamp_min(floor)).clamp_min(floor)
        cx, cy = mx / m, my / m
        ic = (inertia - m * (cx * cx + cy * cy)).clamp_min(floor)
        return torch.stack([m.log(), cx, cy, ic.log()], -1).flatten(-2)

    def project(self, theta: torch.Tensor, floor: float) -> torch.Tensor:
        r"""``theta`` made physical, per link the nearest point of the convex cone :math:`m\,(I - f) \ge m^2
        \lVert c \rVert^2` (:math:`I_c \ge f`, ``f = floor``), then :math:`m \ge f`.

        With :math:`\tau = (m + I - f)/2`, :math:`w = (m - I + f)/2` and the first moments :math:`v = m c` the cone
        is :math:`\lVert (w, v) \rVert \le \tau`, a second-order cone with a closed-form projection; it moves mass,
        inertia and first moments together, where clamping one of them alone (an unidentified link-1 mass at the
        floor) would blow the inertia up. Batched, for an adaptive law's every step.
        """
        m, mx, my, inertia = theta.unflatten(-1, (self.n_dof, 4)).unbind(-1)
        tau, y = (m + inertia - floor) / 2, torch.stack([(m - inertia + floor) / 2, mx, my], -1)
        norm = y.norm(dim=-1)
        scale = ((tau + norm) / 2).clamp_min(0)
        outside = norm > tau
        tau = torch.where(outside, scale, tau)
        y = torch.where(outside.unsqueeze(-1), scale.unsqueeze(-1) * y / norm.clamp_min(1e-30).unsqueeze(-1), y)
        w, mx, my = y.unbind(-1)
        m = (tau + w).clamp_min(floor)
        return torch.stack([m, mx, my, tau - w + floor], -1).flatten(-2)


def _euler_kinematics(q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    r""":math:`W(q)` of :math:`\omega_b = W \dot q` (ZYX Euler angles, :mod:`llearn_torchrl.envs.crazyflie`) and its
    derivatives ``dW [*B, k, 3, 3]`` along roll, pitch and yaw (on which it does not depend)."""
    sp, cp = torch.sin(q[..., 0]), torch.cos(q[..., 0])
    st, ct = torch.sin(q[..., 1]), torch.cos(q[..., 1])
    one, z = torch.ones_like(sp), torch.zeros_like(sp)
    rows = lambda *r: torch.stack([torch.stack(x, -1) for x in r], -2)  # noqa: E731
    W = rows((one, z, -st), (z, cp, sp * ct), (z, -sp, cp * ct))
    dW_roll = rows((z, z, z), (z, -sp, cp * ct), (z, -cp, -sp * ct))
    dW_pitch = rows((z, z, -ct), (z, z, -sp * st), (z, z, -cp * st))
    return W, torch.stack([dW_roll, dW_pitch, torch.zeros_like(W)], -3)


# theta = (Jxx, Jyy, Jzz, Jxy, Jxz, Jyz): the entries of the symmetric body inertia
_INERTIA_ENTRIES = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))


class AttitudeRegressor(nn.Module):
    r"""The regressor of a rigid body's attitude in ZYX Euler angles: :math:`\theta` = the body inertia :math:`J`'s
    six entries ``(Jxx, Jyy, Jzz, Jxy, Jxz, Jyz)`` about the centre of mass, in the body frame.

    :math:`D = W^\top J W` (no potential), :math:`C` from its Christoffel symbols, so
    :math:`D \ddot q + C \dot q = W^\top (J \dot\omega_b + \omega_b \times J \omega_b)`: Euler's equations through
    :math:`u = W^\top \tau_b` (:class:`~llearn_torchrl.envs.CrazyflieAttitude`, which is this with a diagonal
    :math:`J`). All three are linear in :math:`J`, and :math:`Y` is the tracking force of the unit inertias.

    Examples:
        >>> import torch
        >>> from llearn_torchrl.envs import CrazyflieAttitude
        >>> Y = AttitudeRegressor()
        >>> theta = torch.tensor([1.4e-5, 1.4e-5, 2.2e-5, 0.0, 0.0, 0.0])
        >>> q, qdot, qdot_r, qddot_r = 0.5 * torch.randn(4, 5, 3)
        >>> force = CrazyflieAttitude().tracking_force(q, qdot, qdot_r, qddot_r)
        >>> torch.allclose(Y(q, qdot, qdot_r, qddot_r) @ theta, force, atol=1e-9)
        True
    """

    n_dof, n_parameters = 3, 6

    def __init__(self) -> None:
        super().__init__()
        basis = torch.zeros(6, 3, 3, dtype=torch.float64)
        for p, (i, j) in enumerate(_INERTIA_ENTRIES):
            basis[p, i, j] = basis[p, j, i] = 1.0
        self.register_buffer("basis", basis)

    def inertia(self, theta: torch.Tensor) -> torch.Tensor:
        """The body inertia ``J [*B, 3, 3]`` of ``theta [*B, 6]``."""
        return torch.einsum("...p,pij->...ij", theta, self.basis.to(theta.dtype))

    def terms(self, q, qdot, theta) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(D, C, G = 0)`` of eq. (4) for the inertia ``theta`` (``[6]`` or ``[*B, 6]``)."""
        J = self.inertia(theta.to(q.dtype))
        W, dW = _euler_kinematics(q)
        JW = J @ W
        D = W.mT @ JW
        A = dW.mT @ JW.unsqueeze(-3)
        E = A + A.mT  # [*B, k, i, j] = dD_ij / dq_k
        C = 0.5 * (torch.einsum("...kij,...k->...ij", E, qdot) + torch.einsum("...jik,...k->...ij", E, qdot)
                   - torch.einsum("...ijk,...k->...ij", E, qdot))
        return D, C, torch.zeros_like(q)

    def tracking_force(self, q, qdot, qdot_r, qddot_r, theta) -> torch.Tensor:
        r""":math:`Y \theta` without forming :math:`Y`."""
        D, C, _ = self.terms(q, qdot, theta)
        return (D @ qddot_r.unsqueeze(-1) + C @ qdot_r.unsqueeze(-1)).squeeze(-1)

    def forward(self, q, qdot, qdot_r, qddot_r) -> torch.Tensor:
        r""":math:`Y(q, \dot q, \dot q_r, \ddot q_r)` ``[*B, 3, 6]``: the tracking force of each unit inertia."""
        unit = torch.eye(6, dtype=q.dtype, device=q.device).reshape(6, *([1] * (q.dim() - 1)), 6)
        expand = lambda x: x.unsqueeze(0)  # noqa: E731
        return self.tracking_force(*map(expand, (q, qdot, qdot_r, qddot_r)), unit).movedim(0, -1)

    # ------------------------------------------------------------ physical consistency
    def physical(self, z: torch.Tensor) -> torch.Tensor:
        r"""Parameters from unconstrained ``z`` (the log-Cholesky factor :math:`L` of the second moment of mass
        :math:`\Sigma = L L^\top`): :math:`J = \mathrm{tr}(\Sigma) I - \Sigma`, positive definite and satisfying the
        triangle inequalities, i.e. the inertia of some mass distribution (the pseudo-inertia condition)."""
        (d0, d1, d2), (l10, l20, l21) = z[..., :3].exp().unbind(-1), z[..., 3:].unbind(-1)
        zero = torch.zeros_like(d0)
        L = torch.stack([torch.stack(r, -1) for r in ((d0, zero, zero), (l10, d1, zero), (l20, l21, d2))], -2)
        sigma = L @ L.mT
        J = torch.diagonal(sigma, dim1=-2, dim2=-1).sum(-1)[..., None, None] * torch.eye(3, dtype=z.dtype) - sigma
        return torch.stack([J[..., i, j] for i, j in _INERTIA_ENTRIES], -1)

    def unconstrained(self, theta: torch.Tensor, floor: float) -> torch.Tensor:
        r"""The ``z`` of :meth:`physical` nearest ``theta``: :math:`\Sigma = \mathrm{tr}(J)/2\, I - J` with its
        eigenvalues floored at ``floor``."""
        J = self.inertia(theta)
        sigma = torch.diagonal(J, dim1=-2, dim2=-1).sum(-1)[..., None, None] / 2 * torch.eye(3, dtype=J.dtype) - J
        eig, vec = torch.linalg.eigh(sigma)
        L = torch.linalg.cholesky(vec @ torch.diag_embed(eig.clamp_min(floor)) @ vec.mT)
        d = torch.diagonal(L, dim1=-2, dim2=-1)
        return torch.cat([d.log(), L[..., 1, 0:1], L[..., 2, 0:1], L[..., 2, 1:2]], -1)

    def project(self, theta: torch.Tensor, floor: float) -> torch.Tensor:
        r"""``theta`` made physical: :math:`\Sigma = \mathrm{tr}(J)/2\, I - J` with its eigenvalues floored at
        ``floor``, then :math:`J = \mathrm{tr}(\Sigma) I - \Sigma` (no factorisation: batched, every step)."""
        J = self.inertia(theta)
        eye = torch.eye(3, dtype=J.dtype, device=J.device)
        eig, vec = torch.linalg.eigh(torch.diagonal(J, dim1=-2, dim2=-1).sum(-1)[..., None, None] / 2 * eye - J)
        sigma = vec @ torch.diag_embed(eig.clamp_min(floor)) @ vec.mT
        J = torch.diagonal(sigma, dim1=-2, dim2=-1).sum(-1)[..., None, None] * eye - sigma
        return torch.stack([J[..., i, j] for i, j in _INERTIA_ENTRIES], -1)


class RigidBodyModel(LagrangianSystem):
    r"""The :class:`~llearn_torchrl.systems.LagrangianSystem` of a regressor family at the parameters ``theta``.

    Its ``terms`` and ``tracking_force`` are the family's, so it drives
    :class:`~llearn_torchrl.modules.LyapunovController` and sizes :func:`~llearn_torchrl.modules.lyapunov_gains` like
    any model (``algo=sysid`` builds one from :func:`fit_inertial_parameters`).

    Examples:
        >>> import torch
        >>> model = RigidBodyModel(AttitudeRegressor(), torch.tensor([1.4e-5, 1.4e-5, 2.2e-5, 0.0, 0.0, 0.0]))
        >>> torch.diagonal(model.mass_matrix(torch.zeros(1, 3)), dim1=-2, dim2=-1) * 1e5
        tensor([[1.4000, 1.4000, 2.2000]])
    """

    def __init__(self, regressor: PlanarArmRegressor | AttitudeRegressor, theta: torch.Tensor) -> None:
        super().__init__()
        theta = torch.as_tensor(theta)
        if theta.shape != (regressor.n_parameters,):
            raise ValueError(f"RigidBodyModel: expected {regressor.n_parameters} parameters, got shape {tuple(theta.shape)}.")
        self.regressor, self.n_dof = regressor, regressor.n_dof
        self.register_buffer("theta", theta.to(torch.float64))

    def terms(self, q, qdot):
        return self.regressor.terms(q, qdot, self.theta)

    def tracking_force(self, q, qdot, qdot_r, qddot_r) -> torch.Tensor:
        return self.regressor.tracking_force(q, qdot, qdot_r, qddot_r, self.theta)


@torch.no_grad()
def _normal_equations(regressor, q, qdot, qddot, u, weight):
    Y = regressor(q, qdot, qdot, qddot) / weight.unsqueeze(-1)
    Y, r = Y.reshape(-1, Y.shape[-1]), (u / weight).reshape(-1)
    return Y.mT @ Y, Y.mT @ r, r @ r, r.numel()


def fit_inertial_parameters(regressor: PlanarArmRegressor | AttitudeRegressor, q: torch.Tensor, qdot: torch.Tensor,
                            qddot: torch.Tensor, u: torch.Tensor, *, iterations: int = 200) -> dict:
    r"""Least-squares inertial parameters from samples ``(q, qdot, qddot, u)``, physically consistent.

    The residual :math:`Y(q, \dot q, \dot q, \ddot q)\,\theta - u` is weighted by each coordinate's force RMS (so the
    coordinates count alike) and reduced once to its normal equations :math:`(Y^\top Y, Y^\top u)`: the fit then costs
    nothing per sample. The unconstrained least-squares solution (minimum norm: unidentifiable combinations stay at
    zero) is projected onto the physical set and refined there by L-BFGS in the family's unconstrained coordinates
    (:meth:`physical`: log masses, log-Cholesky inertias), which keep every iterate physical.

    Returns ``{"theta", "theta_ls", "ls_physical", "relative_residual", "rank"}``: the fitted and the unconstrained
    parameters, whether the latter was already physical, the weighted residual RMS over the weighted force RMS, and
    the numerical rank of :math:`Y` (the number of base parameters the data excited).

    Examples:
        >>> import torch
        >>> from llearn_torchrl.envs import CrazyflieAttitude
        >>> q, qdot, qddot = 0.5 * torch.randn(3, 200, 3, dtype=torch.float64)
        >>> u = CrazyflieAttitude().inverse_dynamics(q, qdot, qddot)
        >>> fit = fit_inertial_parameters(AttitudeRegressor(), q, qdot, qddot, u)
        >>> [round(v * 1e5, 3) for v in fit["theta"][:3].tolist()], fit["rank"]
        ([1.4, 1.4, 2.2], 6)
    """
    q, qdot, qddot, u = (x.reshape(-1, regressor.n_dof).to(torch.float64) for x in (q, qdot, qddot, u))
    if q.shape[0] == 0:
        raise ValueError("fit_inertial_parameters: no samples to fit (every excitation transition was dropped?).")
    weight = u.pow(2).mean(0).sqrt().clamp_min(1e-12)
    A, b, c, count = _normal_equations(regressor, q, qdot, qddot, u, weight)
    eig = torch.linalg.eigvalsh(A)
    rank = int((eig > 1e-9 * eig.max()).sum())
    theta_ls = torch.linalg.pinv(A, rtol=1e-9, hermitian=True) @ b
    floor = 1e-3 * float(theta_ls.abs().max())
    ls_physical = bool(torch.allclose(regressor.project(theta_ls, floor), theta_ls, rtol=1e-6, atol=1e-12 * floor))
    z = regressor.unconstrained(theta_ls, floor).clone().requires_grad_(True)
    scale = float(c) / count
    objective = lambda th: (th @ A @ th - 2 * b @ th + c) / count / scale  # noqa: E731
    optimizer = torch.optim.LBFGS([z], max_iter=iterations, line_search_fn="strong_wolfe", tolerance_grad=1e-12,
                                  tolerance_change=1e-15)

    def closure():
        optimizer.zero_grad()
        loss = objective(regressor.physical(z))
        loss.backward()
        return loss

    with torch.enable_grad():
        optimizer.step(closure)
    theta = regressor.physical(z.detach())
    return {"theta": theta, "theta_ls": theta_ls, "ls_physical": ls_physical,
            "relative_residual": float(objective(theta).clamp_min(0).sqrt()), "rank": rank}


__all__ = ["AttitudeRegressor", "PlanarArmRegressor", "RigidBodyModel", "fit_inertial_parameters"]
