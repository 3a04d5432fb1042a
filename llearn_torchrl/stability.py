r"""A stability report measured along the real closed loop, which a wrong model fails.

Proposition 2's Lyapunov function, eq. (18), restricted to its measurable part, :math:`V_k = \tfrac12 s_k^\top
\hat D(q_k) s_k` with :math:`s_k = \dot q_{r,k} - \dot q_k` from the *measured* states, is evaluated on the plant's
own trajectory (a rollout on the real system or the simulator), not on the learned model. (The integral part
:math:`\tfrac12 z^\top A z` needs the true residual :math:`d`, which the plant does not reveal; it is left out.)
If the learned model is right, :math:`V` falls wherever the sliding variable is above what the sensors and the
control period leave (the ultimate bound): the report counts, among the steps where :math:`\lVert s_k \rVert` exceeds
that floor, the share on which :math:`V_{k+1} < V_k` (steps where the force saturated are left out and counted:
the law was not applied there, so nothing is claimed). A model whose feed-forward is wrong (an inertia off by 20x, a
gravity term of the wrong sign) leaves a large sliding variable that the feedback only holds, not removes, and
:math:`V` rises about as often as it falls there: the report fails.

The floor is ``max(3 sigma_s, s_tolerance)``: :math:`\sigma_s` the sliding variable the sensor noise alone causes
(:math:`\sqrt{\sum_i \Lambda_{ii}^2 \sigma_q^2 + \sigma_{\dot q}^2}`), ``s_tolerance`` the tracking tolerance asked of the
loop expressed in ``s`` (default :math:`\lambda_{max}(\Lambda)\cdot 2\cdot 10^{-3}`: a 2 mrad tube). The tube must
sit above what sampling alone leaves (the force is held over ``control_dt``): on the arm's fast references the true
model's own tracking error reaches about 1 mrad, so the report claims nothing below 2 mrad. The verdict
``passed`` asks for a decrease on at least ``min_share`` (0.8) of the steps above the floor; ``tests/test_stability.py``
checks that on the arm's test suite the true model passes and an inertia scaled by 0.05 or a gravity of the wrong
sign fails.

This replaces a check that evaluated :math:`\dot V` on the learned model with the commanded force, which eq. (19)
makes :math:`-s^\top H s - \alpha \hat d^\top A \hat d \le 0` by algebra (only saturation could break it): a
tautology, not evidence.
"""
from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase


def _sliding(controller, rollout: TensorDictBase, prefix=()):
    get = lambda k: rollout[(*prefix, k)] if prefix else rollout[k]  # noqa: E731
    q, qdot = get("q"), get("qdot")
    lam = controller.Lambda.to(q.dtype)
    s = get("qdot_ref") + (get("q_ref") - q) @ lam.T - qdot
    return q, s


