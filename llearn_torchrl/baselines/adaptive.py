r"""``algo=adaptive``: Slotine-Li adaptive control on the rigid-body regressor, no pre-training.

With eq. (16)'s :math:`\dot q_r = \dot q_d + \Lambda \tilde q` and :math:`s = \dot q_r - \dot q`, the law is

.. math::

    u = Y(q, \dot q, \dot q_r, \ddot q_r)\,\hat\theta + H s, \qquad
    \dot{\hat\theta} = \frac{\Gamma\, Y^\top s}{1 + \nu\, \mathrm{tr}(Y \Gamma Y^\top)}
        + \rho\, P_d\, (b_d - R_d \hat\theta)

(Slotine & Li 1987; their :math:`s` is ours negated, hence the sign): eq. (19) with the model part
:math:`\hat D \ddot q_r + \hat C \dot q_r + \hat G = Y \hat\theta` of the current estimate, and the adaptation in
place of the integral :math:`\hat d`. With :math:`\nu = 0`, :math:`\rho = 0` and the Christoffel :math:`C` this is the
textbook law, :math:`V = \tfrac12 s^\top D s + \tfrac12 \tilde\theta^\top \Gamma^{-1} \tilde\theta` with
:math:`\dot V = -s^\top H s` in continuous time. At 48 Hz with saturating actuators it loses track (docs/baselines.md):
:math:`Y` grows with :math:`\ddot q_r = \ddot q_d + \Lambda \dot{\tilde q}`, so one Euler step of the update moves the
force by :math:`\Delta t\, Y \Gamma Y^\top s`, which is quadratic in a transient's error (on the arm's ``sine``, whose
velocity starts off the reference, a few steps throw :math:`\hat\theta` from the true parameters to many times them:
``tests/test_sysid.py``);
and under the zero-order hold the :math:`Y^\top s` gradient drifts the inertias up until :math:`\hat D \Lambda`, a
velocity gain, breaks the sampling bound the gains sit at. Two standard robustifications (Ioannou & Sun, *Robust
Adaptive Control*, sec. 4.3 and 8.5; Slotine & Li 1989, composite adaptation) fix it:

* **normalisation** :math:`1 + \nu\,\mathrm{tr}(Y \Gamma Y^\top)`: the update's stiffness
  :math:`Y \Gamma Y^\top / m^2` stays below :math:`1 / \nu` at any state, set to the critically damped one (no
  adaptation mode faster than the sliding mode);
* a **composite, prediction-error term** on the identification excitation's samples: :math:`R_d, b_d` are the
  force-weighted normal equations of :math:`u = Y(q, \dot q, \dot q, \ddot q)\,\theta` over them (as
  :func:`~llearn_torchrl.models.rigid_body.fit_inertial_parameters`), :math:`P_d = (R_d + \delta I)^{-1}` the
  least-squares gain, so every excited direction of :math:`\hat\theta` relaxes at the rate :math:`\rho` to what the
  recorded forces say; the tracking gradient refines it and keeps the unexcited directions adapting.

Each step's estimate is projected onto the physical set
(:meth:`~llearn_torchrl.models.rigid_body.PlanarArmRegressor.project`), which keeps its mass matrix positive definite.

What it is given: the regressor (the kinematics, :func:`~llearn_torchrl.baselines.sysid.regressor_for`), the gains
from the rule on a constant inertia identified by a short excitation (as ``algo=modelfree``; counted; the same
samples give the composite term), and :math:`\hat\theta(0) = 0` projected (every mass and inertia at the floor, a
thousandth of that inertia's scale): no parameter of the true model, no pre-training. The adaptation rate is chosen
on the validation references (their rollouts counted), never on a test reference.
"""
from __future__ import annotations

import math
import time

import torch
from torch import nn

