r"""Planar n-link arms (a serial chain of revolute joints in a vertical plane) as a batched plant and tracking env.

Conventions (those of :class:`~llearn_torchrl.envs.TwoLinkArm`): joint 1 is measured from the downward vertical,
each next joint relative to the previous link, counter-clockwise positive; ``q = 0`` hangs straight down. With the
absolute link angles :math:`\theta = S q` (:math:`S` lower-triangular of ones, :math:`\theta_i = \sum_{j \le i} q_j`)
the centre of mass of link :math:`i` sits at

.. math::
    c_i = \sum_{j < i} l_j (\sin\theta_j, -\cos\theta_j) + r_i (\sin\theta_i, -\cos\theta_i), \qquad r_i = l_i / 2.

Closed form. Let :math:`M_i = \sum_{k > i} m_k + m_p` be the mass outboard of link :math:`i` (:math:`m_p` the tip
payload), :math:`\mu_i = m_i r_i + l_i M_i` the first moment about joint :math:`i` of everything it carries, and

.. math::
    \beta_{ii} = I_i + m_i r_i^2 + l_i^2 M_i, \qquad \beta_{ij} = \beta_{ji} = l_i \mu_j \quad (i < j).

The kinetic energy :math:`T = \tfrac12 \sum_i (m_i \lVert \dot c_i \rVert^2 + I_i \dot\theta_i^2) + \tfrac12 m_p
\lVert \dot p_n \rVert^2` is :math:`\tfrac12 \dot\theta^\top \bar D(\theta) \dot\theta` with :math:`\bar D_{ij} =
\beta_{ij} \cos(\theta_i - \theta_j)`, and the potential is :math:`P = -g \sum_i \mu_i \cos\theta_i`. In the absolute
angles the Christoffel symbols of :math:`\bar D` give :math:`\bar C_{ij} = \beta_{ij} \sin(\theta_i - \theta_j)
\dot\theta_j`, and :math:`\bar G_i = g \mu_i \sin\theta_i`. Since :math:`\theta = S q` is linear, eq. (4) in the
joint angles follows by the change of coordinates (the Christoffel form, so :math:`\dot D - 2C` is skew-symmetric):

.. math::
    D = S^\top \bar D S, \qquad C = S^\top \bar C S, \qquad G = S^\top \bar G, \qquad u = S^\top \bar u.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

from llearn_torchrl.envs.rigid_body import RigidBodyTrackingEnv
from llearn_torchrl.envs.trajectories import SineTrajectory, Trajectory
from llearn_torchrl.systems import LagrangianSystem

PLANAR_TRAJECTORIES = ("sine",)

# default torque limit = this factor times the largest static gravity torque at joint 1 (30 N m class on the paper's arm)
TORQUE_LIMIT_FACTOR = 1.5


def _per_link(value: float | Sequence[float], n_links: int, name: str) -> torch.Tensor:
    t = torch.as_tensor(value, dtype=torch.float64).flatten()
    if t.numel() == 1:
        t = t.expand(n_links)
    if t.numel() != n_links:
        raise ValueError(f"PlanarArm: {name}: expected a scalar or {n_links} values (one per link), got {t.numel()}.")
    if not torch.isfinite(t).all():
        raise ValueError(f"PlanarArm: {name}: expected finite values, got {t.tolist()}.")
    return t.clone()


class PlanarArm(LagrangianSystem):
    r"""A planar arm of ``n_links`` uniform links in a vertical plane, in closed form (see the module docstring).

    Args:
        n_links: number of links (and joints), ``>= 1``.
        masses: link masses in kg (a scalar for every link, or one per link).
        lengths: link lengths in m; each link's centre of mass is at its middle.
        inertias: link inertias about their centres of mass in kg m^2; ``None`` = the uniform rod's
            :math:`m l^2 / 12`.
        payload: a point mass in kg at the tip of the last link.
        gravity_constant: :math:`g` in m/s^2, pointing down the ``q = 0`` direction.

    ``PlanarArm(2, inertias=0.083)`` is :class:`~llearn_torchrl.envs.TwoLinkArm` (the paper's arm, Table 2).
    :meth:`max_gravity_torque` and :meth:`default_torque_limit` size the actuators.

    Examples:
        >>> import torch
        >>> arm = PlanarArm(3)
        >>> D, C, G = arm.terms(torch.zeros(4, 3), torch.zeros(4, 3))
        >>> D.shape, C.shape, G.shape
        (torch.Size([4, 3, 3]), torch.Size([4, 3, 3]), torch.Size([4, 3]))
        >>> arm.max_gravity_torque()
        tensor([44.1450, 19.6200,  4.9050], dtype=torch.float64)
        >>> round(arm.default_torque_limit(), 2)
        66.22
    """

    def __init__(
        self, n_links: int, masses: float | Sequence[float] = 1.0, lengths: float | Sequence[float] = 1.0,
        inertias: float | Sequence[float] | None = None, payload: float = 0.0, gravity_constant: float = 9.81,
    ) -> None:
        super().__init__()
        if isinstance(n_links, bool) or int(n_links) != n_links or n_links < 1:
            raise ValueError(f"PlanarArm: n_links: expected an integer >= 1, got {n_links!r}.")
        n = self.n_dof = self.n_links = int(n_links)
        m = _per_link(masses, n, "masses")
        length = _per_link(lengths, n, "lengths")
        if (m <= 0).any() or (length <= 0).any():
            raise ValueError(f"PlanarArm: expected masses > 0 and lengths > 0, got {m.tolist()} and {length.tolist()}.")
        inertia = m * length**2 / 12 if inertias is None else _per_link(inertias, n, "inertias")
        if (inertia < 0).any():
            raise ValueError(f"PlanarArm: inertias: expected values >= 0, got {inertia.tolist()}.")
        payload, gravity_constant = float(payload), float(gravity_constant)
        if not 0 <= payload < float("inf"):
            raise ValueError(f"PlanarArm: payload: expected a finite mass >= 0, got {payload}.")
        if not torch.isfinite(torch.tensor(gravity_constant)):
            raise ValueError(f"PlanarArm: gravity_constant: expected a finite value, got {gravity_constant}.")
        self.masses, self.lengths, self.inertias = m, length, inertia
        self.payload, self.g = payload, gravity_constant
        r = length / 2
        outboard = m.flip(0).cumsum(0).flip(0) - m + payload  # M_i = sum_{k > i} m_k + m_p
        self.first_moments = m * r + length * outboard  # mu_i
        beta = length.unsqueeze(-1) * self.first_moments.unsqueeze(-2)  # l_i mu_j, valid for i < j
        beta = torch.triu(beta, 1) + torch.triu(beta, 1).mT
        self.beta = beta + torch.diag(inertia + m * r**2 + length**2 * outboard)
        self._cache: dict = {}

    def extra_repr(self) -> str:
        values = {"masses": self.masses, "lengths": self.lengths, "inertias": self.inertias}
        listed = ", ".join(f"{k}={[round(x, 4) for x in v.tolist()]}" for k, v in values.items())
        return f"n_links={self.n_links}, {listed}, payload={self.payload}, gravity_constant={self.g}"

    # ----------------------------------------------------------------- sizing
    def max_gravity_torque(self) -> torch.Tensor:
        r"""Per joint, the largest static gravity torque :math:`\max_q |G_i(q)| = |g| \sum_{j \ge i} \mu_j` (float64).

        It is reached with every link outboard of joint ``i`` horizontal (the arm stretched out sideways).
        """
        return abs(self.g) * self.first_moments.flip(0).cumsum(0).flip(0)

    def default_torque_limit(self) -> float:
        """The default symmetric limit for every joint: ``1.5 * max_gravity_torque()[0]``.

        Enough to hold the stretched arm against gravity at joint 1 with 50 % to spare for accelerating it; for the
        paper's arm (``PlanarArm(2)``) it gives 29.4 N m, the paper's limit being 30 N m.
        """
        return TORQUE_LIMIT_FACTOR * float(self.max_gravity_torque()[0])

    # --------------------------------------------------------------- dynamics
    #: :meth:`forward_dynamics` also takes numpy arrays: :class:`~llearn_torchrl.envs.RigidBodyTrackingEnv` simulates
    #: up to this many systems in numpy on the CPU; beyond, torch's batched LU solve wins over numpy's per-matrix one
    #: (``benchmarks/perf.py``, "plant step", 5 links: numpy 1.5-1.8x torch's speed at 64 systems, 0.7x at 1,024)
    numpy_max_batch = 256

    def _constants(self, like) -> tuple:
        """``(beta, g mu, S, S^-T as a right factor, S^-1 as a right factor)`` in ``like``'s dtype and device (numpy
        arrays for a numpy ``like``)."""
        key = (like.dtype, getattr(like, "device", None))
        if key not in self._cache:
            n = self.n_links
            S = torch.tril(torch.ones(n, n, dtype=torch.float64))  # theta = S q
            diff = torch.eye(n, dtype=torch.float64) - torch.diag(torch.ones(n - 1, dtype=torch.float64), -1)  # S^-1
            values = (self.beta, self.g * self.first_moments, S, diff, diff.mT)
            if isinstance(like, np.ndarray):
                self._cache[key] = tuple(np.ascontiguousarray(v.numpy(), dtype=like.dtype) for v in values)
            else:
                self._cache[key] = tuple(v.to(dtype=like.dtype, device=like.device).contiguous() for v in values)
        return self._cache[key]

    @staticmethod
    def _absolute(q, qdot, beta):
        r"""Absolute angles' ``cs = (cos, sin) [*B, 2, n]``, rates :math:`\dot\theta` and :math:`\bar D(\theta)`."""
        xp = np if isinstance(q, np.ndarray) else torch
        theta, w = q.cumsum(-1), qdot.cumsum(-1)
        cs = xp.concatenate([xp.cos(theta)[..., None, :], xp.sin(theta)[..., None, :]], axis=-2)  # numpy's stack: 2x
        return cs, w, beta * (cs.mT @ cs)  # beta_ij (c_i c_j + s_i s_j) = beta_ij cos(theta_i - theta_j)

    @staticmethod
    def _bias(cs, w, beta, g_mu):
        r""":math:`\bar C \dot\theta + \bar G` without the matrix: :math:`\sum_j \beta_{ij} (s_i c_j - c_i s_j)
        \dot\theta_j^2 + g \mu_i s_i`."""
        # (c, s) w^2 @ beta: sum_j beta_ij (c_j, s_j) w_j^2 (beta symmetric), a right factor folds into one matmul
        r = (cs * (w * w)[..., None, :]) @ beta
        return cs[..., 1, :] * (r[..., 0, :] + g_mu) - cs[..., 0, :] * r[..., 1, :]

    def terms(self, q, qdot):
        r"""``(D, C, G)`` of eq. (4): :math:`S^\top \bar D S`, the Christoffel :math:`S^\top \bar C S`, :math:`S^\top \bar G`."""
        beta, g_mu, S, _, _ = self._constants(q)
        cs, w, D_abs = self._absolute(q, qdot, beta)
        c, s = cs.unbind(-2)
        sin_diff = s.unsqueeze(-1) * c.unsqueeze(-2) - c.unsqueeze(-1) * s.unsqueeze(-2)  # sin(theta_i - theta_j)
        C_abs = beta * sin_diff * w.unsqueeze(-2)
        St = S.mT
        return St @ (D_abs @ S), St @ (C_abs @ S), (g_mu * s) @ S

    def inverse_dynamics(self, q, qdot, qddot) -> torch.Tensor:
        r""":math:`u = S^\top (\bar D S \ddot q + \bar C \dot\theta + \bar G)` (eq. 4 in the absolute angles)."""
        beta, g_mu, S, _, _ = self._constants(q)
        cs, w, D_abs = self._absolute(q, qdot, beta)
        tau = (D_abs @ qddot.cumsum(-1).unsqueeze(-1)).squeeze(-1) + self._bias(cs, w, beta, g_mu)
        return tau @ S

    def forward_dynamics(self, q, qdot, u) -> torch.Tensor:
        r"""Solve eq. (4) in the absolute angles: :math:`\bar D \ddot\theta = S^{-\top} u - \bar C \dot\theta - \bar G`,
        then :math:`\ddot q = S^{-1} \ddot\theta`.

        One ``n x n`` solve with :math:`\bar D`, no :math:`D = S^\top \bar D S` and no :math:`C` matrix: this is the
        simulator's inner loop, 20 calls a control step. An LU solve rather than a Cholesky: on a busy CPU with more
        than one intra-op thread, ``cholesky_ex`` in this loop stalled for milliseconds a call even on one arm (any
        batched LAPACK call can there: simulate with ``torch.set_num_threads(1)`` on such machines). Torch tensors or
        numpy arrays of one dtype, the result of the inputs' kind (``numpy_max_batch``).
        """
        beta, g_mu, _, diff, diff_t = self._constants(q)
        cs, w, D_abs = self._absolute(q, qdot, beta)
        rhs = u @ diff - self._bias(cs, w, beta, g_mu)  # (S^-T u)_i = u_i - u_{i+1}
        if isinstance(q, np.ndarray):
            theta_ddot = np.linalg.solve(D_abs, rhs[..., None])[..., 0]
        else:
            theta_ddot, _ = torch.linalg.solve_ex(D_abs, rhs)  # D_abs is positive definite: no singular case to report
        return theta_ddot @ diff_t  # qddot_i = theta_ddot_i - theta_ddot_{i-1}


