r"""Any dynamics model as a TorchRL world model: a batch-unlocked ``ModelBasedEnvBase`` on the tracking task.

:class:`LagrangianWorldModel` integrates a model's forward dynamics (eq. 4 solved for the acceleration),

.. math::

    \ddot q = \hat D(q)^{-1} \bigl(u - \hat C(q, \dot q)\,\dot q - \hat G(q)\bigr),

with the force held over each control step (``substeps`` RK4 steps, as the plant's simulator does, or semi-implicit
Euler ones, a quarter of the model evaluations).
The state carries the tracking reference: the reference now (``q_ref``, ``qdot_ref``, ``qddot_ref``), ``time`` and
a preview of the next ``horizon`` reference points (``reference_preview``), so the reward, minus the tracking
cost, is computed inside the model env and any TorchRL planner (``MPPIPlanner``, ``CEMPlanner``) can optimise it.
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs.model_based import ModelBasedEnvBase

_STATE = ("q", "qdot", "q_ref", "qdot_ref", "qddot_ref", "time", "reference_preview", "u_nominal")
_DONE = ("done", "terminated")


def taylor_preview(q_ref, qdot_ref, qddot_ref, control_dt: float, horizon: int) -> torch.Tensor:
    r"""The reference over the next ``horizon`` control steps extrapolated at constant acceleration.

    :math:`q_d(t + \tau) \approx q_d + \dot q_d \tau + \tfrac12 \ddot q_d \tau^2`, :math:`\tau = k\,\Delta t`,
    ``k = 1..horizon``: what the plant's observation tells of the future, no more than eq. (19) uses. Returns
    ``[*B, horizon, 3, n]`` (rows ``q_d, qdot_d, qddot_d``).

    Examples:
        >>> import torch
        >>> taylor_preview(torch.zeros(1), torch.ones(1), torch.zeros(1), 0.5, 2)[:, 0]
        tensor([[0.5000],
                [1.0000]])
    """
    tau = control_dt * torch.arange(1, horizon + 1, dtype=q_ref.dtype, device=q_ref.device).unsqueeze(-1)
    q, qd, qdd = (x.unsqueeze(-2) for x in (q_ref, qdot_ref, qddot_ref))
    rows = (q + qd * tau + 0.5 * qdd * tau**2, qd + qdd * tau, qdd.expand_as(qd + tau))
    return torch.stack(rows, -2)


class TrackingDynamics(TensorDictModuleBase):
    r"""The world model proper: one control step of the model and the tracking reward on it.

    Reads the state (``q``, ``qdot``, ``time``, ``reference_preview``, and ``q_ref``, ``qdot_ref``, ``qddot_ref``
    for the prior) and ``action``; writes the next state and ``reward``
    :math:`r = -(w_q \lVert q' - q_d' \rVert^2 + w_v \lVert \dot q' - \dot q_d' \rVert^2 + w_u \lVert a \rVert^2)`.
    The force is :math:`u = \mathrm{clip}(u_{prior} + u_{nom} + \sigma a)`: the action is a correction, in units of
    ``action_scale``, of a feedback ``prior`` evaluated at the step's start (zero without one) plus the state's
    nominal force ``u_nominal`` (held over the horizon), so a planner's zero-mean, unit-variance start samples forces
    of the task's size around a sensible law, and :class:`~llearn_torchrl.planning.MPPIPolicy` warm-starts each plan
    from the last one through ``u_nominal``.

    See :class:`LagrangianWorldModel` for the arguments.

    Examples:
        >>> import torch
        >>> from llearn_torchrl.envs import TwoLinkArm
        >>> step = TrackingDynamics(TwoLinkArm(), control_dt=0.02, action_low=-30, action_high=30, substeps=5)
        >>> q, qdot = step.integrate(torch.zeros(1, 2), torch.zeros(1, 2), torch.tensor([[5.0, 0.0]]))
        >>> bool(q[0, 0] > 0)  # a positive torque on the hanging arm's first joint turns it counter-clockwise
        True
    """

    in_keys = [*_STATE, "action"]
    out_keys = [*_STATE, "reward", *_DONE]

    def __init__(self, model, *, control_dt: float, action_low, action_high, substeps: int = 1, integrator: str = "rk4",
                 prior=None, action_scale=1.0, weights: Sequence[float] = (1.0, 0.0, 0.0),
                 max_velocity: float = 100.0) -> None:
        super().__init__()
        if integrator not in ("rk4", "euler"):
            raise ValueError(f"TrackingDynamics: unknown integrator {integrator!r}, expected 'rk4' or 'euler'.")
        self.model, self.prior, self.integrator = model, prior, integrator
        self.n_dof, self.control_dt, self.substeps = int(model.n_dof), float(control_dt), int(substeps)
        self.weights, self.max_velocity = tuple(float(w) for w in weights), float(max_velocity)
        n = self.n_dof
        self.register_buffer("action_low", torch.as_tensor(action_low, dtype=torch.float32).expand(n).clone())
        self.register_buffer("action_high", torch.as_tensor(action_high, dtype=torch.float32).expand(n).clone())
        self.register_buffer("action_scale", torch.as_tensor(action_scale, dtype=torch.float32).expand(n).clone())

    def force(self, state: TensorDictBase, action: torch.Tensor) -> torch.Tensor:
        """The generalised force ``clip(u_prior + u_nominal + action_scale * action)`` of ``action`` in ``state``."""
        u = torch.addcmul(state.get("u_nominal"), action, self.action_scale.to(action.dtype))
        if self.prior is not None:
            u = u + self.prior.control(*(state.get(k) for k in _STATE[:5]))[0]
        return torch.maximum(torch.minimum(u, self.action_high), self.action_low)

    def integrate(self, q: torch.Tensor, qdot: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``substeps`` steps of the model's ``forward_dynamics`` over one control period, ``u`` held: RK4, or
        semi-implicit Euler (``qdot += h qddot``, then ``q += h qdot``: one model evaluation a step, a quarter of
        RK4's, which is what a planner's thousands of imagined steps per control period can afford)."""
        h, f = self.control_dt / self.substeps, self.model.forward_dynamics
        for _ in range(self.substeps):
            if self.integrator == "euler":
                qdot = qdot + h * f(q, qdot, u)
                q = q + h * qdot
                continue
            k1q, k1v = qdot, f(q, qdot, u)
            k2q = qdot + 0.5 * h * k1v
            k2v = f(q + 0.5 * h * k1q, k2q, u)
            k3q = qdot + 0.5 * h * k2v
            k3v = f(q + 0.5 * h * k2q, k3q, u)
            k4q = qdot + h * k3v
            k4v = f(q + h * k3q, k4q, u)
            q = q + h / 6 * (k1q + 2 * k2q + 2 * k3q + k4q)
            qdot = qdot + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        return q, qdot

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action")
        q, qdot = self.integrate(tensordict.get("q"), tensordict.get("qdot"), self.force(tensordict, action))
        # a learned model can blow up off its data: keep the candidate finite (and costly) rather than NaN, which
        # would poison the planner's weighted mean
        finite = torch.isfinite(q).all(-1, keepdim=True) & torch.isfinite(qdot).all(-1, keepdim=True)
        q = torch.nan_to_num(q, nan=0.0, posinf=0.0, neginf=0.0)
        qdot = torch.nan_to_num(qdot, nan=0.0).clamp(-self.max_velocity, self.max_velocity)
        preview = tensordict.get("reference_preview")
        q_ref, qdot_ref, qddot_ref = preview[..., 0, :, :].unbind(-2)
        wq, wv, wu = self.weights
        cost = wq * (q - q_ref).pow(2).sum(-1, keepdim=True) + wv * (qdot - qdot_ref).pow(2).sum(-1, keepdim=True)
        cost = cost + wu * action.pow(2).sum(-1, keepdim=True)
        cost = torch.where(finite, cost, torch.full_like(cost, 1e6))
        terminated = torch.zeros_like(finite)
        tensordict.update({
            "q": q, "qdot": qdot, "q_ref": q_ref, "qdot_ref": qdot_ref, "qddot_ref": qddot_ref,
            "time": tensordict.get("time") + self.control_dt,
            # shift the preview by one step; the last point is held (a planner never looks past its horizon)
            "reference_preview": torch.cat([preview[..., 1:, :, :], preview[..., -1:, :, :]], -3),
            "u_nominal": tensordict.get("u_nominal"),
            "reward": -cost, "done": terminated, "terminated": terminated.clone(),
        })
        return tensordict