from llearn_torchrl.baselines.sysid import reference_samples, regressor_for
from llearn_torchrl.envs.trajectories import TrajectoryStack
from llearn_torchrl.evaluation import evaluate_controllers
from llearn_torchrl.modules.controller import _gain_matrix
from llearn_torchrl.modules.gains import lyapunov_gains
from llearn_torchrl.trainers.identification import ConstantInertia, estimate_scales, excitation_samples


class AdaptiveController(nn.Module):
    r"""The Slotine-Li adaptive law on plain tensors, each system with its own estimate :math:`\hat\theta`.

    It speaks the plain-tensor protocol of :func:`~llearn_torchrl.evaluation.evaluate_controllers`:
    :meth:`initial_state` gives every system's :math:`\hat\theta(0)`, :meth:`step` applies the law and returns the
    updated estimates; :meth:`control` is the law with the controller's own :math:`\hat\theta(0)`, without update.

    Args:
        regressor: a family of :mod:`llearn_torchrl.models.rigid_body`.
        theta: :math:`\hat\theta(0)` ``[P]`` (projected onto the physical set).
        Lambda, H: eq. (16) and (19)'s gains.
        Gamma: the adaptation gain ``[P, P]``, symmetric positive definite.
        floor: the projection's smallest mass and inertia.
        control_dt: the control period (the update's Euler step).
        action_low, action_high: actuator limits; the output is clipped to them.
        normalisation: :math:`\nu \ge 0` of the update's normaliser (0: the plain gradient).
        prediction: the composite term ``(A, c)``, :math:`\dot{\hat\theta} \mathrel{+}= c - A \hat\theta`
            (:math:`A = \rho P_d R_d`, :math:`c = \rho P_d b_d`); ``None``: none.

    Examples:
        >>> import torch
        >>> from llearn_torchrl.envs import Arm2DOFEnv, SineTrajectory, TrajectoryStack
        >>> from llearn_torchrl.evaluation import evaluate_controllers
        >>> from llearn_torchrl.models.rigid_body import PlanarArmRegressor
        >>> make = lambda rate: AdaptiveController(PlanarArmRegressor([1.0, 1.0]), torch.zeros(8), 20.0, 5.0,
        ...                                        rate * torch.eye(8), floor=1e-3, action_low=-30.0, action_high=30.0)
        >>> env = Arm2DOFEnv(TrajectoryStack([SineTrajectory(0.3, 1.0, 4.0, n_dof=2)] * 2), batch_size=2)
        >>> out = evaluate_controllers(env, {"frozen": make(1e-6), "adapting": make(0.03)}, ["sine"])
        >>> out["adapting"].plant_steps, out["adapting"].metrics["sine"]["rmse"] < out["frozen"].metrics["sine"]["rmse"]
        (192, True)
    """

    use_integral = False

    def __init__(self, regressor, theta: torch.Tensor, Lambda, H, Gamma, *, floor: float, control_dt: float = 1 / 48,
                 action_low=-math.inf, action_high=math.inf, normalisation: float = 0.0,
                 prediction: tuple[torch.Tensor, torch.Tensor] | None = None) -> None:
        super().__init__()
        n, P = regressor.n_dof, regressor.n_parameters
        self.regressor, self.n_dof, self.control_dt, self.floor = regressor, n, float(control_dt), float(floor)
        self.register_buffer("Lambda", _gain_matrix(Lambda, n, "Lambda"))
        self.register_buffer("H", _gain_matrix(H, n, "H"))
        self.register_buffer("Gamma", _gain_matrix(Gamma, P, "Gamma"))
        self.register_buffer("theta", regressor.project(torch.as_tensor(theta, dtype=torch.float32), self.floor))
        self.register_buffer("action_low", torch.as_tensor(action_low, dtype=torch.float32).expand(n).clone())
        self.register_buffer("action_high", torch.as_tensor(action_high, dtype=torch.float32).expand(n).clone())
        if not (math.isfinite(normalisation) and normalisation >= 0):
            raise ValueError(f"AdaptiveController: expected a normalisation nu >= 0, got {normalisation}.")
        self.normalisation = float(normalisation)
        A, c = prediction if prediction is not None else (torch.zeros(P, P), torch.zeros(P))
        if tuple(A.shape) != (P, P) or tuple(c.shape) != (P,):
            raise ValueError(f"AdaptiveController: expected a prediction term ([{P}, {P}], [{P}]), got "
                             f"({list(A.shape)}, {list(c.shape)}).")
        self.register_buffer("prediction_A", torch.as_tensor(A, dtype=torch.float32))
        self.register_buffer("prediction_c", torch.as_tensor(c, dtype=torch.float32))

    def gains(self) -> dict:
        return {"Lambda": self.Lambda.tolist(), "H": self.H.tolist(), "Gamma": self.Gamma.tolist(),
                "theta_0": self.theta.tolist(), "normalisation": self.normalisation, "control_dt": self.control_dt,
                "action_low": self.action_low.tolist(), "action_high": self.action_high.tolist()}

    def initial_state(self, batch: int) -> torch.Tensor:
        r""":math:`\hat\theta(0)` for ``batch`` systems ``[batch, P]``."""
        return self.theta.expand(batch, -1).clone()

    def _law(self, q, qdot, q_ref, qdot_ref, qddot_ref, theta):
        lam = self.Lambda.to(q.dtype)
        qdot_r = qdot_ref + (q_ref - q) @ lam.T
        qddot_r = qddot_ref + (qdot_ref - qdot) @ lam.T
        s = qdot_r - qdot
        u = self.regressor.tracking_force(q, qdot, qdot_r, qddot_r, theta) + s @ self.H.to(q.dtype).T
        return torch.clamp(u, self.action_low.to(u.dtype), self.action_high.to(u.dtype)), s, qdot_r, qddot_r

    def control(self, q, qdot, q_ref, qdot_ref, qddot_ref, d_hat=None) -> tuple[torch.Tensor, torch.Tensor]:
        r"""The law with :math:`\hat\theta(0)` and no update: ``(u, s)``."""
        u, s, _, _ = self._law(q, qdot, q_ref, qdot_ref, qddot_ref, self.theta)
        return u, s

    def step(self, q, qdot, q_ref, qdot_ref, qddot_ref, theta, time=None) -> tuple[torch.Tensor, torch.Tensor]:
        r"""One control step: ``(u, theta_next)``, :math:`\hat\theta_{k+1} = \Pi(\hat\theta_k + \Delta t\,
        \dot{\hat\theta})` with the module's normalised, composite rate."""
        u, s, qdot_r, qddot_r = self._law(q, qdot, q_ref, qdot_ref, qddot_ref, theta)
        if not math.isfinite(float(u.sum())):
            raise FloatingPointError("AdaptiveController: non-finite force; the estimate diverged (lower the rate).")
        Y = self.regressor(q, qdot, qdot_r, qddot_r)
        Gamma = self.Gamma.to(q.dtype)
        rate = (Y.mT @ s.unsqueeze(-1)).squeeze(-1) @ Gamma.T
        if self.normalisation > 0:  # bounds the step's stiffness Y Gamma Y^T / m^2 below 1 / nu at any state
            rate = rate / (1 + self.normalisation * torch.einsum("...ip,pq,...iq->...", Y, Gamma, Y)).unsqueeze(-1)
        rate = rate + self.prediction_c.to(q.dtype) - theta @ self.prediction_A.to(q.dtype).T
        return u, self.regressor.project(theta + self.control_dt * rate, self.floor)


