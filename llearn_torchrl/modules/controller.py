r"""The Lyapunov tracking controller of Section III-C (Proposition 2), as a TorchRL policy module.

With the tracking error :math:`\tilde q = q_d - q`, eq. (16) defines the reference velocity and the sliding variable

.. math::

    \dot q_r = \dot q_d + \Lambda \tilde q, \qquad s = \dot q_r - \dot q ,

and the control law is eq. (19),

.. math::

    u = \hat D(q) \ddot q_r + \hat C(q, \dot q) \dot q_r + \hat G(q) + \hat d + H s ,

where :math:`\hat d` compensates the model error with the leaky integral law of eqs. (17) and (20),
:math:`\dot{\hat d} = -\alpha(t) \hat d + A^{-1} s`, :math:`\alpha(t)` decreasing.

What the Lyapunov function of eq. (18) certifies, and under which conditions. Write the plant as the model plus a
residual, :math:`\hat D \ddot q + \hat C \dot q + \hat G + d = u` (eq. 6), take :math:`d` constant, and let
:math:`z = \hat d - d`. With :math:`\dot{\hat D} - 2 \hat C` skew-symmetric (true of the DeLaN's Christoffel
:math:`\hat C`) and no actuator saturation, :math:`V = \tfrac12 s^\top \hat D s + \tfrac12 z^\top A z` has, in
continuous time,

.. math::

    \dot V = -s^\top H s - \alpha z^\top A z - \alpha z^\top A d
           \le -\lambda_{min}(H) \lVert s \rVert^2 - \tfrac{\alpha}{2} z^\top A z + \tfrac{\alpha}{2} d^\top A d .

The leakage acts on :math:`\hat d` (the implementable law: :math:`d` is unknown), so :math:`\dot V` is not
sign-definite. What holds is ultimate boundedness: :math:`V` decreases whenever
:math:`\lambda_{min}(H) \lVert s \rVert^2 + \tfrac{\alpha}{2} z^\top A z > \tfrac{\alpha}{2} d^\top A d`,
so :math:`(s, z)` enters and stays in a set that shrinks with :math:`\alpha`, and only with :math:`\alpha = 0` does
:math:`\dot V = -s^\top H s \le 0` (the paper's statement) hold. It is a statement about the model plus a constant
residual, in continuous time: a state-dependent residual, sampling at ``control_dt`` and saturation are outside it.
:func:`~llearn_torchrl.stability.stability_report` measures :math:`V` along the real closed loop instead.

:math:`\alpha(t)` runs in *episode* time (``time`` restarts at every reset), so the leakage decays over the early
part of every episode and restarts with it; the paper describes it decaying over the early phase of operation.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn
from torchrl.data import Composite, Unbounded
from torchrl.envs import Compose, EnvBase, InitTracker, TensorDictPrimer, TransformedEnv

from llearn_torchrl.systems import LagrangianSystem

_STATE_KEYS = ("q", "qdot", "q_ref", "qdot_ref", "qddot_ref")


def _gain_matrix(value, n: int, name: str) -> torch.Tensor:
    """A scalar, a diagonal (n values) or a full n x n gain, checked symmetric positive definite."""
    g = torch.as_tensor(value, dtype=torch.float64)
    if g.ndim == 0 or g.numel() == 1:
        g = g.reshape(()) * torch.eye(n, dtype=torch.float64)
    elif g.ndim == 1:
        if g.numel() != n:
            raise ValueError(f"gain {name}: expected a scalar, {n} diagonal values or an {n}x{n} matrix, got {g.numel()} values.")
        g = torch.diag(g)
    if g.shape != (n, n):
        raise ValueError(f"gain {name}: expected an {n}x{n} matrix, got shape {tuple(g.shape)}.")
    if not torch.isfinite(g).all() or not torch.allclose(g, g.T) or torch.linalg.eigvalsh(g).min() <= 0:
        raise ValueError(f"gain {name}: must be symmetric positive definite (the paper requires {name} > 0), got {g.tolist()}.")
    return g.to(torch.float32)


class LyapunovController(TensorDictModuleBase):
    r"""Computed-torque tracking with sliding variable and integral compensation, eq. (19).

    Reads ``q``, ``qdot``, ``q_ref``, ``qdot_ref``, ``qddot_ref`` (and ``time``, ``d_hat``, ``is_init`` when the
    integral term is on); writes ``action`` and ``("next", "d_hat")``. The integral state :math:`\hat d` is carried in
    the tensordict like a recurrent state: wrap the environment with :meth:`wrap_env` (an ``InitTracker`` plus the
    primer of :meth:`make_tensordict_primer`), and it resets at every episode start, inside collectors and batched
    environments alike.

    Args:
        model: any :class:`~llearn_torchrl.systems.LagrangianSystem` — the learned
            :class:`~llearn_torchrl.models.DeLaN`, or the true plant for the oracle — or any module with
            ``n_dof`` and ``tracking_force(q, qdot, qdot_r, qddot_r)`` (the ablations' black-box and model-free models).
        Lambda: :math:`\Lambda \succ 0` of eq. (16) (scalar, diagonal or matrix).
        H: :math:`H \succ 0` of eq. (19).
        A: :math:`A \succ 0` of eq. (17); ``None`` switches the integral compensation off.
        alpha: ``(alpha_0, alpha_end, tau)``: the leakage :math:`\alpha(t) = \alpha_{end} + (\alpha_0 - \alpha_{end})
            e^{-t/\tau}` of eq. (20), positive and monotonically decreasing in the episode time ``t`` (reset with
            every episode).
        control_dt: the control period, used to integrate :math:`\hat d`.
        action_low, action_high: actuator limits; the output is clipped to them.

    Examples:
        >>> import torch
        >>> from llearn_torchrl.envs import Arm2DOFEnv, TwoLinkArm
        >>> env = Arm2DOFEnv("quintic")
        >>> controller = LyapunovController(TwoLinkArm(), Lambda=20.0, H=5.0, action_low=-30.0, action_high=30.0)
        >>> rollout = env.rollout(480, controller)
        >>> (rollout["next", "q"][-1] - rollout["next", "q_ref"][-1]).abs().max() < 1e-3
        tensor(True)
    """

    def __init__(
        self,
        model: LagrangianSystem,
        Lambda: float | Sequence = 20.0,
        H: float | Sequence = 5.0,
        A: float | Sequence | None = None,
        *,
        alpha: tuple[float, float, float] = (5.0, 0.1, 1.0),
        control_dt: float = 1 / 48,
        action_low: float | Sequence[float] = -math.inf,
        action_high: float | Sequence[float] = math.inf,
    ) -> None:
        super().__init__()
        n = model.n_dof
        self.model, self.n_dof, self.control_dt = model, n, float(control_dt)
        self.register_buffer("Lambda", _gain_matrix(Lambda, n, "Lambda"))
        self.register_buffer("H", _gain_matrix(H, n, "H"))
        self.use_integral = A is not None
        self.register_buffer("A_inv", torch.linalg.inv(_gain_matrix(A, n, "A")) if A is not None else torch.zeros(n, n))
        self.register_buffer("A", _gain_matrix(A, n, "A") if A is not None else torch.zeros(n, n))
        alpha0, alpha_end, tau = (float(a) for a in alpha)
        if not (alpha0 >= alpha_end > 0 and tau > 0):
            raise ValueError(f"alpha: expected alpha_0 >= alpha_end > 0 and tau > 0, got {alpha}.")
        self.alpha = (alpha0, alpha_end, tau)
        self.register_buffer("action_low", torch.as_tensor(action_low, dtype=torch.float32).expand(n).clone())
        self.register_buffer("action_high", torch.as_tensor(action_high, dtype=torch.float32).expand(n).clone())
        self.in_keys = [*_STATE_KEYS, *(["time", "d_hat", "is_init"] if self.use_integral else [])]
        self.out_keys = ["action", ("next", "d_hat")] if self.use_integral else ["action"]

    # ----------------------------------------------------------- gains
    def set_gains(self, Lambda=None, H=None, A=None) -> None:
        """Replace some of the gains in place (each checked as at construction); the others are kept.

        ``A`` can be changed only when the integral term is on (whether it is on fixes the tensordict keys).
        """
        n = self.n_dof
        if Lambda is not None:
            self.Lambda.copy_(_gain_matrix(Lambda, n, "Lambda"))
        if H is not None:
            self.H.copy_(_gain_matrix(H, n, "H"))
        if A is not None:
            if not self.use_integral:
                raise ValueError("set_gains: this controller has no integral term (A=None at construction); cannot set A.")
            self.A.copy_(_gain_matrix(A, n, "A"))
            self.A_inv.copy_(torch.linalg.inv(self.A))

    def gains(self) -> dict:
        """The constructor's arguments as plain lists: ``LyapunovController(model, **controller.gains())`` copies it."""
        return {
            "Lambda": self.Lambda.tolist(), "H": self.H.tolist(), "A": self.A.tolist() if self.use_integral else None,
            "alpha": list(self.alpha), "control_dt": self.control_dt,
            "action_low": self.action_low.tolist(), "action_high": self.action_high.tolist(),
        }

    # ----------------------------------------------------------- the law
    def control(self, q, qdot, q_ref, qdot_ref, qddot_ref, d_hat=None) -> tuple[torch.Tensor, torch.Tensor]:
        """Eq. (19) on plain tensors: returns the clipped generalised force ``u`` and the sliding variable ``s``."""
        u, s = self._law(q, qdot, q_ref, qdot_ref, qddot_ref, d_hat)
        # one host sync per step: the sum of finite forces is finite, a NaN or Inf anywhere makes it non-finite
        if not math.isfinite(float(u.sum())):
            raise FloatingPointError(
                "LyapunovController: the model produced a non-finite force from finite inputs; the learned model "
                "has diverged (check the training loss)."
            )
        return u, s

    def _law(self, q, qdot, q_ref, qdot_ref, qddot_ref, d_hat=None):
        """Eq. (19) without checks or host syncs, so it traces (``torch.export``, ``torch.compile``) in one graph."""
        lam = self.Lambda.to(q.dtype)
        qdot_r = qdot_ref + (q_ref - q) @ lam.T
        s = qdot_r - qdot
        qddot_r = qddot_ref + (qdot_ref - qdot) @ lam.T
        u = self.model.tracking_force(q, qdot, qdot_r, qddot_r) + s @ self.H.to(q.dtype).T
        if d_hat is not None:
            u = u + d_hat
        return torch.clamp(u, self.action_low.to(u.dtype), self.action_high.to(u.dtype)), s

    def leakage(self, time: torch.Tensor) -> torch.Tensor:
        r""":math:`\alpha(t)` of eq. (20)."""
        a0, a_end, tau = self.alpha
        # alpha/scalar forms: a float32 tensor times a Python float costs an extra conversion op in torch
        return torch.add(torch.full_like(time, a_end), torch.exp(torch.mul(time, -1.0 / tau)), alpha=a0 - a_end)

    def integral_update(self, d_hat: torch.Tensor, s: torch.Tensor, time: torch.Tensor) -> torch.Tensor:
        r"""One explicit Euler step of eq. (20): :math:`\hat d + \Delta t\,(-\alpha(t) \hat d + A^{-1} s)`."""
        rate = torch.addcmul(s @ self.A_inv.to(s.dtype).T, self.leakage(time), d_hat, value=-1.0)
        return torch.add(d_hat, rate, alpha=self.control_dt)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        inputs = self._read(tensordict)
        if not self.use_integral:
            u, _ = self.control(*inputs)
            tensordict.set("action", u)
            return tensordict
        if "d_hat" not in tensordict.keys():
            raise KeyError(
                "LyapunovController: the integral term is on (A is set) but the tensordict has no 'd_hat'. Wrap the "
                "environment with controller.wrap_env(env) so the state is primed and carried between steps."
            )
        d_hat = tensordict.get("d_hat")
        is_init = tensordict.get("is_init", None)
        if is_init is not None:
            d_hat = d_hat.masked_fill(is_init, 0.0)
        u, s = self.control(*inputs, d_hat=d_hat)
        tensordict.set("action", u)
        tensordict.set(("next", "d_hat"), self.integral_update(d_hat, s, tensordict.get("time")))
        return tensordict

    def deployable(self) -> ControllerStep:
        """The control step as a plain-tensor :class:`ControllerStep`, ready for ``torch.compile`` or ``torch.export``."""
        return ControllerStep(self)

    def _read(self, tensordict: TensorDictBase) -> list[torch.Tensor]:
        values = []
        for key in _STATE_KEYS:
            value = tensordict.get(key, None)
            if value is None:
                raise KeyError(f"LyapunovController: missing input {key!r}; expected keys {list(_STATE_KEYS)}.")
            if not value.dtype.is_floating_point:
                raise TypeError(f"LyapunovController: {key!r} must be a floating-point tensor, got {value.dtype}.")
            if value.shape[-1] != self.n_dof:
                raise ValueError(
                    f"LyapunovController: {key!r} must have {self.n_dof} coordinates in its last dimension, got shape "
                    f"{tuple(value.shape)}."
                )
            values.append(value)
        # one finiteness check for all inputs (a step of a 1 kHz loop); the per-key search only runs on failure
        if not math.isfinite(float(sum(v.sum() for v in values))):
            bad = next((k for k, v in zip(_STATE_KEYS, values) if not torch.isfinite(v).all()), None)
            if bad is not None:  # None: finite values whose sum overflowed
                raise ValueError(f"LyapunovController: {bad!r} contains NaN or Inf; refusing to compute a force from it.")
        return values

    # --------------------------------------------------- recurrent state
    def make_tensordict_primer(self) -> TensorDictPrimer:
        """Primer that registers ``d_hat`` (zeros at reset) in the environment's specs."""
        return TensorDictPrimer(Composite(d_hat=Unbounded(shape=(self.n_dof,))), reset_key="_reset", expand_specs=True)

    def wrap_env(self, env: EnvBase) -> TransformedEnv:
        """``env`` with an ``InitTracker`` and the ``d_hat`` primer (a no-op wrap when the integral is off)."""
        if not self.use_integral:
            return env if isinstance(env, TransformedEnv) else TransformedEnv(env)
        return TransformedEnv(env, Compose(InitTracker(), self.make_tensordict_primer()))


class ControllerStep(nn.Module):
    r"""One step of a :class:`LyapunovController` on plain tensors, without autograd: what a robot runs.

    ``forward(q, qdot, q_ref, qdot_ref, qddot_ref, d_hat, time) -> (u, d_hat_next)``: eq. (19) and the eq. (20)
    update of :math:`\hat d` (``d_hat`` passes through unchanged when the integral term is off). No tensordict, no
    Python-side checks, no host synchronisation, so the whole step is one graph:

    * ``torch.compile(step)`` fuses it for a Python control loop;
    * ``torch.export.export(step, inputs)`` gives a graph that ``torch.export.save`` writes to a ``.pt2`` file,
      loadable without this package's Python classes (``torch.export.load(path).module()``), or that AOTInductor
      compiles for C++.

    Non-finite forces are the caller's to check (``torch.isfinite(u).all()``), since a deployed loop decides itself
    what to do then (hold, brake, hand over).

    Examples:
        >>> import torch
        >>> from llearn_torchrl.envs import TwoLinkArm
        >>> controller = LyapunovController(TwoLinkArm(), Lambda=20.0, H=5.0, A=0.01, action_low=-30, action_high=30)
        >>> step = controller.deployable()
        >>> inputs = (*torch.zeros(5, 1, 2), torch.zeros(1, 2), torch.zeros(1))
        >>> u, d_hat = step(*inputs)
        >>> exported = torch.export.export(step, inputs)
        >>> bool(torch.allclose(exported.module()(*inputs)[0], u))
        True
    """

    def __init__(self, controller: LyapunovController) -> None:
        super().__init__()
        self.controller = controller

    def forward(self, q, qdot, q_ref, qdot_ref, qddot_ref, d_hat, time):
        ctrl = self.controller
        with torch.no_grad():  # a deployed step needs no graph; the shared model stays trainable
            u, s = ctrl._law(q, qdot, q_ref, qdot_ref, qddot_ref, d_hat if ctrl.use_integral else None)
            return u, ctrl.integral_update(d_hat, s, time) if ctrl.use_integral else d_hat