def planar_trajectory(n_links: int, name: str = "sine", **overrides) -> Trajectory:
    r"""The planar arms' default reference.

    * ``sine``: :math:`q_{d,i} = 0.4 - 0.4 \cos(\omega_i t) = 0.4 + 0.4 \sin(\omega_i t - \pi/2)` with
      :math:`\omega_i = 1.0, 1.3, 1.6, \ldots` rad/s (:math:`\omega_i = 1 + 0.3 (i - 1)`), 20 s: a sine of amplitude
      0.4 rad per joint, phased so that it starts where the arm does, at rest at ``q = 0`` (the paper's plain
      ``0.5 sin(t)`` starts with a velocity step, whose transient saturates the default torque limit from 3 links).

    Keyword overrides replace the defaults (e.g. ``duration=3.0``, ``amplitude=[0.5, 0.3, 0.2]`` or ``offset=0.0``).

    Examples:
        >>> import torch
        >>> ref = planar_trajectory(4)
        >>> ref.frequency
        tensor([1.0000, 1.3000, 1.6000, 1.9000], dtype=torch.float64)
        >>> q, qdot, qddot = ref(torch.zeros(1, 1))
        >>> q.abs().max() < 1e-7, qdot.abs().max() < 1e-7
        (tensor(True), tensor(True))
    """
    if name != "sine":
        raise ValueError(f"Unknown planar arm trajectory {name!r}: expected one of {list(PLANAR_TRAJECTORIES)}.")
    n = int(n_links)
    frequency = [1.0 + 0.3 * i for i in range(n)]
    defaults = {"amplitude": 0.4, "frequency": frequency, "phase": -math.pi / 2, "offset": 0.4, "duration": 20.0}
    return SineTrajectory(**{**defaults, "n_dof": n, **overrides})