@torch.no_grad()
def lyapunov_along(model, controller, rollout: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
    """``(V, |s|)`` at every step of ``rollout`` (``[..., T]``), with :math:`V = \\tfrac12 s^\\top D(q) s` on ``model``."""
    q, s = _sliding(controller, rollout)
    V = 0.5 * (s.unsqueeze(-2) @ model.mass_matrix(q).to(s.dtype) @ s.unsqueeze(-1)).squeeze(-1).squeeze(-1)
    return V, s.norm(dim=-1)


def saturated_steps(controller, rollout: TensorDictBase) -> torch.Tensor:
    """Steps on which the law was not applied as computed: the force clipped at the controller's limits, or the
    plant applying another force than commanded (``("next", "u_applied")``, e.g. the Crazyflie's rotor limits)."""
    u = rollout["action"]
    low, high = controller.action_low.to(u.dtype), controller.action_high.to(u.dtype)
    span = (high - low).clamp(max=1e30)
    tol = 1e-6 * torch.where(torch.isfinite(span), span, u.abs().clamp_min(1.0))
    clipped = ((u <= low + tol) | (u >= high - tol)).any(-1)
    if ("next", "u_applied") in rollout.keys(include_nested=True):
        clipped |= ((rollout["next", "u_applied"] - u).abs() > tol).any(-1)
    return clipped


def _decrease_share(V: torch.Tensor, s_norm: torch.Tensor, valid: torch.Tensor, floor: float) -> tuple[float, int]:
    """Share of steps k (valid, with a valid k+1, |s_k| > floor) on which V_{k+1} < V_k."""
    pairs = valid[..., :-1] & valid[..., 1:] & (s_norm[..., :-1] > floor)
    n = int(pairs.sum())
    if n == 0:
        return 1.0, 0
    return float(((V[..., 1:] < V[..., :-1]) & pairs).sum() / n), n


@torch.no_grad()
def stability_report(controller, rollout: TensorDictBase, *, valid: torch.Tensor | None = None,
                     observation_noise: tuple[float, float] = (0.0, 0.0), s_tolerance: float | None = None,
                     min_share: float = 0.8, true_model=None) -> dict:
    """Lyapunov decrease along a closed-loop ``rollout`` (``[R, T]`` or ``[T]``), and the learned inertia's range.

    Args:
        controller: the controller that produced the rollout; its ``model`` gives :math:`\\hat D` (a model without
            a mass matrix, the black-box ablation, has no energy to report: the fields are ``None``).
        rollout: ``q``, ``qdot``, ``q_ref``, ``qdot_ref`` at each step (e.g. :class:`~llearn_torchrl.evaluation.
            SuiteResult`'s ``rollout``).
        valid: mask of the steps that happened on the plant (``SuiteResult.valid``); default all.
        observation_noise: the sensors' ``(q, qdot)`` standard deviations.
        s_tolerance: the floor's tolerance in units of ``s`` (default :math:`\\lambda_{max}(\\Lambda) \\cdot 10^{-3}`).
        min_share: the share of decreasing steps above the floor the report requires to pass.
        true_model: the plant's own model, in simulation only: adds the same share with the true :math:`D`.

    Returns:
        ``passed``, ``v_decrease_share``, ``steps_above_floor``, ``saturated_steps``, ``s_floor``, ``min_share``,
        ``final_to_peak_v`` (the last valid V over the largest), ``min_eig_mass_matrix`` /
        ``max_eig_mass_matrix`` of :math:`\\hat D` over the visited states, ``n_states``, and with ``true_model``
        ``true_model_v_decrease_share``.

    Examples:
        >>> import torch
        >>> from llearn_torchrl.envs import Arm2DOFEnv, TwoLinkArm
        >>> from llearn_torchrl.evaluation import evaluate_suite
        >>> from llearn_torchrl.modules import LyapunovController
        >>> ctrl = LyapunovController(TwoLinkArm(), 24.0, 5.0, action_low=-30, action_high=30)
        >>> result = evaluate_suite(Arm2DOFEnv("sine"), ctrl)
        >>> stability_report(ctrl, result.rollout, valid=result.valid)["passed"]
        True
    """
    model = controller.model
    if valid is None:
        valid = torch.ones(rollout.shape, dtype=torch.bool)
    lam_max = float(torch.linalg.eigvalsh(controller.Lambda.double()).max())
    sq, sqd = (float(v) for v in observation_noise)
    n = controller.n_dof
    sigma_s = math.sqrt(n * (lam_max**2 * sq**2 + sqd**2))
    floor = max(3 * sigma_s, lam_max * 2e-3 if s_tolerance is None else float(s_tolerance))
    report = {"s_floor": floor, "min_share": float(min_share), "n_states": int(valid.sum())}
    if not hasattr(model, "mass_matrix"):
        return {**report, "passed": None, "v_decrease_share": None, "steps_above_floor": None, "saturated_steps": None,
                "final_to_peak_v": None,
                "min_eig_mass_matrix": None, "max_eig_mass_matrix": None}
    V, s_norm = lyapunov_along(model, controller, rollout)
    saturated = saturated_steps(controller, rollout) & valid
    share, counted = _decrease_share(V, s_norm, valid & ~saturated, floor)
    eig = torch.linalg.eigvalsh(model.mass_matrix(rollout["q"][valid]).double())
    last = valid.long().cumsum(-1).argmax(-1, keepdim=True)  # index of each system's last valid step
    V_valid = V.masked_fill(~valid, 0.0)
    peak = V_valid.max(-1).values.clamp_min(1e-300)
    report.update({
        "passed": bool(share >= min_share and torch.isfinite(V[valid]).all()), "v_decrease_share": share,
        "steps_above_floor": counted, "saturated_steps": int(saturated.sum()),
        "final_to_peak_v": float((V.gather(-1, last).squeeze(-1) / peak).max()),
        "min_eig_mass_matrix": float(eig.min()), "max_eig_mass_matrix": float(eig.max()),
    })
    if true_model is not None:
        V_true, _ = lyapunov_along(true_model, controller, rollout)
        report["true_model_v_decrease_share"] = _decrease_share(V_true, s_norm, valid & ~saturated, floor)[0]
    return report
