r"""Stability report of a controller on its learned model (the certificate of Proposition 2, checked on data).

On the learned model itself (``d = 0`` in eq. 6) the Lyapunov function of eq. (18) with :math:`z = \hat d`,
:math:`V = \tfrac12 s^\top \hat D s + \tfrac12 \hat d^\top A \hat d`, has the derivative

.. math::

    \dot V = s^\top (\hat D \ddot q_r + \hat C \dot q_r + \hat G - u) + \hat d^\top A \dot{\hat d},

which eq. (19) makes :math:`-s^\top H s - \alpha \hat d^\top A \hat d \le 0`; actuator saturation (the applied
``u`` differs from eq. 19's) is what can make it positive. The report evaluates it at closed-loop states and the
smallest eigenvalue of :math:`\hat D` over those states and random ones around them.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase

from llearn_torchrl.modules.controller import LyapunovController


@torch.no_grad()
def stability_report(controller: LyapunovController, rollout: TensorDictBase, *, n_random: int = 2000,
                     seed: int = 0) -> dict[str, float]:
    """``{min_eig_mass_matrix, fraction_vdot_nonpositive, max_vdot, n_states}`` for a closed-loop ``rollout``.

    Args:
        controller: the controller (its ``model`` is the learned one).
        rollout: a tracking rollout with ``q``, ``qdot``, the references and the applied ``action``
            (and ``d_hat`` when the integral term is on).
        n_random: extra states drawn uniformly in the box spanned by the rollout (widened by half its size) for the
            eigenvalue check.
    """
    model = controller.model
    q, qdot = rollout["q"], rollout["qdot"]
    q_ref, qdot_ref, qddot_ref = rollout["q_ref"], rollout["qdot_ref"], rollout["qddot_ref"]
    u = rollout["action"]
    lam = controller.Lambda.to(q.dtype)
    qdot_r = qdot_ref + (q_ref - q) @ lam.T
    s = qdot_r - qdot
    qddot_r = qddot_ref + (qdot_ref - qdot) @ lam.T
    D, C, G = model.terms(q, qdot)
    residual = (D @ qddot_r.unsqueeze(-1) + C @ qdot_r.unsqueeze(-1)).squeeze(-1) + G - u
    vdot = (s * residual).sum(-1)
    if controller.use_integral and "d_hat" in rollout.keys():
        d_hat = rollout["d_hat"]
        A = torch.linalg.inv(controller.A_inv).to(q.dtype)
        d_hat_dot = -controller.leakage(rollout["time"]) * d_hat + s @ controller.A_inv.to(q.dtype).T
        vdot = vdot + ((d_hat @ A.T) * d_hat_dot).sum(-1)
    lo, hi = q.min(0).values, q.max(0).values
    span = (hi - lo).clamp_min(1e-3)
    gen = torch.Generator().manual_seed(seed)
    q_rand = lo - 0.5 * span + 2 * span * torch.rand(n_random, q.shape[-1], generator=gen, dtype=q.dtype)
    eig = torch.linalg.eigvalsh(model.mass_matrix(torch.cat([q, q_rand]))).min()
    # V-dot of a tracking loop is near zero at convergence: count values within float error of 0 as non-positive
    tol = 1e-6 * (s.pow(2).sum(-1) * torch.linalg.eigvalsh(controller.H).max()).max().clamp_min(1e-12)
    return {
        "min_eig_mass_matrix": float(eig), "fraction_vdot_nonpositive": float((vdot <= tol).float().mean()),
        "max_vdot": float(vdot.max()), "n_states": int(q.shape[0]), "n_random_states": int(n_random),
    }