class LagrangianWorldModel(ModelBasedEnvBase):
    r"""A dynamics model as a batch-unlocked TorchRL environment of the tracking task: a world model to plan on.

    ``model`` is anything with ``n_dof`` and ``forward_dynamics(q, qdot, u)``: a
    :class:`~llearn_torchrl.systems.LagrangianSystem` (the learned :class:`~llearn_torchrl.models.DeLaN`, whose
    :math:`\hat D^{-1}(u - \hat C \dot q - \hat G)` it integrates, or a plant's true model in a test) or the
    black-box :class:`~llearn_torchrl.models.ForwardDynamicsMLP`. The observation keys are the plant's
    (:class:`~llearn_torchrl.envs.TrackingEnvBase`: ``q``, ``qdot``, ``q_ref``, ``qdot_ref``, ``qddot_ref``,
    ``time``) plus ``reference_preview`` (``[horizon, 3, n]``: the reference at the next ``horizon`` steps) and
    ``u_nominal`` (a force held over the plan); the action is the correction of :class:`TrackingDynamics`; the
    reward is minus the tracking cost. :meth:`reset`
    with a tensordict of a plant's observation starts there (batched: any batch size, e.g. a planner's candidates);
    without a ``reference_preview`` it extrapolates one (:func:`taylor_preview`).

    Args:
        model: the dynamics model.
        control_dt: the plant's control period (the force is held over it).
        action_low, action_high: the plant's force limits (scalar or one per coordinate).
        horizon: preview length in control steps (a planner's horizon must not exceed it).
        substeps: integration steps per control period (the arm's simulator takes 5 RK4 steps).
        integrator: ``"rk4"`` or ``"euler"`` (semi-implicit, one model evaluation a step: the planner's choice).
        prior: a controller with ``control(q, qdot, q_ref, qdot_ref, qddot_ref) -> (u, s)`` (a
            :class:`~llearn_torchrl.modules.LyapunovController`) whose force the action corrects; ``None``: none.
        action_scale: force per unit of action (scalar or per coordinate).
        weights: ``(w_q, w_v, w_u)`` of the tracking cost.
        batch_size: the default batch (``reset()`` without a tensordict); steps accept any batch.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.envs.utils import check_env_specs
        >>> from llearn_torchrl.envs import TwoLinkArm
        >>> env = LagrangianWorldModel(TwoLinkArm(), control_dt=1 / 48, action_low=-30, action_high=30,
        ...                            horizon=4, action_scale=3.0)
        >>> check_env_specs(env)
        >>> start = env.reset(TensorDict({"q": torch.zeros(5, 2), "qdot": torch.zeros(5, 2),
        ...                               "q_ref": torch.full((5, 2), 0.1)}, batch_size=[5]))
        >>> out = env.rollout(4, auto_reset=False, tensordict=start)
        >>> out["next", "reward"].shape, bool((out["next", "reward"] < 0).all())
        (torch.Size([5, 4, 1]), True)
    """

    def __init__(self, model, *, control_dt: float, action_low, action_high, horizon: int, substeps: int = 1,
                 integrator: str = "rk4", prior=None, action_scale=1.0, weights: Sequence[float] = (1.0, 0.0, 0.0),
                 max_velocity: float = 100.0,
                 batch_size: Sequence[int] = ()) -> None:
        if not hasattr(model, "forward_dynamics") or not hasattr(model, "n_dof"):
            raise TypeError(f"LagrangianWorldModel: expected a model with n_dof and forward_dynamics(q, qdot, u), got "
                            f"{type(model).__name__} (an inverse-only model such as InverseDynamicsMLP cannot roll "
                            "out; use ForwardDynamicsMLP).")
        if horizon < 1 or substeps < 1 or not control_dt > 0:
            raise ValueError(f"LagrangianWorldModel: expected horizon >= 1, substeps >= 1 and control_dt > 0, got "
                             f"{horizon}, {substeps}, {control_dt}.")
        if len(tuple(weights)) != 3 or min(weights) < 0:
            raise ValueError(f"LagrangianWorldModel: weights are (w_q, w_v, w_u) >= 0, got {list(weights)}.")
        dynamics = TrackingDynamics(model, control_dt=control_dt, action_low=action_low, action_high=action_high,
                                    substeps=substeps, integrator=integrator, prior=prior, action_scale=action_scale,
                                    weights=weights, max_velocity=max_velocity)
        super().__init__(dynamics, device="cpu", batch_size=torch.Size(batch_size))
        self.n_dof, self.control_dt, self.horizon = dynamics.n_dof, float(control_dt), int(horizon)
        b, n = self.batch_size, self.n_dof
        vec = lambda *shape: Unbounded(shape=(*b, *shape), dtype=torch.float32)  # noqa: E731
        self.observation_spec = Composite(q=vec(n), qdot=vec(n), q_ref=vec(n), qdot_ref=vec(n), qddot_ref=vec(n),
                                          time=vec(1), reference_preview=vec(horizon, 3, n), u_nominal=vec(n),
                                          shape=b)
        self.action_spec = vec(n)
        self.reward_spec = vec(1)
        flag = lambda: Categorical(2, shape=(*b, 1), dtype=torch.bool)  # noqa: E731
        self.done_spec = Composite(done=flag(), terminated=flag(), shape=b)

    @property
    def dynamics(self) -> TrackingDynamics:
        return self.world_model

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        """The given state (missing entries: at rest at 0, the reference and ``u_nominal`` 0, the preview
        extrapolated)."""
        batch = self.batch_size if tensordict is None else tensordict.batch_size
        given = {} if tensordict is None else {k: tensordict.get(k) for k in _STATE if k in tensordict.keys()}
        zeros = lambda d: torch.zeros((*batch, d), dtype=torch.float32)  # noqa: E731
        state = {k: given.get(k, zeros(1 if k == "time" else self.n_dof)) for k in (*_STATE[:6], "u_nominal")}
        if "reference_preview" not in given:
            given["reference_preview"] = taylor_preview(state["q_ref"], state["qdot_ref"], state["qddot_ref"],
                                                        self.control_dt, self.horizon)
        false = torch.zeros((*batch, 1), dtype=torch.bool)
        return TensorDict({**state, "reference_preview": given["reference_preview"], "done": false,
                           "terminated": false.clone()}, batch_size=batch)


__all__ = ["LagrangianWorldModel", "TrackingDynamics", "taylor_preview"]
