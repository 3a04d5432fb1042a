r"""The models of the ablation rows: what does the Lagrangian structure buy?

Each drives the same control law, eq. (19), through ``tracking_force``; only the model differs:

* :class:`ModelFree`: :math:`\hat D = \hat C = \hat G = 0`, so the law is :math:`u = H s + \hat d` (a PD law with
  an integral on the sliding variable);
* :class:`InverseDynamicsMLP`: a black-box inverse model :math:`u = f_\theta(q, \dot q, \ddot q)` of about the
  DeLaN's size, trained on the same data with the same loss (eq. 12), used as
  :math:`u = f_\theta(q, \dot q, \ddot q_r) + H s + \hat d` — the comparison the DeLaN papers make.

The untrained row is a :class:`~llearn_torchrl.models.DeLaN` at its initial weights.
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from llearn_torchrl.systems import LagrangianSystem


class ModelFree(LagrangianSystem):
    """No model: ``D = C = G = 0``, so eq. (19) reduces to ``u = H s + d_hat``.

    Examples:
        >>> import torch
        >>> ModelFree(2).tracking_force(*torch.ones(4, 3, 2))
        tensor([[0., 0.],
                [0., 0.],
                [0., 0.]])
    """

    def __init__(self, n_dof: int) -> None:
        super().__init__()
        if n_dof < 1:
            raise ValueError(f"ModelFree: expected n_dof >= 1, got {n_dof}.")
        self.n_dof = int(n_dof)

    def terms(self, q, qdot):
        zeros = q.new_zeros((*q.shape, self.n_dof))
        return zeros, zeros.clone(), torch.zeros_like(q)

    def tracking_force(self, q, qdot, qdot_r, qddot_r):
        return torch.zeros_like(q)


class NormalisedMLP(nn.Module):
    r"""The black-box models' common body: an MLP on ``(sin q_a, cos q_a, q_l, qdot / s_v, x / s_x)``, the third input
    ``x`` the acceleration (inverse dynamics) or the force (forward dynamics), per-coordinate scales fixed from data by
    :meth:`set_scales`. Subclasses name the third input and the output's scale."""

    #: the third input's scale buffer and the output's
    input_scale, output_scale = "acceleration_scale", "force_scale"

    def __init__(self, n_dof: int, hidden_sizes: Sequence[int] = (64, 64), angular: bool | Sequence[bool] = True,
                 activation: str = "tanh") -> None:
        super().__init__()
        name = type(self).__name__
        acts = {"tanh": nn.Tanh, "softplus": nn.Softplus}
        if activation not in acts:
            raise ValueError(f"{name}: unknown activation {activation!r}, expected one of {sorted(acts)}.")
        angular = [bool(angular)] * n_dof if isinstance(angular, bool) else [bool(a) for a in angular]
        if len(angular) != n_dof:
            raise ValueError(f"{name}: expected {n_dof} entries in angular, got {len(angular)}.")
        self.n_dof, self.hidden_sizes, self.activation = int(n_dof), tuple(int(h) for h in hidden_sizes), activation
        self.register_buffer("angular", torch.tensor(angular))
        # index lists rather than the boolean mask: masked indexing costs a nonzero() and a host sync per call
        idx = torch.arange(self.n_dof)
        self.register_buffer("_angular_idx", idx[self.angular], persistent=False)
        self.register_buffer("_linear_idx", idx[~self.angular], persistent=False)
        sizes = (self.n_features(n_dof, angular), *self.hidden_sizes, n_dof)
        layers: list[nn.Module] = []
        for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
            layers.append(nn.Linear(a, b))
            if i < len(sizes) - 2:
                layers.append(acts[activation]())
        self.net = nn.Sequential(*layers)
        for buffer in ("velocity_scale", "acceleration_scale", "force_scale"):
            self.register_buffer(buffer, torch.ones(n_dof))

    @staticmethod
    def n_features(n_dof: int, angular: Sequence[bool]) -> int:
        return n_dof + sum(angular) + 2 * n_dof

    def set_scales(self, *, velocity=None, acceleration=None, force=None) -> None:
        """Input and output normalisation (per coordinate or scalar, all positive)."""
        for name, value in (("velocity_scale", velocity), ("acceleration_scale", acceleration), ("force_scale", force)):
            if value is not None:
                v = torch.as_tensor(value, dtype=torch.float32).expand(self.n_dof)
                if not (torch.isfinite(v).all() and (v > 0).all()):
                    raise ValueError(f"{type(self).__name__}: {name} must be finite and positive, got {v.tolist()}.")
                getattr(self, name).copy_(v)

    def normalised(self, q, qdot, x) -> torch.Tensor:
        """The network's output, in units of the output's scale."""
        qa = q.index_select(-1, self._angular_idx)
        features = torch.cat([torch.sin(qa), torch.cos(qa), q.index_select(-1, self._linear_idx),
                              qdot / self.velocity_scale.to(q.dtype), x / getattr(self, self.input_scale).to(q.dtype)], -1)
        return self.net(features)

    def _scaled(self, q, qdot, x) -> torch.Tensor:
        return self.normalised(q, qdot, x) * getattr(self, self.output_scale).to(q.dtype)


class InverseDynamicsMLP(NormalisedMLP):
    r"""A black-box inverse-dynamics model :math:`u = s_u \odot f_\theta(x)`, an MLP on normalised inputs.

    The input is ``(sin q_a, cos q_a, q_l, qdot / s_v, qddot / s_a)`` (angles as in :class:`DeLaN`), the output is
    scaled by ``force_scale``; ``set_scales`` fixes the normalisation from data (the trainer does it from the first
    batch, as it does the DeLaN's energy scale).

    Args:
        n_dof: coordinates.
        hidden_sizes: hidden widths; :meth:`matching` picks them to match a DeLaN's parameter count.
        angular: which coordinates are angles (bool for all).
        activation: ``"tanh"`` or ``"softplus"``.

    Examples:
        >>> import torch
        >>> mlp = InverseDynamicsMLP(2, hidden_sizes=(16, 16))
        >>> mlp.inverse_dynamics(*torch.zeros(3, 5, 2)).shape
        torch.Size([5, 2])
    """

    @classmethod
    def matching(cls, model: nn.Module, **kwargs) -> InverseDynamicsMLP:
        """An MLP with as many hidden layers as ``model``'s networks and the width that matches its parameter count."""
        n, angular = model.n_dof, model.angular.tolist()
        layers = len(getattr(model, "hidden_sizes", (64, 64)))
        target = sum(p.numel() for p in model.parameters())
        n_in = cls.n_features(n, angular)

        def count(w: int) -> int:
            return (n_in + 1) * w + (layers - 1) * (w + 1) * w + (w + 1) * n

        width = min(range(1, 4097), key=lambda w: abs(count(w) - target))
        return cls(n, hidden_sizes=(width,) * layers, angular=angular, **kwargs)

    def inverse_dynamics(self, q, qdot, qddot, method: str | None = None) -> torch.Tensor:
        """``u = f(q, qdot, qddot)``; ``method`` is accepted for :class:`~llearn_torchrl.objectives.DeLaNLoss`."""
        return self._scaled(q, qdot, qddot)

    def tracking_force(self, q, qdot, qdot_r, qddot_r) -> torch.Tensor:
        """The inverse model at the reference acceleration, :math:`f(q, \\dot q, \\ddot q_r)`."""
        return self.inverse_dynamics(q, qdot, qddot_r)


__all__ = ["InverseDynamicsMLP", "ModelFree"]