def adaptation_gain(regressor, samples: tuple[torch.Tensor, ...], H: torch.Tensor, inertia: torch.Tensor,
                    rate: float) -> torch.Tensor:
    r""":math:`\Gamma = c\, a\, (\overline{Y^\top Y} + \delta I)^{-1}`, scale-free: along the samples (a reference's
    :math:`q, \dot q, \ddot q`) :math:`Y \Gamma Y^\top \approx c\, a\, I`, with :math:`a = \mathrm{tr}(H \bar D^{-1}
    H) / 4n` the integral gain :math:`A^{-1}` of the rule (its critically damped value), so ``rate`` :math:`= c`
    compares the adaptation with eq. (17)'s integral; :math:`\delta` = 1e-3 of the largest eigenvalue."""
    q, qdot, qddot = (x.double() for x in samples)
    Y = regressor(q, qdot, qdot, qddot)
    R = torch.einsum("bip,biq->pq", Y, Y) / Y.shape[0]
    R = R + 1e-3 * torch.linalg.eigvalsh(R).max() * torch.eye(R.shape[0], dtype=R.dtype)
    Gamma = rate * critical_stiffness(H, inertia) * torch.linalg.inv(R)
    return 0.5 * (Gamma + Gamma.T)


def critical_stiffness(H: torch.Tensor, inertia: torch.Tensor) -> float:
    r""":math:`a = \mathrm{tr}(H \bar D^{-1} H) / 4n`: the stiffness that critically damps the sliding mode
    :math:`\bar D \ddot s + H \dot s + a \bar D s = 0` on average over the coordinates (the rule's integral gain)."""
    H = H.double()
    return float(torch.trace(H @ torch.linalg.solve(inertia.double(), H))) / (4 * H.shape[0])


