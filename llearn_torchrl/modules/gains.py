r"""The controller's gains from a model, the control period and the visited states: no tuning on the true plant.

Eq. (19) with the model's own dynamics leaves two error loops,

.. math::

    \dot{\tilde q} = -\Lambda \tilde q + s, \qquad \hat D(q)\,\dot s = -(\hat C + H)\, s - (\hat d - d),

and the integral state :math:`\hat d` closes a third. The rule sizes each against the control period
:math:`\Delta t` (the torque is held over it, so no loop may be faster than the sampling allows) and the learned
inertia :math:`\hat D`, so one rule fits an arm of 1 kg m^2 and a drone of 1e-5 kg m^2 alike:

* :math:`\Lambda = c_\Lambda / \Delta t \cdot I`: the position loop's rate, a fraction ``lambda_rate`` of the
  sampling rate;
* :math:`H = h\,\bar D` with :math:`\bar D` the mean of :math:`\hat D(q)` over the visited states, so the sliding
  loop :math:`\dot s \approx -\hat D^{-1} H s` has the same rate in every direction, and :math:`h` the largest value
  for which its fastest mode, :math:`h\,\lambda_{max}(\hat D(q)^{-1} \bar D)`, stays at ``sliding_rate``
  :math:`/ \Delta t` (1 would be dead-beat at the control period) on the ``mode_quantile`` (90 %) of the states
  where it is slowest;
* :math:`A^{-1} = c_A\, H \bar D^{-1} H / 4`: for one mode, :math:`\bar D \ddot s + H \dot s + A^{-1} s = 0` is
  critically damped at :math:`c_A = 1` (``integral_damping``, the default): the integral removes the model's
  residual as fast as the sliding loop allows without ringing; :math:`c_A < 1` makes it slower.

The rule reads only the model it is given: the learned one for L-Learning (the oracle and model-free ablations then
reuse L-Learning's gains, so each row differs only in the model), and the true one only for an oracle run of its
own.
"""
from __future__ import annotations

import torch


@torch.no_grad()
def lyapunov_gains(model, q: torch.Tensor, control_dt: float, *, lambda_rate: float = 0.5, sliding_rate: float = 0.5,
                   integral_damping: float | None = 1.0, mode_quantile: float = 0.9) -> dict:
    """``{"Lambda", "H", "A"}`` (nested lists) of eq. (19) for ``model`` at the states ``q`` (``[N, n]``).

    Args:
        model: a model with ``mass_matrix(q)`` (``[N, n, n]``, symmetric positive definite): the learned DeLaN, or a
            plant's true model for an oracle run.
        q: visited configurations (e.g. a replay-buffer sample); the rule averages and bounds over them.
        control_dt: the control period in seconds.
        lambda_rate: :math:`c_\\Lambda` (``Lambda = lambda_rate / control_dt``).
        sliding_rate: the fastest sliding mode's rate times ``control_dt``.
        integral_damping: :math:`c_A`, or ``None`` for no integral term (``A`` is then ``None``).
        mode_quantile: the quantile over the states of each state's fastest mode that is held at ``sliding_rate``
            (1: the maximum, every state; 0.9, the default: the slowest 90 % of them, so that the rare, most
            ill-conditioned configurations, such as Euler angles near 1 rad of pitch, do not soften the gains
            everywhere; those run at most 1/0.5 = 2x faster before the sampling's dead-beat bound).

    Examples:
        >>> import torch
        >>> from llearn_torchrl.envs import TwoLinkArm
        >>> gains = lyapunov_gains(TwoLinkArm(), torch.zeros(1, 2), control_dt=1 / 48)
        >>> gains["Lambda"][0][0], [round(h, 1) for h in gains["H"][0]]  # 24 rad/s; H = 24 D(0) at the arm's rest
        (24.0, [64.0, 20.0])
    """
    if not control_dt > 0:
        raise ValueError(f"lyapunov_gains: expected a positive control_dt, got {control_dt}.")
    for name, value in (("lambda_rate", lambda_rate), ("sliding_rate", sliding_rate)):
        if not value > 0:
            raise ValueError(f"lyapunov_gains: expected {name} > 0, got {value}.")
    if integral_damping is not None and not integral_damping > 0:
        raise ValueError(f"lyapunov_gains: expected integral_damping > 0 or None, got {integral_damping}.")
    if q.dim() != 2 or q.shape[0] == 0 or q.shape[-1] != model.n_dof:
        raise ValueError(f"lyapunov_gains: expected states q of shape [N, {model.n_dof}], got {tuple(q.shape)}.")
    D = model.mass_matrix(q).to(torch.float64)
    D_bar = D.mean(0)
    # fastest mode of qdot-free sliding dynamics D(q) s' = -h D_bar s over the states: eigenvalues of D(q)^-1 D_bar
    # (real and positive: similar to D^-1/2 D_bar D^-1/2)
    per_state = torch.linalg.eigvals(torch.linalg.solve(D, D_bar.expand_as(D))).real.amax(-1)
    fastest = per_state.max() if mode_quantile >= 1 else torch.quantile(per_state, mode_quantile)
    h = sliding_rate / (control_dt * float(fastest))
    H = h * D_bar
    n = model.n_dof
    gains = {"Lambda": (lambda_rate / control_dt * torch.eye(n, dtype=torch.float64)).tolist(),
             "H": (0.5 * (H + H.T)).tolist(), "A": None}
    if integral_damping is not None:
        A_inv = integral_damping * H @ torch.linalg.solve(D_bar, H) / 4
        A = torch.linalg.inv(0.5 * (A_inv + A_inv.T))
        gains["A"] = (0.5 * (A + A.T)).tolist()
    return gains


__all__ = ["lyapunov_gains"]
