r"""The DeLaN training loss of eq. (12): the inverse model's force against the force that was applied."""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import dispatch
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from llearn_torchrl.models.delan import DeLaN


class DeLaNLoss(LossModule):
    r"""Eq. (12), :math:`\frac1N \sum_i \lVert \hat u^{(i)} - u^{(i)} \rVert`, on transitions ``(q, qdot, qddot, u)``.

    :math:`\hat u` is the learned inverse model of eq. (11). The accelerations are not read from the simulator: with
    the force ``u`` held constant over a control step of length ``dt``, the finite difference
    :math:`(\dot q_{k+1} - \dot q_k)/dt` is the acceleration at the step's midpoint to second order, so each
    transition gives the sample :math:`(\tfrac{q_k + q_{k+1}}2, \tfrac{\dot q_k + \dot q_{k+1}}2,
    \tfrac{\dot q_{k+1} - \dot q_k}{dt}, u_k)` — what a real robot's encoders provide.
    ``acceleration="simulator"`` instead pairs ``(q_k, qdot_k, u_k)`` with the simulator's exact acceleration
    (the ``qddot`` key), a labelled ablation only.

    Args:
        model: the :class:`~llearn_torchrl.models.DeLaN` to train (or any model with ``inverse_dynamics(q, qdot,
            qddot, method=...)``, such as the ablation's :class:`~llearn_torchrl.models.InverseDynamicsMLP`).
        control_dt: seconds between ``qdot_k`` and ``qdot_{k+1}`` (the control period).
        method: ``"structured"`` (forward-mode Jacobians, Christoffel symbols) or ``"hessian"`` (``torch.func``
            Hessians of :math:`\hat L`, eq. 11 literally). Both give the same value.
        acceleration: ``"finite_difference"`` (default) or ``"simulator"`` (ablation).
        loss_function: ``"l2"`` (the Euclidean norm of eq. 12) or ``"mse"`` (its square).
        force_scale: per-coordinate scale dividing the force error, so coordinates with different units weigh alike.
        reduction: ``"mean"``, ``"sum"`` or ``"none"``.
        compile: ``True`` runs the model's part of the loss (from the samples to the loss and its diagnostics, and
            so its backward pass) under ``torch.compile`` (``dynamic=False``: one graph per batch shape); a string
            names the ``torch.compile`` backend (``True`` is ``"inductor"``). The input checks stay eager, so a bad
            batch fails as it does without. Where the compiler itself fails (no C++ compiler, say), a warning says
            so and the loss runs eagerly from then on. The figures agree with the eager loss's to float32 rounding,
            not bit for bit (fused kernels round differently).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> model = DeLaN(n_dof=2)
        >>> loss = DeLaNLoss(model, control_dt=1 / 48)
        >>> data = TensorDict({
        ...     "q": torch.randn(8, 2), "qdot": torch.randn(8, 2), "action": torch.randn(8, 2),
        ...     "next": {"q": torch.randn(8, 2), "qdot": torch.randn(8, 2)},
        ... }, batch_size=[8])
        >>> out = loss(data)
        >>> out["loss_delan"].backward()
        >>> sorted(out.keys())
        ['force_relative_error', 'force_rmse', 'loss_delan']
    """

    @dataclass
    class _AcceptedKeys:
        """Tensordict keys the loss reads; change them with :meth:`set_keys`.

        Attributes:
            q, qdot: coordinates and velocities at the start of the step.
            next_q, next_qdot: the same one control step later.
            action: the generalised force applied over the step (after clipping).
            qddot: the simulator's acceleration at the start of the step (``acceleration="simulator"`` only).
        """

        q: NestedKey = "q"
        qdot: NestedKey = "qdot"
        next_q: NestedKey = ("next", "q")
        next_qdot: NestedKey = ("next", "qdot")
        action: NestedKey = "action"
        qddot: NestedKey = ("next", "qddot_true")

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    default_value_estimator = None
    out_keys = ["loss_delan", "force_rmse", "force_relative_error"]

    def __init__(
        self,
        model: DeLaN,
        *,
        control_dt: float,
        method: str = "structured",
        acceleration: str = "finite_difference",
        loss_function: str = "l2",
        force_scale: float | torch.Tensor = 1.0,
        reduction: str = "mean",
        compile: bool | str = False,
    ) -> None:
        super().__init__()
        if method not in ("structured", "hessian"):
            raise ValueError(f"DeLaNLoss: unknown method {method!r}, expected 'structured' or 'hessian'.")
        if acceleration not in ("finite_difference", "simulator"):
            raise ValueError(
                f"DeLaNLoss: unknown acceleration {acceleration!r}, expected 'finite_difference' or 'simulator'."
            )
        if loss_function not in ("l2", "mse"):
            raise ValueError(f"DeLaNLoss: unknown loss_function {loss_function!r}, expected 'l2' or 'mse'.")
        if reduction not in ("mean", "sum", "none"):
            raise ValueError(f"DeLaNLoss: unknown reduction {reduction!r}, expected 'mean', 'sum' or 'none'.")
        if control_dt <= 0:
            raise ValueError(f"DeLaNLoss: control_dt must be positive, got {control_dt}.")
        self.model = model
        self.control_dt = float(control_dt)
        self.method, self.acceleration, self.loss_function, self.reduction = method, acceleration, loss_function, reduction
        self.register_buffer("force_scale", torch.as_tensor(force_scale, dtype=torch.float32).expand(model.n_dof).clone())
        if isinstance(compile, str):
            from torch._dynamo import list_backends

            backends = list_backends(exclude_tags=())
            if compile not in backends:
                raise ValueError(f"DeLaNLoss: compile={compile!r} is not a torch.compile backend; expected a bool or "
                                 f"one of {backends}.")
        elif not isinstance(compile, bool):
            raise ValueError(f"DeLaNLoss: compile must be a bool or a torch.compile backend's name, got {compile!r}.")
        self.compile = compile
        self._compiled = None  # built on the first call, so a loss that is never called compiles nothing

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    @property
    def in_keys(self):
        keys = self.tensor_keys
        if self.acceleration == "simulator":
            return [keys.q, keys.qdot, keys.action, keys.qddot]
        return [keys.q, keys.qdot, keys.next_q, keys.next_qdot, keys.action]

    def samples(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """The training samples ``(q, qdot, qddot, u)`` a batch of transitions yields (see the class docstring)."""
        keys = self.tensor_keys
        values = {}
        for name in ("q", "qdot", "action") + (("qddot",) if self.acceleration == "simulator" else ("next_q", "next_qdot")):
            key = getattr(keys, name)
            value = tensordict.get(key, None)
            if value is None:
                raise KeyError(f"DeLaNLoss: the batch has no {key!r} entry (the {name!r} key); set_keys() remaps it.")
            if value.shape[-1] != self.model.n_dof or not value.dtype.is_floating_point:
                raise ValueError(
                    f"DeLaNLoss: {key!r} must be a float tensor with {self.model.n_dof} coordinates, got "
                    f"{value.dtype} of shape {tuple(value.shape)}."
                )
            values[name] = value
        # one host sync for all entries (a sum of finite values is finite); the per-key search only runs on failure
        if not math.isfinite(float(sum(v.sum() for v in values.values()))):
            bad = next((getattr(keys, k) for k, v in values.items() if not torch.isfinite(v).all()), None)
            if bad is not None:  # None: finite values whose sum overflowed
                raise ValueError(f"DeLaNLoss: {bad!r} contains NaN or Inf; drop diverged transitions before training.")
        if self.acceleration == "simulator":
            return values["q"], values["qdot"], values["qddot"], values["action"]
        q = 0.5 * (values["q"] + values["next_q"])
        qdot = 0.5 * (values["qdot"] + values["next_qdot"])
        qddot = (values["next_qdot"] - values["qdot"]) / self.control_dt
        return q, qdot, qddot, values["action"]

    def loss_delan(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The eq. (12) loss and its detached diagnostics."""
        samples = self.samples(tensordict)
        if self.compile:
            from torch._dynamo.exc import BackendCompilerFailed  # (inductor's own errors derive from it)

            if self._compiled is None:
                backend = "inductor" if self.compile is True else self.compile
                self._compiled = torch.compile(self.from_samples, dynamic=False, backend=backend)
            try:
                return self._compiled(*samples)
            except BackendCompilerFailed as err:
                cause = getattr(err, "inner_exception", None) or err
                reason = (str(cause).splitlines() or [""])[0]
                warnings.warn(f"DeLaNLoss: torch.compile failed ({type(cause).__name__}: {reason}); the loss runs "
                              "eagerly from here on (compile=False).", RuntimeWarning, stacklevel=2)
                self.compile, self._compiled = False, None
        return self.from_samples(*samples)

    def from_samples(self, q: torch.Tensor, qdot: torch.Tensor, qddot: torch.Tensor,
                     u: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The eq. (12) loss and its diagnostics on samples ``(q, qdot, qddot, u)`` (:meth:`samples`), unchecked."""
        u_hat = self.model.inverse_dynamics(q, qdot, qddot, method=self.method)
        scale = self.force_scale.to(u.dtype)
        err = (u_hat - u) / scale
        sq = err.pow(2).sum(-1)
        per_sample = sq.clamp_min(1e-12).sqrt() if self.loss_function == "l2" else sq
        if self.reduction == "mean":
            loss = per_sample.mean()
        elif self.reduction == "sum":
            loss = per_sample.sum()
        else:
            loss = per_sample
        force_err = (u_hat - u).detach()
        # relative to the force's own RMS: a 10 N m error is small on a 300 N m joint, large on a 1 N m one
        relative = force_err.pow(2).sum(-1).mean().sqrt() / u.detach().pow(2).sum(-1).mean().sqrt().clamp_min(1e-12)
        return loss, {"force_rmse": force_err.pow(2).sum(-1).mean().sqrt(), "force_relative_error": relative}

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        loss, metadata = self.loss_delan(tensordict)
        return TensorDict({"loss_delan": loss, **metadata}, batch_size=[])