def prediction_term(regressor, samples: tuple[torch.Tensor, ...], rate: float) -> tuple[torch.Tensor, torch.Tensor]:
    r"""The composite term ``(A, c)`` = :math:`(\rho P_d R_d, \rho P_d b_d)` of excitation ``samples``
    ``(q, qdot, qddot, u)``: :math:`R_d, b_d` the normal equations of the force-weighted residual
    :math:`(Y(q, \dot q, \dot q, \ddot q)\,\theta - u) / w` (:math:`w` each coordinate's force RMS, as
    :func:`~llearn_torchrl.models.rigid_body.fit_inertial_parameters`), :math:`P_d = (R_d + \delta I)^{-1}` with
    :math:`\delta` = 1e-3 of its largest eigenvalue: each excited direction relaxes at ``rate`` (1/s)."""
    q, qdot, qddot, u = (x.double() for x in samples)
    weight = u.pow(2).mean(0).sqrt().clamp_min(1e-12)
    Y = regressor(q, qdot, qdot, qddot) / weight.unsqueeze(-1)
    R = torch.einsum("bip,biq->pq", Y, Y) / Y.shape[0]
    b = torch.einsum("bip,bi->p", Y, u / weight) / Y.shape[0]
    P = torch.linalg.inv(R + 1e-3 * torch.linalg.eigvalsh(R).max() * torch.eye(R.shape[0], dtype=R.dtype))
    return (rate * P @ R).float(), (rate * P @ b).float()


