r"""Torque-controlled fixed-base manipulators from any URDF in PyBullet, with the true model as an oracle.

:class:`URDFArm` is the rigid-body model of eq. (4) read from a URDF (revolute joints, fixed base): the joint-space
mass matrix :math:`D(q)`, the Coriolis matrix :math:`C(q, \dot q)` of the Christoffel symbols of :math:`D` (so
:math:`\dot D - 2C` is skew-symmetric) and the gravity torque :math:`G(q)`. It is computed by `pinocchio
<https://github.com/stack-of-tasks/pinocchio>`_ (``pip install pin``) when installed, otherwise by PyBullet.
:class:`URDFArmEnv` simulates the same URDF in PyBullet under joint torques, so the two agree to machine precision
and the :class:`~llearn_torchrl.modules.LyapunovController` on :class:`URDFArm` is the oracle of the benchmark.

:func:`iiwa_urdf_path` and :func:`iiwa_trajectory` give a ready 7-DOF benchmark: the KUKA LBR iiwa shipped with
``pybullet_data``.
"""
from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p
import pybullet_data
import torch

from llearn_torchrl.envs.pybullet_clients import PyBulletClients
from llearn_torchrl.envs.tracking import TrackingEnvBase
from llearn_torchrl.envs.trajectories import QuinticTrajectory, SineTrajectory, Trajectory
from llearn_torchrl.systems import LagrangianSystem

IIWA_TRAJECTORIES = ("sine", "quintic")
IIWA_NOMINAL = (0.0, 0.5, 0.0, -1.2, 0.0, 0.6, 0.0)  # rad: elbow and wrist bent, away from singularities
URDF_BACKENDS = ("auto", "pinocchio", "pybullet")


def iiwa_urdf_path() -> str:
    """Path of the KUKA LBR iiwa 14 URDF shipped with ``pybullet_data`` (``kuka_iiwa/model.urdf``, 7 joints).

    Its joint limits: +-2.97 rad (joints 1, 3, 5), +-2.09 rad (2, 4, 6), +-3.05 rad (7); 10 rad/s and 300 N m on
    every joint; ``<dynamics damping="0.5">`` on every joint.

    Examples:
        >>> os.path.basename(iiwa_urdf_path())
        'model.urdf'
    """
    return os.path.join(pybullet_data.getDataPath(), "kuka_iiwa", "model.urdf")


# ------------------------------------------------------------------------------------------ URDF reading
@dataclass(frozen=True)
class _Joints:
    names: tuple[str, ...]
    indices: tuple[int, ...]  # PyBullet joint indices of the revolute joints, in PyBullet's (URDF tree) order
    num_joints: int  # all PyBullet joints, fixed ones included
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    velocity: tuple[float, ...]
    effort: tuple[float, ...]
    damping: tuple[float, ...]
    friction: tuple[float, ...]


def _check_urdf(path: str | Path, who: str) -> Path:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{who}: expected a URDF file, got {str(path)!r} (not found).")
    return path


def _load_body(cid: int, path: Path) -> int:
    # URDF_USE_INERTIA_FROM_FILE: without it PyBullet replaces the URDF's inertia tensors by ones computed from the
    # collision shapes, and the simulation no longer matches the model.
    return p.loadURDF(str(path), useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=cid)


def _read_joints(path: Path, who: str) -> _Joints:
    """The revolute joints of a URDF as PyBullet orders them, with their limits (checked against the XML types)."""
    types = {j.get("name"): j.get("type") for j in ET.parse(path).getroot().iter("joint")}
    bad = {name: kind for name, kind in types.items() if kind not in ("revolute", "fixed")}
    if bad:
        raise ValueError(f"{who}: expected only revolute (and fixed) joints in {path}, got {bad}.")
    cid = p.connect(p.DIRECT)
    try:
        body = _load_body(cid, path)
        infos = [p.getJointInfo(body, j, physicsClientId=cid) for j in range(p.getNumJoints(body, physicsClientId=cid))]
    finally:
        p.disconnect(physicsClientId=cid)
    rev = [info for info in infos if info[2] == p.JOINT_REVOLUTE]
    if not rev:
        raise ValueError(f"{who}: expected at least one revolute joint in {path}, got none.")
    return _Joints(
        names=tuple(info[1].decode() for info in rev), indices=tuple(info[0] for info in rev), num_joints=len(infos),
        lower=tuple(info[8] for info in rev), upper=tuple(info[9] for info in rev),
        velocity=tuple(info[11] for info in rev), effort=tuple(info[10] for info in rev),
        damping=tuple(info[6] for info in rev), friction=tuple(info[7] for info in rev),
    )


