r"""The paper's Crazyflie 2.0 attitude benchmark (Section IV, Tables 3-4, Fig. 4) in PyBullet, as a TorchRL env.

Generalised coordinates are the Euler angles :math:`q = (\phi, \theta, \psi)` (roll, pitch, yaw) of
:math:`R = R_z(\psi) R_y(\theta) R_x(\phi)`. Body rates follow from the Euler rates through

.. math::

    \omega_b = W(q)\,\dot q, \qquad
    W = \begin{bmatrix} 1 & 0 & -s_\theta \\ 0 & c_\phi & s_\phi c_\theta \\
        0 & -s_\phi & c_\phi c_\theta \end{bmatrix},

so the rotational kinetic energy is :math:`\tfrac12 \dot q^\top W^\top J W \dot q` and, with the Lagrangian of
eq. (3) (no potential: gravity exerts no torque about the centre of mass), eq. (4) holds with
:math:`D = W^\top J W`, :math:`C` from the Christoffel symbols of :math:`D` and :math:`G = 0`. The generalised force
conjugate to :math:`q` is :math:`u = W^\top \tau_b` (virtual work), so the environment's action is :math:`u` and the
body torque commanded is :math:`\tau_b = W^{-\top} u`.
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import pybullet as p
import torch

from llearn_torchrl.envs.pybullet_clients import PyBulletClients
from llearn_torchrl.envs.tracking import TrackingEnvBase
from llearn_torchrl.envs.trajectories import (
    RandomMixture,
    RandomMultiSine,
    RandomPointToPoint,
    SineTrajectory,
    SmoothStart,
    StepTrajectory,
    Trajectory,
)
from llearn_torchrl.systems import LagrangianSystem

CRAZYFLIE_TRAJECTORIES = (
    "step", "sine", "agile_sine", "agile_lissajous", "agile_yaw", "random_attitude", "random_mix", "validation_attitude",
)
#: The split protocol's references (``configs/env/crazyflie.yaml``): large-attitude training family, a fixed draw
#: of it for validation, and the scored suite: the paper's step and sine plus the ``agile`` family (roll and pitch
#: up to about 1 rad, fast yaw), where W(q) and the gyroscopic terms matter.
CRAZYFLIE_PROTOCOL = {
    "train": "random_attitude", "validation": ["validation_attitude"],
    "test": ["step", "sine", "agile_sine", "agile_lissajous", "agile_yaw"],
}
CF2X_URDF = Path(__file__).resolve().parent / "assets" / "cf2x.urdf"


@dataclass(frozen=True)
class CrazyflieParameters:
    """Physical constants of the Crazyflie 2.0 (the paper's Table 3; ``gravity`` as used for the hover thrust).

    The URDF at :data:`CF2X_URDF` carries the same mass, inertia and rotor geometry; the rotor constants live here.

    Examples:
        >>> round(CF2X.hover_rpm), round(CF2X.rotor_offset, 5)
        (14476, 0.03253)
    """

    mass: float = 0.027  # kg
    arm: float = 0.046  # m, centre to rotor axis
    rotor_radius: float = 0.022  # m
    inertia: tuple[float, float, float] = (1.4e-5, 1.4e-5, 2.2e-5)  # kg m^2, principal, about the centre of mass
    kf: float = 3.16e-10  # N / rpm^2
    km: float = 7.94e-12  # N m / rpm^2
    max_thrust: float = 0.16  # N per rotor
    gravity: float = 9.81  # m / s^2

    @property
    def rotor_offset(self) -> float:
        """``d = arm / sqrt(2)``: each rotor sits at ``(+-d, +-d)`` in the body frame (X configuration)."""
        return self.arm / math.sqrt(2.0)

    @property
    def gamma(self) -> float:
        """``km / kf`` in m: yaw reaction torque per newton of rotor thrust."""
        return self.km / self.kf

    @property
    def hover_thrust(self) -> float:
        """Collective thrust ``m g`` in N that holds the level drone aloft."""
        return self.mass * self.gravity

    @property
    def hover_rpm(self) -> float:
        """The paper's baseline rotor speed ``sqrt(m g / (4 kf))`` (about 14,476 rpm)."""
        return math.sqrt(self.hover_thrust / (4 * self.kf))

    @property
    def max_rpm(self) -> float:
        """Rotor speed at the maximum thrust, ``sqrt(T_max / kf)`` (about 22,502 rpm)."""
        return math.sqrt(self.max_thrust / self.kf)

    @property
    def torque_limits(self) -> tuple[float, float, float]:
        """Default per-axis limits of the action (N m): ``(d m g, d m g, gamma m g / 2)``.

        ``d m g`` (8.6e-3 N m) is the largest roll (or pitch) body torque the four rotors give while still
        delivering the hover thrust ``m g``; the yaw limit is half of the corresponding ``gamma m g`` (3.3e-3 N m)
        so that a saturated yaw command leaves roll and pitch authority. Near level ``u ~ tau_b``; far from it the
        rotor clipping decides, and ``u_applied`` reports what was actually applied.
        """
        d, t = self.rotor_offset, self.hover_thrust
        return (d * t, d * t, self.gamma * t / 2)


CF2X = CrazyflieParameters()


# ----------------------------------------------------------------------------------------- Euler kinematics
def euler_rate_matrix(q: torch.Tensor) -> torch.Tensor:
    r"""``W(q) [*B, 3, 3]`` with :math:`\omega_b = W(q) \dot q` for ZYX Euler angles ``q = (roll, pitch, yaw)``."""
    if q.shape[-1] != 3:
        raise ValueError(f"euler_rate_matrix: expected Euler angles of shape [*B, 3], got {tuple(q.shape)}.")
    sp, cp = torch.sin(q[..., 0]), torch.cos(q[..., 0])
    st, ct = torch.sin(q[..., 1]), torch.cos(q[..., 1])
    one, zero = torch.ones_like(sp), torch.zeros_like(sp)
    return torch.stack([
        torch.stack([one, zero, -st], -1),
        torch.stack([zero, cp, sp * ct], -1),
        torch.stack([zero, -sp, cp * ct], -1),
    ], -2)


def euler_rates_to_body_rates(q: torch.Tensor, qdot: torch.Tensor) -> torch.Tensor:
    r""":math:`\omega_b = W(q) \dot q`."""
    return (euler_rate_matrix(q) @ qdot.unsqueeze(-1)).squeeze(-1)


def body_rates_to_euler_rates(q: torch.Tensor, omega_body: torch.Tensor) -> torch.Tensor:
    r""":math:`\dot q = W(q)^{-1} \omega_b` (singular at pitch :math:`\pm\pi/2`)."""
    return torch.linalg.solve(euler_rate_matrix(q), omega_body)


def rotation_matrix(q: torch.Tensor) -> torch.Tensor:
    """Body-to-world rotation ``R = Rz(yaw) Ry(pitch) Rx(roll) [*B, 3, 3]`` (PyBullet's Euler convention)."""
    sp, cp = torch.sin(q[..., 0]), torch.cos(q[..., 0])
    st, ct = torch.sin(q[..., 1]), torch.cos(q[..., 1])
    ss, cs = torch.sin(q[..., 2]), torch.cos(q[..., 2])
    return torch.stack([
        torch.stack([cs * ct, cs * st * sp - ss * cp, cs * st * cp + ss * sp], -1),
        torch.stack([ss * ct, ss * st * sp + cs * cp, ss * st * cp - cs * sp], -1),
        torch.stack([-st, ct * sp, ct * cp], -1),
    ], -2)


# ------------------------------------------------------------------------------------------ oracle model
class CrazyflieAttitude(LagrangianSystem):
    r"""Rigid-body attitude dynamics in Euler coordinates: eq. (4) with ``D = W^T J W``, Christoffel ``C``, ``G = 0``.

    .. math::

        D(q) = W(q)^\top J\, W(q), \qquad
        C_{ij} = \tfrac12 \sum_k \Big(\frac{\partial D_{ij}}{\partial q_k} + \frac{\partial D_{ik}}{\partial q_j}
        - \frac{\partial D_{jk}}{\partial q_i}\Big) \dot q_k ,

    so :math:`\dot D - 2C` is skew-symmetric (the property Proposition 2 relies on) and
    :math:`D\ddot q + C\dot q = W^\top (J\dot\omega_b + \omega_b \times J\omega_b)`: Euler's equations seen through
    :math:`u = W^\top \tau_b`. This is the oracle model of the benchmark (the true plant for the controller).

    Args:
        inertia: principal moments ``(Jx, Jy, Jz)`` in kg m^2 about the centre of mass.

    Examples:
        >>> import torch
        >>> D, C, G = CrazyflieAttitude().terms(torch.zeros(1, 3), torch.zeros(1, 3))
        >>> torch.diagonal(D, dim1=-2, dim2=-1) * 1e5
        tensor([[1.4000, 1.4000, 2.2000]])
    """

    n_dof = 3

    def __init__(self, inertia: Sequence[float] = CF2X.inertia) -> None:
        super().__init__()
        j = torch.as_tensor(inertia, dtype=torch.float64).flatten()
        if j.numel() != 3 or not torch.isfinite(j).all() or (j <= 0).any():
            raise ValueError(f"CrazyflieAttitude: expected 3 positive principal moments of inertia, got {j.tolist()}.")
        self.register_buffer("inertia", j.to(torch.float32))

    @classmethod
    def from_urdf(cls, path: str | Path = CF2X_URDF) -> CrazyflieAttitude:
        """The model with the base link's diagonal inertia read from a URDF (the oracle "from the URDF")."""
        node = ET.parse(path).getroot().find("./link/inertial/inertia")
        if node is None:
            raise ValueError(f"CrazyflieAttitude.from_urdf: expected <link><inertial><inertia .../> in {path}.")
        return cls([float(node.get(k)) for k in ("ixx", "iyy", "izz")])

    def terms(self, q, qdot):
        if q.shape[-1] != 3 or qdot.shape != q.shape:
            raise ValueError(
                f"CrazyflieAttitude: expected q and qdot of shape [*B, 3], got {tuple(q.shape)}, {tuple(qdot.shape)}."
            )
        J = self.inertia.to(q.dtype)
        W = euler_rate_matrix(q)
        JW = J.unsqueeze(-1) * W
        D = W.transpose(-1, -2) @ JW
        # dW/dq_k (W does not depend on yaw): E[k] = dD/dq_k = dW_k^T J W + W^T J dW_k.
        sp, cp = torch.sin(q[..., 0]), torch.cos(q[..., 0])
        st, ct = torch.sin(q[..., 1]), torch.cos(q[..., 1])
        z = torch.zeros_like(sp)
        dW_phi = torch.stack([
            torch.stack([z, z, z], -1), torch.stack([z, -sp, cp * ct], -1), torch.stack([z, -cp, -sp * ct], -1)], -2)
        dW_theta = torch.stack([
            torch.stack([z, z, -ct], -1), torch.stack([z, z, -sp * st], -1), torch.stack([z, z, -cp * st], -1)], -2)
        dW = torch.stack([dW_phi, dW_theta, torch.zeros_like(dW_phi)], -3)  # [*B, k, 3, 3]
        A = dW.transpose(-1, -2) @ JW.unsqueeze(-3)
        E = A + A.transpose(-1, -2)  # [*B, k, i, j] = dD_ij / dq_k
        C = 0.5 * (
            torch.einsum("...kij,...k->...ij", E, qdot)
            + torch.einsum("...jik,...k->...ij", E, qdot)
            - torch.einsum("...ijk,...k->...ij", E, qdot)
        )
        return D, C, torch.zeros_like(q)


# ------------------------------------------------------------------------------------------ trajectories
def crazyflie_trajectory(name: str, *, batch_size=(), **overrides) -> Trajectory:
    """The Crazyflie's attitude references ``(roll, pitch, yaw)`` in rad, by name.

    The paper's (Fig. 4), 10 s each:

    * ``step``: yaw held at 0; ``(roll, pitch)`` = (0, 0) for 0-2 s, then (0.2, 0.2), (-0.2, 0.2), (-0.2, -0.2),
      (0.2, -0.2), 2 s each (keyword overrides: ``times``, ``values``, ``duration``).
    * ``sine``: roll ``0.2 sin(pi t)``, pitch ``0.2 sin(pi t / 2)``, yaw ``0.2 t`` (overrides: any
      :class:`~llearn_torchrl.envs.SineTrajectory` argument, e.g. ``amplitude=[0.1, 0.1, 0.0]``).

    The ``agile`` test family, each blended in from rest over 1 s (:class:`~llearn_torchrl.envs.SmoothStart`), 10 s:

    * ``agile_sine``: roll ``sin(pi t)``, pitch ``sin(pi t / 2)``, yaw ``2 t``;
    * ``agile_lissajous``: roll ``0.9 sin(2.5 t)``, pitch ``0.7 sin(1.7 t + 1)``, yaw ``1.5 t``;
    * ``agile_yaw``: roll ``0.5 sin(pi t)``, pitch ``0.5 sin(0.8 pi t)``, yaw ``4 t``.

    Training and validation (never scored): ``random_attitude``, a :class:`~llearn_torchrl.envs.RandomMultiSine`
    family of 5 s members (three sines per axis, 0.5-4 rad/s, excursions up to 1 rad, and a yaw drift of -4 to 4
    rad/s, so that training visits every heading; one member per drone, redrawn at every episode start), and
    ``validation_attitude``, one fixed member drawn with seed 1000. ``random_mix``: each member a ``random_attitude``
    member or (even odds) four rest-to-rest moves between attitudes uniform in the box that family declares
    (``+-amplitude`` per axis), whose corners the sum of three random sines rarely reaches.

    Examples:
        >>> import torch
        >>> crazyflie_trajectory("step")(torch.tensor([[3.0]]))[0]
        tensor([[0.2000, 0.2000, 0.0000]])
    """
    if name == "step":
        kwargs = {
            "times": [0.0, 2.0, 4.0, 6.0, 8.0],
            "values": [[0.0, 0.0, 0.0], [0.2, 0.2, 0.0], [-0.2, 0.2, 0.0], [-0.2, -0.2, 0.0], [0.2, -0.2, 0.0]],
            "duration": 10.0,
        }
        return StepTrajectory(**{**kwargs, **overrides})
    if name == "sine":
        kwargs = {"amplitude": [0.2, 0.2, 0.0], "frequency": [math.pi, math.pi / 2, 0.0], "rate": [0.0, 0.0, 0.2],
                  "duration": 10.0}
        return SineTrajectory(**{**kwargs, **overrides})
    agile = {
        "agile_sine": {"amplitude": [1.0, 1.0, 0.0], "frequency": [math.pi, math.pi / 2, 0.0], "rate": [0.0, 0.0, 2.0]},
        "agile_lissajous": {"amplitude": [0.9, 0.7, 0.0], "frequency": [2.5, 1.7, 0.0], "phase": [0.0, 1.0, 0.0],
                            "rate": [0.0, 0.0, 1.5]},
        "agile_yaw": {"amplitude": [0.5, 0.5, 0.0], "frequency": [math.pi, 0.8 * math.pi, 0.0], "rate": [0.0, 0.0, 4.0]},
    }
    if name in agile:
        return SmoothStart(SineTrajectory(**{**agile[name], "duration": 10.0, **overrides}), 1.0)
    family = {"n_dof": 3, "duration": 5.0, "amplitude": 1.0, "frequency": (0.5, 4.0), "components": 3, "ramp_time": 1.0,
              "rate": ([0.0, 0.0, -4.0], [0.0, 0.0, 4.0])}
    if name == "random_attitude":
        return RandomMultiSine(**{**family, "batch_size": batch_size, **overrides})
    if name == "random_mix":
        sines = RandomMultiSine(**{**family, "batch_size": batch_size, **overrides})
        return RandomMixture([sines, RandomPointToPoint.covering(sines)])
    if name == "validation_attitude":
        return RandomMultiSine(**{**family, "batch_size": 1, "seed": 1000, **overrides}).member(0)
    raise ValueError(f"Unknown Crazyflie trajectory {name!r}: expected one of {list(CRAZYFLIE_TRAJECTORIES)}.")


# ------------------------------------------------------------------------------------------- environment
class CrazyflieEnv(PyBulletClients, TrackingEnvBase):
    r"""Crazyflie 2.0 attitude tracking in PyBullet (DIRECT, one client per batch element), 240 Hz / 48 Hz.

    Each control step holds the action, the generalised force :math:`u` in Euler coordinates, for ``substeps``
    PyBullet steps. At every substep, from the current attitude: :math:`\tau_b = W^{-\top} u`; the collective thrust
    is the paper's hover baseline :math:`m g`, divided by :math:`\cos\phi\cos\theta` when ``tilt_compensation`` is on
    (so the vertical thrust stays :math:`m g` and the drone neither climbs nor falls while tilted; the factor is
    capped at 2); the X mixer gives the rotor forces

    .. math::

        f = A^{-1} (T, \tau_x, \tau_y, \tau_z), \quad
        A = \begin{bmatrix} 1 & 1 & 1 & 1 \\ -d & -d & d & d \\ -d & d & d & -d \\
        -\gamma & \gamma & -\gamma & \gamma \end{bmatrix},

    clipped to :math:`[0, T_{max}]` (rotor speeds :math:`\sqrt{f / k_f}`); each force is applied at its rotor's
    position (on the base link: PyBullet's link-frame forces on the massless rotor links add a spurious torque when
    the body rotates) and the reaction torque :math:`\gamma \sum \pm f_i` on the body (PyBullet forgets external
    forces after every step). ``u_applied`` is the mean over the substeps of :math:`W^\top A_{2:4} f_{clipped}`:
    the generalised force actually applied after rotor saturation (equal to the action when no rotor saturates).

    Observations: ``q`` are PyBullet's Euler angles with yaw unwrapped (continuous, so the ``sine`` yaw ramp can be
    tracked past pi), ``qdot = W^{-1} R^\top \omega_{world}`` (PyBullet reports world-frame angular velocity), plus
    ``rpm`` (the four rotor speeds of the last substep, zeros at reset). The drone starts at rest at its reference's
    initial attitude ``q_ref(0)`` (level for every shipped reference) at ``start_height``; no ground plane is
    loaded, so nothing can touch the ground, and the drone flies on its thrust
    under gravity. See :class:`~llearn_torchrl.envs.TrackingEnvBase` for the other keys.

    Args:
        trajectory: a name of :func:`crazyflie_trajectory` or a 3-coordinate :class:`~llearn_torchrl.envs.Trajectory`.
        batch_size: number of drones, each in its own PyBullet client (keep it small: they run sequentially).
        params: physical constants (the URDF must carry the same mass and inertia).
        torque_limit: ``(roll, pitch, yaw)`` limits of ``|u|`` in N m; default
            :attr:`CrazyflieParameters.torque_limits`.
        tilt_compensation: divide the hover thrust by ``cos(roll) cos(pitch)``.
        start_height: initial altitude in m.
        altitude_reward: ``(weight, scale)`` of the reward's altitude term
            ``weight * exp(-(z - start_height)^2 / scale^2)`` (scale in m), added to the base class's attitude and
            rate terms; weight 0 = none. The paper rewards altitude too; here the tilt-compensated hover thrust holds
            it, so the term mostly rewards not tipping past the 2x thrust cap.
        sim_dt, control_dt: PyBullet and control periods in s; ``control_dt`` must be a multiple of ``sim_dt``.
        urdf_path: the drone's URDF.
        **kwargs: forwarded to :class:`~llearn_torchrl.envs.TrackingEnvBase` (reward settings, sensor noise, ...).

    Examples:
        >>> from torchrl.envs.utils import check_env_specs
        >>> env = CrazyflieEnv("sine", batch_size=2)
        >>> check_env_specs(env)
        >>> env.rollout(3)["next", "q"].shape
        torch.Size([2, 3, 3])
        >>> env.close()
    """

    coordinate_names = ("roll", "pitch", "yaw")
    host_simulation = True  # PyBullet: the state stays on the CPU, observations move to ``device``

    def __init__(
        self,
        trajectory: str | Trajectory = "step",
        *,
        batch_size: int | Sequence[int] = (),
        params: CrazyflieParameters = CF2X,
        torque_limit: float | Sequence[float] | None = None,
        tilt_compensation: bool = True,
        start_height: float = 10.0,
        altitude_reward: tuple[float, float] = (0.0, 1.0),
        sim_dt: float = 1 / 240,
        control_dt: float = 1 / 48,
        urdf_path: str | Path = CF2X_URDF,
        **kwargs,
    ) -> None:
        self.trajectory_name = trajectory if isinstance(trajectory, str) else type(trajectory).__name__
        if isinstance(trajectory, str):
            trajectory = crazyflie_trajectory(trajectory, batch_size=batch_size)
        if trajectory.n_dof != 3:
            raise ValueError(
                f"CrazyflieEnv: expected a trajectory of 3 coordinates (roll, pitch, yaw), got {trajectory.n_dof}."
            )
        substeps = control_dt / sim_dt
        if sim_dt <= 0 or abs(substeps - round(substeps)) > 1e-6 or round(substeps) < 1:
            raise ValueError(
                f"CrazyflieEnv: expected control_dt to be a positive multiple of sim_dt, got control_dt={control_dt}, "
                f"sim_dt={sim_dt}."
            )
        limit = torch.as_tensor(params.torque_limits if torque_limit is None else torque_limit, dtype=torch.float64)
        if (limit <= 0).any():
            raise ValueError(f"torque_limit: expected positive limits in N m, got {limit.tolist()}.")
        super().__init__(trajectory, -limit, limit, control_dt=control_dt, batch_size=batch_size, **kwargs)
        self.params, self.sim_dt, self.substeps = params, float(sim_dt), int(round(substeps))
        self.tilt_compensation, self.start_height = bool(tilt_compensation), float(start_height)
        weight, scale = (float(v) for v in altitude_reward)
        if weight < 0 or scale <= 0:
            raise ValueError(f"altitude_reward: expected (weight >= 0, scale > 0 m), got {tuple(altitude_reward)}.")
        self.altitude_reward = (weight, scale)
        self.urdf_path = Path(urdf_path)
        self._n = max(1, self.batch_size.numel())
        self._connect(self._n, self._load)
        self._yaw = [0.0] * self._n  # unwrapped yaw of each drone
        self._position = torch.zeros((*self.batch_size, 3), dtype=self.dtype)

    def _load(self, cid: int) -> int:
        p.setGravity(0, 0, -self.params.gravity, physicsClientId=cid)
        p.setTimeStep(self.sim_dt, physicsClientId=cid)
        if not self.urdf_path.is_file():
            raise FileNotFoundError(f"CrazyflieEnv: expected a URDF at {self.urdf_path}.")
        body = p.loadURDF(
            str(self.urdf_path), [0, 0, self.start_height], flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=cid
        )
        if p.getNumJoints(body, physicsClientId=cid) != 4:
            raise ValueError(f"CrazyflieEnv: expected a URDF with 4 rotor links (indices 0-3), got {self.urdf_path}.")
        mass, _, inertia = p.getDynamicsInfo(body, -1, physicsClientId=cid)[:3]
        if not math.isclose(mass, self.params.mass, rel_tol=1e-6) or not all(
            math.isclose(a, b, rel_tol=1e-6) for a, b in zip(inertia, self.params.inertia)
        ):
            raise ValueError(
                f"CrazyflieEnv: {self.urdf_path} has mass {mass} kg and inertia {inertia}, expected params' "
                f"{self.params.mass} kg and {self.params.inertia} (the hover thrust and the oracle use params)."
            )
        d = self.params.rotor_offset
        expected = [(d, -d), (-d, -d), (-d, d), (d, d)]
        rotors = [tuple(p.getJointInfo(body, j, physicsClientId=cid)[14]) for j in range(4)]
        for j, (pos, (ex, ey)) in enumerate(zip(rotors, expected)):
            if abs(pos[0] - ex) > 1e-6 or abs(pos[1] - ey) > 1e-6:
                raise ValueError(
                    f"CrazyflieEnv: rotor {j} of {self.urdf_path} sits at {pos[:2]}, expected ({ex:.6f}, {ey:.6f}) "
                    f"from params.arm={self.params.arm} (X configuration, order FR, RR, RL, FL)."
                )
        self._rotor_positions = rotors
        for link in range(-1, 4):
            p.changeDynamics(body, link, linearDamping=0.0, angularDamping=0.0, physicsClientId=cid)
        return body

    def _extra_observations(self):
        return {"rpm": 4}

    def _reward(self, td) -> torch.Tensor:
        reward = super()._reward(td)
        weight, scale = self.altitude_reward
        if weight == 0:
            return reward
        dz = self._position[..., 2:] - self.start_height
        return reward + weight * torch.exp(-dz.pow(2) / scale**2)

    # -------------------------------------------------------------------- state
    @property
    def position(self) -> torch.Tensor:
        """World position of each drone's centre of mass ``[*B, 3]`` in m after the last step or reset."""
        return self._position.clone()

    def _on_reset(self, mask: torch.Tensor) -> None:
        idx = mask.reshape(-1).nonzero().flatten().tolist()
        pos, attitude = self._position.view(-1, 3), self._q.view(-1, 3).tolist()
        for i in idx:  # at rest at the attitude _initial_state chose (the reference's start)
            cid, body = self._clients[i], self._bodies[i]
            orientation = p.getQuaternionFromEuler(attitude[i])
            p.resetBasePositionAndOrientation(body, [0, 0, self.start_height], orientation, physicsClientId=cid)
            p.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=cid)
            self._yaw[i] = attitude[i][2]
            pos[i] = torch.tensor([0.0, 0.0, self.start_height], dtype=self.dtype)

    def _simulate(self, u: torch.Tensor) -> dict[str, torch.Tensor]:
        # Plain Python floats per drone: with 3 coordinates and 4 rotors this is several times faster than
        # building small tensors at every substep.
        prm = self.params
        d, gam, fmax = prm.rotor_offset, prm.gamma, prm.max_thrust
        t_hover, kf, tilt = prm.hover_thrust, prm.kf, self.tilt_compensation
        c4, cd, cg = 0.25, 0.25 / d, 0.25 / gam
        get_pose, get_vel = p.getBasePositionAndOrientation, p.getBaseVelocity
        force, torque, step = p.applyExternalForce, p.applyExternalTorque, p.stepSimulation
        link, rotors = p.LINK_FRAME, self._rotor_positions
        inv_n = 1.0 / self.substeps
        rows = []
        for i, (u1, u2, u3) in enumerate(u.reshape(-1, 3).tolist()):
            cid, body = self._clients[i], self._bodies[i]
            a1 = a2 = a3 = 0.0
            for _ in range(self.substeps):
                x, y, z, w = get_pose(body, physicsClientId=cid)[1]
                r20, r21, r22 = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
                ct = math.sqrt(max(r21 * r21 + r22 * r22, 1e-12))
                st, sp, cp = -r20, r21 / ct, r22 / ct
                # tau_b = W^{-T} u: W^T is lower block-triangular, solved in closed form.
                b = (u3 + st * u1) / ct
                tx, ty, tz = u1, cp * u2 + sp * b, -sp * u2 + cp * b
                thrust = t_hover / max(r22, 0.5) if tilt else t_hover
                f = (
                    c4 * thrust - cd * tx - cd * ty - cg * tz,
                    c4 * thrust - cd * tx + cd * ty + cg * tz,
                    c4 * thrust + cd * tx + cd * ty - cg * tz,
                    c4 * thrust + cd * tx - cd * ty + cg * tz,
                )
                f = [min(max(fi, 0.0), fmax) for fi in f]
                tx = d * (-f[0] - f[1] + f[2] + f[3])
                ty = d * (-f[0] + f[1] + f[2] - f[3])
                tz = gam * (-f[0] + f[1] - f[2] + f[3])
                a1 += tx
                a2 += cp * ty - sp * tz
                a3 += -st * tx + sp * ct * ty + cp * ct * tz
                # On the base at the rotor's position, not on the rotor link: PyBullet's LINK_FRAME force on a
                # child link adds a spurious torque ~ f d omega dt whenever the body rotates (checked).
                for j in range(4):
                    force(body, -1, (0.0, 0.0, f[j]), rotors[j], link, physicsClientId=cid)
                torque(body, -1, (0.0, 0.0, tz), link, physicsClientId=cid)
                step(physicsClientId=cid)
            pos, (x, y, z, w) = get_pose(body, physicsClientId=cid)
            _, (wx, wy, wz) = get_vel(body, physicsClientId=cid)
            q, qd = self._euler_state(i, x, y, z, w, wx, wy, wz)
            rows.append((*q, *qd, *pos, a1 * inv_n, a2 * inv_n, a3 * inv_n, *(math.sqrt(fi / kf) for fi in f)))
        # One tensor for everything, copied into the state buffers in place (cheaper than several small tensors).
        out = torch.tensor(rows, dtype=self.dtype)
        self._q.view(-1, 3).copy_(out[:, 0:3])
        self._qdot.view(-1, 3).copy_(out[:, 3:6])
        self._position.view(-1, 3).copy_(out[:, 6:9])
        shape = lambda k: (*self.batch_size, k)  # noqa: E731
        # Keys returned here override the base class's entries: "u_applied" becomes the force actually applied.
        return {"u_applied": out[:, 9:12].reshape(shape(3)), "rpm": out[:, 12:16].reshape(shape(4))}

    def _euler_state(self, i, x, y, z, w, wx, wy, wz):
        """Euler angles (yaw unwrapped) and Euler rates of drone ``i`` from its quaternion and world rates."""
        r00, r01, r02 = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
        r10, r11, r12 = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
        r20, r21, r22 = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
        roll = math.atan2(r21, r22)
        pitch = math.asin(min(max(-r20, -1.0), 1.0))
        yaw = math.atan2(r10, r00)
        prev = self._yaw[i]
        yaw = prev + (yaw - prev + math.pi) % (2 * math.pi) - math.pi
        self._yaw[i] = yaw
        # omega_b = R^T omega_world, then qdot = W^{-1} omega_b.
        ox = r00 * wx + r10 * wy + r20 * wz
        oy = r01 * wx + r11 * wy + r21 * wz
        oz = r02 * wx + r12 * wy + r22 * wz
        sp, cp, ct = math.sin(roll), math.cos(roll), math.cos(pitch)
        ct = math.copysign(max(abs(ct), 1e-9), ct)
        yaw_rate = (sp * oy + cp * oz) / ct
        return (roll, pitch, yaw), (ox + yaw_rate * math.sin(pitch), cp * oy - sp * oz, yaw_rate)


__all__ = [
    "CF2X", "CF2X_URDF", "CRAZYFLIE_TRAJECTORIES", "CrazyflieAttitude", "CrazyflieEnv", "CrazyflieParameters",
    "body_rates_to_euler_rates", "crazyflie_trajectory", "euler_rate_matrix", "euler_rates_to_body_rates",
    "rotation_matrix",
]