def build_adaptive(*, task, roles, env, total_frames, gains, gain_settings, alpha=None, seed, logger=None, out_dir=None,
                   identification_fraction: float = 0.04, noise_fraction: float = 0.15, num_envs: int = 8,
                   rates=(0.01, 0.1, 1.0), stiffness: float | None = 1.0, prediction_rate: float = 8.0):
    """``algo=adaptive`` (the ``build`` of ``configs/algo/adaptive.yaml``).

    ``identification_fraction`` of ``total_frames`` excites the plant for a constant inertia (the gains' rule and
    the projection's floor; with manual ``gains`` their ``A`` is not used) and the composite term
    (:func:`prediction_term` at ``prediction_rate`` 1/s; 0: none); each of ``rates`` builds :math:`\\Gamma`
    (:func:`adaptation_gain` on the training reference's states) and runs on the validation references, and the best
    mean RMSE is kept. The normaliser's :math:`\\nu = 1 / (\\text{stiffness}\\; n\\, a)`
    (:func:`critical_stiffness`), so the update is never stiffer than ``stiffness`` times the critically damped
    one, whatever the rate (``None``: the plain gradient). ``alpha`` (the integral's leakage) is unused: the
    adaptation replaces the integral. Returns ``(controller, summary)``.

    Examples:
        >>> from llearn_torchrl.envs.registry import make_task
        >>> task = make_task("arm2dof")
        >>> roles = {"train": "random_sine", "validation": ["validation_sine"], "test": ["sine"]}
        >>> controller, summary = build_adaptive(task=task, roles=roles, env=task.env("sine"), total_frames=2400,
        ...                                      gains=None, gain_settings={}, seed=0, rates=(0.01, 0.03))
        >>> summary["samples"]  # 96 excitation steps + 2 validation rollouts of 240 steps
        576
    """
    if not 0 <= prediction_rate * env.control_dt < 1:
        raise ValueError(f"algo.build.prediction_rate: expected 0 <= rate < 1 / control_dt = {1 / env.control_dt:.3g} "
                         f"1/s (a stable Euler step), got {prediction_rate}.")
    if stiffness is not None and not stiffness > 0:
        raise ValueError(f"algo.build.stiffness: expected a positive share of the critical stiffness or null, got {stiffness}.")
    started = time.perf_counter()
    regressor = regressor_for(env)
    n = env.n_dof
    steps = max(int(round(identification_fraction * total_frames / num_envs)) * num_envs, num_envs)
    q, qdot, qddot, u = excitation_samples(task, roles["train"], steps, (noise_fraction * env.action_high.double()).tolist(),
                                           systems=num_envs, seed=seed)
    scales = estimate_scales(q, qdot, qddot, u, task.angular)
    identified = ConstantInertia.identified(scales)
    inertia = identified.inertia
    if gains is None:
        gains = lyapunov_gains(identified, torch.zeros(1, n), env.control_dt,
                               **{**gain_settings, "integral_damping": None})
    H = torch.as_tensor(gains["H"], dtype=torch.float64)
    H = H * torch.eye(n, dtype=torch.float64) if H.dim() < 2 else H
    samples = reference_samples(task, roles["train"])
    limits = {"control_dt": env.control_dt, "action_low": env.action_low, "action_high": env.action_high}
    floor = 1e-3 * scales["inertia_scale"]
    nu = 0.0 if stiffness is None else 1.0 / (stiffness * n * critical_stiffness(H, inertia))
    prediction = prediction_term(regressor, (q, qdot, qddot, u), prediction_rate) if prediction_rate > 0 else None
    candidates = {f"rate={c}": AdaptiveController(regressor, torch.zeros(regressor.n_parameters), gains["Lambda"], H,
                                                  adaptation_gain(regressor, samples, H, inertia, c), floor=floor,
                                                  normalisation=nu, prediction=prediction, **limits) for c in rates}
    references = [task.reference(name) for name in roles["validation"]]
    validation_env = task.env(TrajectoryStack(references * len(candidates)), batch_size=len(references) * len(candidates),
                              max_tracking_error=None)
    validation_env.set_seed(seed + 1)
    results = evaluate_controllers(validation_env, candidates, roles["validation"])
    validation_env.close()
    scores = {label: r.mean("rmse") for label, r in results.items()}
    best = min(scores, key=scores.get)
    validation_steps = sum(r.plant_steps for r in results.values())
    summary = {"samples": steps + validation_steps, "identification_steps": steps, "validation_steps": validation_steps,
               "train_time_s": time.perf_counter() - started, "rmse": scores[best],
               "itae": results[best].mean("itae"), "adaptation_rate": float(best.split("=")[1]),
               "validation_rates": scores, "scales": scales}
    return candidates[best], summary


__all__ = ["AdaptiveController", "adaptation_gain", "build_adaptive", "critical_stiffness", "prediction_term"]