def _per_joint(value, n: int, name: str, *, allow_zero: bool) -> list[float]:
    """A scalar or one value per joint, as ``n`` finite non-negative (or positive) floats."""
    v = np.asarray(value, dtype=np.float64).reshape(-1)
    if v.size not in (1, n):
        raise ValueError(f"{name}: expected a scalar or {n} values (one per joint), got {v.size}.")
    v = np.broadcast_to(v, (n,))
    if not np.isfinite(v).all() or (v < 0).any() or (not allow_zero and (v == 0).any()):
        raise ValueError(f"{name}: expected finite {'non-negative' if allow_zero else 'positive'} values, got {v.tolist()}.")
    return v.tolist()


# ------------------------------------------------------------------------------------------ oracle model
def _has_pinocchio() -> bool:
    try:
        import pinocchio  # noqa: F401
    except ImportError:
        return False
    return True


class URDFArm(LagrangianSystem):
    r"""The rigid-body model ``D(q) qddot + C(q, qdot) qdot + G(q) = u`` of a fixed-base URDF with revolute joints.

    Coordinates are the revolute joints' angles in PyBullet's order (the URDF's tree order), named by
    :attr:`joint_names`; fixed joints are welded. :meth:`terms` loops over the flattened batch in float64 and returns
    tensors of ``q``'s dtype and device, without gradients (the libraries are not differentiable through torch).

    Backends, both verified to agree with PyBullet's own inverse dynamics and mass matrix to ~1e-14:

    * ``pinocchio`` (``pip install pin``): ``crba``, ``computeCoriolisMatrix`` and ``computeGeneralizedGravity``,
      about 6 us per sample on a 7-DOF arm. Pinocchio's ``C`` is the Christoffel one (checked on the iiwa).
    * ``pybullet``: ``calculateMassMatrix``; ``G`` and the velocity product from ``calculateInverseDynamics`` at zero
      acceleration; the matrix ``C`` by polarisation of the quadratic velocity term
      :math:`c(\dot q) = C(q, \dot q)\dot q`: column ``j`` is :math:`(c(\dot q + e_j) - c(\dot q - e_j)) / 4`,
      exact for the Christoffel ``C``. ``2n + 2`` inverse-dynamics calls per sample, about 9 times slower.
    * ``auto`` (default): ``pinocchio`` when importable, else ``pybullet``.

    The model has no joint damping or friction (PyBullet's inverse dynamics has none either); the URDF's
    ``<dynamics damping friction>`` are reported in :attr:`urdf_damping` and :attr:`urdf_friction`.

    Args:
        urdf_path: the URDF (meshes are not needed by the model).
        backend: ``"auto"``, ``"pinocchio"`` or ``"pybullet"``.
        gravity: magnitude in m/s^2 of gravity along the world's ``-z`` (the base sits at the origin, unrotated).

    Attributes:
        joint_names: the coordinates' joint names.
        position_limits: ``[2, n]`` float64 tensor ``(lower, upper)`` in rad (``lower > upper``: none).
        velocity_limits, effort_limits: ``[n]`` float64 tensors in rad/s and N m (0: none given).
        urdf_damping, urdf_friction: ``[n]`` float64 tensors, the URDF's ``<dynamics>`` values (not in the model).
        gravity_acceleration: the ``gravity`` argument (``gravity`` itself is :meth:`gravity`, the torque ``G(q)``).

    Examples:
        >>> import torch
        >>> arm = URDFArm(iiwa_urdf_path())
        >>> arm.n_dof, arm.joint_names[1], arm.effort_limits[1].item()
        (7, 'lbr_iiwa_joint_2', 300.0)
        >>> q = torch.tensor([IIWA_NOMINAL])
        >>> D, C, G = arm.terms(q, torch.zeros_like(q))
        >>> D.shape, bool(torch.allclose(D, D.mT)), round(G[0, 1].item(), 2)
        (torch.Size([1, 7, 7]), True, -33.13)
    """

    def __init__(self, urdf_path: str | Path, *, backend: str = "auto", gravity: float = 9.81) -> None:
        super().__init__()
        if backend not in URDF_BACKENDS:
            raise ValueError(f"URDFArm: expected backend in {list(URDF_BACKENDS)}, got {backend!r}.")
        if backend == "auto":
            backend = "pinocchio" if _has_pinocchio() else "pybullet"
        elif backend == "pinocchio" and not _has_pinocchio():
            raise ImportError("URDFArm: backend 'pinocchio' needs pinocchio; install it with `pip install pin`.")
        if not math.isfinite(gravity):
            raise ValueError(f"URDFArm: expected a finite gravity in m/s^2, got {gravity}.")
        self.urdf_path = _check_urdf(urdf_path, "URDFArm")
        self.backend, self.gravity_acceleration = backend, float(gravity)
        self._joints = _read_joints(self.urdf_path, "URDFArm")
        self.n_dof = len(self._joints.names)
        self.joint_names = self._joints.names
        f64 = lambda v: torch.tensor(v, dtype=torch.float64)  # noqa: E731
        self.position_limits = torch.stack([f64(self._joints.lower), f64(self._joints.upper)])
        self.velocity_limits, self.effort_limits = f64(self._joints.velocity), f64(self._joints.effort)
        self.urdf_damping, self.urdf_friction = f64(self._joints.damping), f64(self._joints.friction)
        self._impl = None  # the backend's model (or PyBullet client), built on first use and never pickled

    def extra_repr(self) -> str:
        return f"{self.urdf_path.name!r}, n_dof={self.n_dof}, backend={self.backend!r}, gravity={self.gravity_acceleration}"

    # --------------------------------------------------------------- backends
    def _backend(self):
        if self._impl is None:
            self._impl = self._make_pinocchio() if self.backend == "pinocchio" else self._make_pybullet()
        return self._impl

    def _make_pinocchio(self):
        import pinocchio as pin

        model = pin.buildModelFromUrdf(str(self.urdf_path))
        model.gravity.linear = np.array([0.0, 0.0, -self.gravity_acceleration])
        if model.nq != self.n_dof or model.nv != self.n_dof:
            raise ValueError(
                f"URDFArm: expected pinocchio to find {self.n_dof} revolute joints in {self.urdf_path}, got "
                f"nq={model.nq}, nv={model.nv}."
            )
        missing = [name for name in self.joint_names if not model.existJointName(name)]
        if missing:
            raise ValueError(f"URDFArm: expected pinocchio's model to have PyBullet's joints, missing {missing}.")
        # pinocchio's and PyBullet's joint orders agree on a chain but may differ on a tree: map by name.
        perm = np.array([model.joints[model.getJointId(name)].idx_v for name in self.joint_names])
        return pin, model, model.createData(), perm

    def _make_pybullet(self):
        cid = p.connect(p.DIRECT)
        p.setGravity(0, 0, -self.gravity_acceleration, physicsClientId=cid)
        return cid, _load_body(cid, self.urdf_path)

    def close(self) -> None:
        """Release the PyBullet client of the ``pybullet`` backend (rebuilt on the next call; a no-op otherwise)."""
        if self.backend == "pybullet" and self._impl is not None:
            try:
                p.disconnect(physicsClientId=self._impl[0])
            except p.error:  # already gone
                pass
        self._impl = None

    def __del__(self):
        try:
            self.close()
        except Exception:  # interpreter shutdown
            pass

    def __getstate__(self):
        state = super().__getstate__()
        state["_impl"] = None  # a copy (deepcopy, pickling for worker processes) builds its own
        return state

    # ------------------------------------------------------------------ terms
    def terms(self, q: torch.Tensor, qdot: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        n = self.n_dof
        if q.shape[-1:] != (n,) or qdot.shape != q.shape:
            raise ValueError(
                f"URDFArm: expected q and qdot of shape [*B, {n}], got {tuple(q.shape)} and {tuple(qdot.shape)}."
            )
        qs = q.detach().reshape(-1, n).to("cpu", torch.float64).numpy()
        vs = qdot.detach().reshape(-1, n).to("cpu", torch.float64).numpy()
        if self.backend == "pinocchio":
            D, C, G = self._terms_pinocchio(qs, vs)
        else:
            D, C, G = self._terms_pybullet(qs, vs)
        out = lambda a, shape: torch.from_numpy(a).reshape(shape).to(device=q.device, dtype=q.dtype)  # noqa: E731
        batch = q.shape[:-1]
        return out(D, (*batch, n, n)), out(C, (*batch, n, n)), out(G, (*batch, n))

    def _terms_pinocchio(self, qs, vs):
        pin, model, data, perm = self._backend()
        identity = bool((perm == np.arange(self.n_dof)).all())
        if not identity:  # to pinocchio's order
            qs_p, vs_p = np.empty_like(qs), np.empty_like(vs)
            qs_p[:, perm], vs_p[:, perm] = qs, vs
            qs, vs = qs_p, vs_p
        m, n = qs.shape
        D, C, G = np.empty((m, n, n)), np.empty((m, n, n)), np.empty((m, n))
        crba, coriolis, gravity = pin.crba, pin.computeCoriolisMatrix, pin.computeGeneralizedGravity
        for i in range(m):
            D[i] = crba(model, data, qs[i])
            C[i] = coriolis(model, data, qs[i], vs[i])
            G[i] = gravity(model, data, qs[i])
        upper = np.triu(D)  # older pinocchio versions fill only the upper triangle
        D = upper + np.triu(upper, 1).transpose(0, 2, 1)
        if not identity:
            D, C, G = D[:, perm][:, :, perm], C[:, perm][:, :, perm], G[:, perm]
        return D, C, G

    def _terms_pybullet(self, qs, vs):
        cid, body = self._backend()
        mass, inverse = p.calculateMassMatrix, p.calculateInverseDynamics
        m, n = qs.shape
        D, C, G = np.empty((m, n, n)), np.empty((m, n, n)), np.empty((m, n))
        zeros, eye = [0.0] * n, np.eye(n)
        for i, (qi, vi) in enumerate(zip(qs.tolist(), vs)):
            D[i] = mass(body, qi, physicsClientId=cid)
            G[i] = inverse(body, qi, zeros, zeros, physicsClientId=cid)
            for j in range(n):  # polarisation: C e_j = (c(v + e_j) - c(v - e_j)) / 4, G cancels
                plus = inverse(body, qi, (vi + eye[j]).tolist(), zeros, physicsClientId=cid)
                minus = inverse(body, qi, (vi - eye[j]).tolist(), zeros, physicsClientId=cid)
                C[i, :, j] = np.subtract(plus, minus) * 0.25
        return D, C, G


# ------------------------------------------------------------------------------------------ trajectories
def iiwa_trajectory(name: str = "sine", **overrides) -> Trajectory:
    r"""References for the iiwa's 7 joints (rad), inside its joint, velocity and torque limits.

    * ``sine`` (10 s): every joint oscillates about :data:`IIWA_NOMINAL` ``(0, 0.5, 0, -1.2, 0, 0.6, 0)``, the elbow
      and wrist bent (away from the singularities at joint 2, 4 or 6 = 0), with amplitudes 0.2-0.4 rad and
      frequencies 0.5-1.5 rad/s: at most 0.5 rad/s. The computed torque along it (the oracle's
      :math:`D \ddot q_d + C \dot q_d + G`) peaks at 13.5% of the URDF's 300 N m limit (joint 2, gravity-dominated).
      Keyword overrides: any :class:`~llearn_torchrl.envs.SineTrajectory` argument (e.g. ``duration=2.0``).
    * ``quintic`` (5 s): rest-to-rest from :data:`IIWA_NOMINAL` by ``(0.6, 0.3, -0.5, 0.4, 0.6, -0.3, 0.8)`` rad in
      3 s, then held (overrides: any :class:`~llearn_torchrl.envs.QuinticTrajectory` argument).

    Examples:
        >>> import torch
        >>> q, qd, qdd = iiwa_trajectory("sine")(torch.zeros(1, 1))
        >>> q
        tensor([[ 0.0000,  0.5000,  0.0000, -1.2000,  0.0000,  0.6000,  0.0000]])
    """
    if name == "sine":
        kwargs = {
            "amplitude": [0.4, 0.25, 0.4, 0.3, 0.4, 0.3, 0.4], "frequency": [0.5, 0.7, 0.9, 1.1, 1.3, 1.5, 1.0],
            "offset": list(IIWA_NOMINAL), "duration": 10.0,
        }
        return SineTrajectory(**{**kwargs, **overrides})
    if name == "quintic":
        goal = np.add(IIWA_NOMINAL, [0.6, 0.3, -0.5, 0.4, 0.6, -0.3, 0.8]).tolist()
        kwargs = {"start": list(IIWA_NOMINAL), "goal": goal, "move_time": 3.0, "duration": 5.0}
        return QuinticTrajectory(**{**kwargs, **overrides})
    raise ValueError(f"Unknown iiwa trajectory {name!r}: expected one of {list(IIWA_TRAJECTORIES)}.")


# ------------------------------------------------------------------------------------------- environment
class URDFArmEnv(PyBulletClients, TrackingEnvBase):
    r"""Joint-torque tracking of a fixed-base URDF manipulator in PyBullet (DIRECT, one client per batch element).

    The action is the joint torque vector :math:`u` (N m, PyBullet's order of the revolute joints, see
    :attr:`joint_names`), clipped to ``torque_limit`` and held over the ``control_dt / sim_dt`` PyBullet steps of
    a control step (``TORQUE_CONTROL``, re-sent before every PyBullet step since PyBullet forgets it after each);
    ``u_applied`` is the clipped torque. ``q`` and ``qdot`` are the joint angles and rates from ``getJointStates``.

    The simulation is the rigid-body model of :meth:`oracle` plus what the options add:

    * PyBullet's default velocity motors, which would otherwise hold every joint, are switched off (their maximum
      force set to 0), and so is PyBullet's default link damping (``linearDamping`` = ``angularDamping`` = 0).
    * ``joint_damping`` :math:`b` adds the viscous torque :math:`-b \dot q` (PyBullet's ``jointDamping``, which
      replaces the URDF's ``<dynamics damping>``; ``None`` keeps the URDF's). PyBullet integrates it explicitly, so it
      is unstable once :math:`b\,\Delta t_{sim} / \lambda_{min}(D) \ge 2`: the iiwa's URDF value 0.5 diverges on its
      light wrist joint at 240 Hz, and the constructor raises for such a setting (checked at ``q_ref(0)``).
    * ``joint_friction`` :math:`f` is a Coulomb-like friction: PyBullet's standard velocity motor with target
      velocity 0 and maximum force :math:`f`, solved implicitly by the constraint solver, so it holds a joint whose
      net torque stays below :math:`f` (stiction) and opposes sliding with :math:`f`. Off by default.
    * Joint position limits of the URDF are enforced by PyBullet (stiff limit constraints); there is no ground plane
      and no self-collision.

    A manipulator should start on its reference: every episode starts at rest at ``q_ref(0)`` (plus Gaussian
    ``initial_noise`` if given, clipped to the joint limits).

    Args:
        urdf_path: a fixed-base URDF with revolute (and fixed) joints only; its inertias are used as written
            (``URDF_USE_INERTIA_FROM_FILE``).
        trajectory: the reference, one coordinate per revolute joint (e.g. :func:`iiwa_trajectory`).
        batch_size: number of arms, each in its own PyBullet client (they run sequentially).
        sim_dt, control_dt: PyBullet and control periods in s; ``control_dt`` must be a multiple of ``sim_dt``.
        torque_limit: ``|u|`` limit in N m, a scalar or one per joint; default: the URDF's effort limits.
        joint_damping: viscous damping in N m s/rad, scalar or per joint, or ``None`` for the URDF's values.
        joint_friction: Coulomb friction in N m, scalar or per joint.
        gravity: magnitude in m/s^2 along the world's ``-z``.
        initial_noise: ``(q, qdot)`` standard deviations (rad, rad/s) of the initial state about ``(q_ref(0), 0)``.
        check_limits: raise if the reference leaves the URDF's position or velocity limits (sampled at
            ``control_dt``).
        **kwargs: forwarded to :class:`~llearn_torchrl.envs.TrackingEnvBase` (reward settings, sensor noise, ...).
            ``max_velocity`` (a rate that ends the episode as diverged) defaults to twice the URDF's largest velocity
            limit (20 rad/s on the iiwa; 50 rad/s if the URDF gives none), below PyBullet's 100 rad/s joint-rate
            clamp, which would otherwise hide a divergence.

    Attributes:
        joint_names: the revolute joints, in the order of ``q`` and of the action (also ``coordinate_names``).
        position_limits, velocity_limits: the URDF's, as in :class:`URDFArm`.
        joint_damping, joint_friction: the per-joint values simulated.
        substeps: PyBullet steps per control step.

    Examples:
        >>> from torchrl.envs.utils import check_env_specs
        >>> env = URDFArmEnv(iiwa_urdf_path(), iiwa_trajectory("sine"), batch_size=2)
        >>> check_env_specs(env)
        >>> arm = env.oracle()
        >>> hold = lambda td: td.set("action", arm.gravity(td["q"]))  # gravity compensation
        >>> env.rollout(3, hold)["next", "q"].shape
        torch.Size([2, 3, 7])
        >>> arm.joint_names == env.joint_names, env.action_high[1].item()
        (True, 300.0)
        >>> env.close()
    """

    host_simulation = True  # PyBullet: the state stays on the CPU, observations move to ``device``

    def __init__(
        self,
        urdf_path: str | Path,
        trajectory: Trajectory,
        *,
        batch_size: int | Sequence[int] = (),
        sim_dt: float = 1 / 240,
        control_dt: float = 1 / 48,
        torque_limit: float | Sequence[float] | None = None,
        joint_damping: float | Sequence[float] | None = 0.0,
        joint_friction: float | Sequence[float] = 0.0,
        gravity: float = 9.81,
        initial_noise: tuple[float, float] = (0.0, 0.0),
        check_limits: bool = True,
        **kwargs,
    ) -> None:
        self.urdf_path = _check_urdf(urdf_path, "URDFArmEnv")
        joints = _read_joints(self.urdf_path, "URDFArmEnv")
        n = len(joints.names)
        if not isinstance(trajectory, Trajectory):
            raise TypeError(f"URDFArmEnv: expected a Trajectory, got {type(trajectory).__name__}.")
        if trajectory.n_dof != n:
            raise ValueError(
                f"URDFArmEnv: expected a trajectory of {n} coordinates (the revolute joints {list(joints.names)}), "
                f"got {trajectory.n_dof}."
            )
        substeps = control_dt / sim_dt if sim_dt > 0 else 0.0
        if abs(substeps - round(substeps)) > 1e-6 or round(substeps) < 1:
            raise ValueError(
                f"URDFArmEnv: expected control_dt to be a positive multiple of sim_dt, got control_dt={control_dt}, "
                f"sim_dt={sim_dt}."
            )
        if torque_limit is None:
            if not all(e > 0 for e in joints.effort):
                raise ValueError(
                    f"URDFArmEnv: expected positive effort limits in {self.urdf_path} (or a torque_limit), got "
                    f"{list(joints.effort)}."
                )
            torque_limit = joints.effort
        limit = torch.tensor(_per_joint(torque_limit, n, "torque_limit", allow_zero=False), dtype=torch.float64)
        damping = _per_joint(joints.damping if joint_damping is None else joint_damping, n, "joint_damping", allow_zero=True)
        friction = _per_joint(joint_friction, n, "joint_friction", allow_zero=True)
        if not math.isfinite(gravity):
            raise ValueError(f"URDFArmEnv: expected a finite gravity in m/s^2, got {gravity}.")
        sq, sqd = (float(s) for s in initial_noise)
        if not (sq >= 0 and sqd >= 0):
            raise ValueError(f"initial_noise: expected non-negative (q, qdot) standard deviations, got {initial_noise}.")
        self.trajectory_name = type(trajectory).__name__
        # PyBullet clamps joint rates at 100 rad/s, which would hide a divergence from the base class's check.
        vmax = max(joints.velocity)
        kwargs.setdefault("max_velocity", min(2.0 * vmax, 90.0) if vmax > 0 else 50.0)
        super().__init__(trajectory, -limit, limit, control_dt=control_dt, batch_size=batch_size, **kwargs)
        self.joint_names = self.coordinate_names = joints.names
        self._joints = joints
        f64 = lambda v: torch.tensor(v, dtype=torch.float64)  # noqa: E731
        self.position_limits = torch.stack([f64(joints.lower), f64(joints.upper)])
        self.velocity_limits = f64(joints.velocity)
        self.sim_dt, self.substeps, self.gravity_acceleration = float(sim_dt), int(round(substeps)), float(gravity)
        self.joint_damping, self.joint_friction = tuple(damping), tuple(friction)
        self.initial_noise = (sq, sqd)
        if check_limits:
            self._check_reference()
        self._n = max(1, self.batch_size.numel())
        self._connect(self._n, self._load)
        try:
            self._check_damping()
        except Exception:
            self._disconnect()
            raise

    def _load(self, cid: int) -> int:
        p.setGravity(0, 0, -self.gravity_acceleration, physicsClientId=cid)
        p.setTimeStep(self.sim_dt, physicsClientId=cid)
        body = _load_body(cid, self.urdf_path)
        joints = self._joints
        if p.getNumJoints(body, physicsClientId=cid) != joints.num_joints:
            raise ValueError(f"URDFArmEnv: {self.urdf_path} changed while loading (joint count differs).")
        damping = dict(zip(joints.indices, self.joint_damping))
        for link in range(-1, joints.num_joints):
            p.changeDynamics(
                body, link, linearDamping=0.0, angularDamping=0.0, jointDamping=damping.get(link, 0.0),
                physicsClientId=cid,
            )
        # Velocity motors: off (force 0), or the Coulomb friction (target 0, max force f).
        p.setJointMotorControlArray(
            body, list(joints.indices), p.VELOCITY_CONTROL, targetVelocities=[0.0] * self.n_dof,
            forces=list(self.joint_friction), physicsClientId=cid,
        )
        return body

    def _check_reference(self) -> None:
        batch = tuple(self.trajectory.batch_shape)
        t = torch.arange(self.horizon + 1, dtype=torch.float64) * self.control_dt
        t = t.reshape(-1, *([1] * len(batch)), 1).expand(-1, *batch, 1)  # [T, *B, 1]: one reference per system
        q, qd, _ = (x.reshape(-1, self.n_dof) for x in self.trajectory(t))
        lower, upper = self.position_limits
        limited = lower <= upper
        out = limited & ((q < lower) | (q > upper)).any(0)
        if out.any():
            j = int(out.nonzero()[0])
            raise ValueError(
                f"URDFArmEnv: expected the reference inside the URDF's position limits, got joint {self.joint_names[j]!r} "
                f"in [{q[:, j].min():.3f}, {q[:, j].max():.3f}] rad, limits [{lower[j]:.3f}, {upper[j]:.3f}] "
                "(pass check_limits=False to skip this check)."
            )
        vmax = self.velocity_limits
        fast = (vmax > 0) & (qd.abs().amax(0) > vmax)
        if fast.any():
            j = int(fast.nonzero()[0])
            raise ValueError(
                f"URDFArmEnv: expected the reference within the URDF's velocity limits, got joint {self.joint_names[j]!r} "
                f"at {qd[:, j].abs().max():.3f} rad/s, limit {vmax[j]:.3f} (pass check_limits=False to skip this check)."
            )

    def _check_damping(self) -> None:
        b = np.asarray(self.joint_damping)
        if not (b > 0).any():
            return
        start = self.trajectory(torch.zeros((*self.trajectory.batch_shape, 1), dtype=torch.float64))[0]
        q0 = start.reshape(-1, self.n_dof)[0].tolist()
        D = np.array(p.calculateMassMatrix(self._bodies[0], q0, physicsClientId=self._clients[0]))
        r = np.sqrt(b)
        rate = float(np.linalg.eigvalsh(r[:, None] * np.linalg.inv(D) * r[None, :]).max()) * self.sim_dt
        if rate >= 2.0:
            raise ValueError(
                f"URDFArmEnv: joint_damping {self.joint_damping} is unstable at sim_dt={self.sim_dt:g} s (PyBullet "
                f"integrates damping explicitly): expected max eig(sim_dt D^-1 B) < 2 at q_ref(0), got {rate:.2f}. Use "
                "a smaller damping or sim_dt."
            )

    # -------------------------------------------------------------------- model
    def oracle(self, backend: str = "auto") -> URDFArm:
        """The matching :class:`URDFArm` (same URDF, joint order and gravity): the true ``D``, ``C``, ``G``."""
        return URDFArm(self.urdf_path, backend=backend, gravity=self.gravity_acceleration)

    # -------------------------------------------------------------------- state
    def _initial_state(self, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        q0, qdot0 = super()._initial_state(mask)  # at rest at each system's reference start
        sq, sqd = self.initial_noise
        if sq > 0:
            q0 = q0 + sq * torch.randn(q0.shape, generator=self._rng, dtype=q0.dtype)
            lower, upper = self.position_limits
            limited = lower <= upper
            q0 = torch.where(limited, torch.minimum(torch.maximum(q0, lower), upper), q0)
        if sqd > 0:
            qdot0 = qdot0 + sqd * torch.randn(qdot0.shape, generator=self._rng, dtype=q0.dtype)
        return q0, qdot0

    def _on_reset(self, mask: torch.Tensor) -> None:
        q, qd = self._q.view(-1, self.n_dof), self._qdot.view(-1, self.n_dof)
        indices = self._joints.indices
        for i in mask.reshape(-1).nonzero().flatten().tolist():
            cid, body = self._clients[i], self._bodies[i]
            for j, qj, vj in zip(indices, q[i].tolist(), qd[i].tolist()):
                p.resetJointState(body, j, qj, vj, physicsClientId=cid)

    def _simulate(self, u: torch.Tensor) -> None:
        n, indices = self.n_dof, list(self._joints.indices)
        control, step, states, torque = p.setJointMotorControlArray, p.stepSimulation, p.getJointStates, p.TORQUE_CONTROL
        rows = []
        for i, ui in enumerate(u.reshape(-1, n).tolist()):
            cid, body = self._clients[i], self._bodies[i]
            for _ in range(self.substeps):
                control(body, indices, torque, forces=ui, physicsClientId=cid)
                step(physicsClientId=cid)
            js = states(body, indices, physicsClientId=cid)
            rows.append([s[0] for s in js] + [s[1] for s in js])
        out = torch.tensor(rows, dtype=self.dtype)
        self._q.view(-1, n).copy_(out[:, :n])
        self._qdot.view(-1, n).copy_(out[:, n:])


__all__ = [
    "IIWA_NOMINAL", "IIWA_TRAJECTORIES", "URDF_BACKENDS", "URDFArm", "URDFArmEnv", "iiwa_trajectory", "iiwa_urdf_path",
]