class PlanarArmEnv(RigidBodyTrackingEnv):
    """A planar ``n_links`` arm tracking a reference: RK4 at 240 Hz, torques held over each 1/48 s control step.

    The arm starts at rest at ``q = 0`` (hanging down). See :class:`PlanarArm` for the coordinates and parameters
    and :class:`~llearn_torchrl.envs.TrackingEnvBase` for the keys.

    Controller gains: the paper's scalar ``H = 5`` is unstable at 48 Hz from 3 links, whose light distal mode
    (smallest eigenvalue of ``D``, 0.038 at 3 links against 0.066 for the paper's arm) turns it into a gain
    ``H / lambda_min(D)`` beyond what the control period allows. A gain proportional to the mass matrix at rest,
    ``H = 10 * system.mass_matrix(zeros)`` (every mode decaying at 10/s), tracks the default reference at 2 to 6 links.

    Args:
        n_links: number of links.
        trajectory: a :class:`~llearn_torchrl.envs.Trajectory` with ``n_links`` coordinates, a name of
            :func:`planar_trajectory` (``"sine"``), or ``None`` for ``"sine"``.
        masses, lengths, inertias, payload, gravity_constant: the arm, as in :class:`PlanarArm`.
        torque_limit: symmetric per-joint torque limit in N m (scalar or one per joint); ``None`` =
            :meth:`PlanarArm.default_torque_limit` (1.5 times the stretched arm's gravity torque at joint 1) on
            every joint.
        friction: viscous joint friction coefficients.
        control_dt, substeps: control period and RK4 steps within it.
        batch_size: number of arms simulated side by side.
        **kwargs: forwarded to :class:`~llearn_torchrl.envs.RigidBodyTrackingEnv`.

    Examples:
        >>> from torchrl.envs.utils import check_env_specs
        >>> env = PlanarArmEnv(3, batch_size=4)
        >>> check_env_specs(env)
        >>> env.coordinate_names, round(float(env.action_high[0]), 2)
        (('q1', 'q2', 'q3'), 66.22)
        >>> env.rollout(3)["next", "q"].shape
        torch.Size([4, 3, 3])
    """

    def __init__(
        self, n_links: int = 3, trajectory: str | Trajectory | None = None, *, masses: float | Sequence[float] = 1.0,
        lengths: float | Sequence[float] = 1.0, inertias: float | Sequence[float] | None = None, payload: float = 0.0,
        gravity_constant: float = 9.81, torque_limit: float | Sequence[float] | None = None,
        friction: float | Sequence[float] = 0.0, control_dt: float = 1 / 48, substeps: int = 5, batch_size=(), **kwargs,
    ) -> None:
        system = PlanarArm(n_links, masses, lengths, inertias, payload=payload, gravity_constant=gravity_constant)
        if trajectory is None:
            trajectory = "sine"
        self.trajectory_name = trajectory if isinstance(trajectory, str) else type(trajectory).__name__
        if isinstance(trajectory, str):
            trajectory = planar_trajectory(system.n_links, trajectory)
        if torque_limit is None:
            torque_limit = system.default_torque_limit()
            if not torque_limit > 0:
                raise ValueError(
                    f"PlanarArmEnv: the default torque limit needs gravity: expected gravity_constant != 0, got "
                    f"{gravity_constant}; pass torque_limit explicitly."
                )
        self.coordinate_names = tuple(f"q{i + 1}" for i in range(system.n_links))
        super().__init__(
            system, trajectory, torque_limit, control_dt=control_dt, substeps=substeps, friction=friction,
            batch_size=batch_size, **kwargs,
        )


__all__ = ["PLANAR_TRAJECTORIES", "PlanarArm", "PlanarArmEnv", "planar_trajectory"]
