r"""A black-box *forward* dynamics model, the world model of the PETS-like peer of the DeLaN planner.

:class:`~llearn_torchrl.models.InverseDynamicsMLP` predicts the force from the motion (what the control law needs);
a planner needs the opposite, the motion a force produces. :class:`ForwardDynamicsMLP` is that map with no structure,
:math:`\ddot q = s_a \odot f_\theta(\sin q_a, \cos q_a, q_l, \dot q / s_v, u / s_u)`, the counterpart of
:meth:`~llearn_torchrl.systems.LagrangianSystem.forward_dynamics`, :math:`\ddot q = \hat D^{-1}(u - \hat C \dot q -
\hat G)`, so :class:`~llearn_torchrl.planning.LagrangianWorldModel` integrates either the same way.
"""
from __future__ import annotations

import torch

from llearn_torchrl.models.ablations import NormalisedMLP


class ForwardDynamicsMLP(NormalisedMLP):
    r"""A black-box forward model :math:`\ddot q = s_a \odot f_\theta(x)`, an MLP on normalised inputs.

    The input is ``(sin q_a, cos q_a, q_l, qdot / s_v, u / s_u)`` (angles as in
    :class:`~llearn_torchrl.models.DeLaN`); :meth:`set_scales` fixes the normalisation from data.

    Args:
        n_dof: coordinates.
        hidden_sizes: hidden widths.
        angular: which coordinates are angles (bool for all).
        activation: ``"tanh"`` or ``"softplus"``.

    Examples:
        >>> import torch
        >>> mlp = ForwardDynamicsMLP(2, hidden_sizes=(16, 16))
        >>> mlp.forward_dynamics(*torch.zeros(3, 5, 2)).shape
        torch.Size([5, 2])
    """

    input_scale, output_scale = "force_scale", "acceleration_scale"

    def normalised_acceleration(self, q, qdot, u) -> torch.Tensor:
        r""":math:`f_\theta(x)`: the acceleration in units of ``acceleration_scale`` (what the fit regresses)."""
        return self.normalised(q, qdot, u)

    def forward_dynamics(self, q, qdot, u) -> torch.Tensor:
        """``qddot = s_a * f(q, qdot, u)``."""
        return self._scaled(q, qdot, u)


__all__ = ["ForwardDynamicsMLP"]
