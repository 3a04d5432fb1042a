r"""``algo=sysid``: least-squares rigid-body identification with the kinematics known, then eq. (19) on the fit.

The "structure known" anchor of issue 9. The plant is excited open-loop on the training reference
(:func:`~llearn_torchrl.trainers.excite`: Gaussian forces in short bursts, as the identification phase of
``algo=llearn`` and ``algo=modelfree``), the accelerations are the finite differences of the recorded velocities
(the samples :class:`~llearn_torchrl.objectives.DeLaNLoss` trains on, with the force actually applied), and the
inertial parameters :math:`\theta` of :math:`u = Y(q, \dot q, \ddot q)\,\theta` are fitted by least squares,
physically consistent (:func:`~llearn_torchrl.models.rigid_body.fit_inertial_parameters`). The fitted
:class:`~llearn_torchrl.models.rigid_body.RigidBodyModel` then drives the same
:class:`~llearn_torchrl.modules.LyapunovController` with the same gain rule (:func:`~llearn_torchrl.modules.lyapunov_gains`
on the fitted model, as ``algo=llearn`` on its DeLaN). Every excitation step counts in ``samples``.

What the method is told: the kinematics (:func:`regressor_for`: link lengths and gravity for the planar arms, the
Euler-angle kinematics for the Crazyflie), never an inertial parameter of the true model.
"""
from __future__ import annotations

import time

import torch

from llearn_torchrl.envs.tracking import TrackingEnvBase
from llearn_torchrl.models.rigid_body import AttitudeRegressor, PlanarArmRegressor, RigidBodyModel, fit_inertial_parameters
from llearn_torchrl.modules.gains import lyapunov_gains
from llearn_torchrl.trainers.factories import make_controller
from llearn_torchrl.trainers.identification import excitation_samples


def regressor_for(env: TrackingEnvBase) -> PlanarArmRegressor | AttitudeRegressor:
    """The regressor family of ``env``'s plant, from its kinematics only (no inertial parameter is read).

    Planar arms (:class:`~llearn_torchrl.envs.PlanarArmEnv`, :class:`~llearn_torchrl.envs.Arm2DOFEnv`): the link
    lengths and :math:`g`; the Crazyflie (:class:`~llearn_torchrl.envs.CrazyflieEnv`): the Euler-angle attitude.

    Examples:
        >>> from llearn_torchrl.envs import Arm2DOFEnv
        >>> regressor_for(Arm2DOFEnv("sine")).n_parameters
        8
    """
    from llearn_torchrl.envs.crazyflie import CrazyflieEnv
    from llearn_torchrl.envs.planar import PlanarArm
    from llearn_torchrl.envs.rigid_body import TwoLinkArm

    system = getattr(env, "system", None)
    if isinstance(system, PlanarArm):
        return PlanarArmRegressor(system.lengths.tolist(), system.g)
    if isinstance(system, TwoLinkArm):  # link 2's length never enters: its centre of mass is a fitted parameter
        return PlanarArmRegressor([system.l1, 1.0], system.g)
    if isinstance(env, CrazyflieEnv):
        return AttitudeRegressor()
    raise ValueError(f"sysid/adaptive: no rigid-body regressor for {type(env).__name__} (system "
                     f"{type(system).__name__}); expected a planar arm (arm2dof, planar) or the Crazyflie.")


def reference_samples(task, name: str, members: int = 16, times: int = 32) -> tuple[torch.Tensor, ...]:
    """``(q, qdot, qddot)`` of the reference ``name`` (a family draws ``members``) at ``times`` instants each,
    ``[members * times, n]``: the states a gain rule may average over (no plant step)."""
    ref = task.reference(name, batch_size=(members,))
    t = torch.linspace(0, ref.duration, times, dtype=torch.float64)
    shape = (*ref.batch_shape, 1)
    values = [ref(ti.expand(shape).clone()) if ref.batch_shape else ref(ti.reshape(1, 1)) for ti in t]
    return tuple(torch.stack([v[k] for v in values], -2).reshape(-1, ref.n_dof).float() for k in range(3))


def build_sysid(*, task, roles, env, total_frames, gains, gain_settings, alpha, seed, logger=None, out_dir=None,
                identification_fraction: float = 0.1, noise_fraction: float = 0.15, num_envs: int = 8,
                fit_iterations: int = 200):
    """``algo=sysid`` (the ``build`` of ``configs/algo/sysid.yaml``): excite, fit, and eq. (19) on the fit.

    ``identification_fraction`` of ``total_frames`` (rounded to whole batches of ``num_envs`` systems) is spent on
    excitation with forces of ``noise_fraction`` of the actuator limits; the gains are ``gains`` if given, else the
    rule (``gain_settings``) on the fitted model at the training reference's configurations. Returns
    ``(controller, summary)``; ``summary`` carries the fitted parameters and the fit's diagnostics.

    Examples:
        >>> from llearn_torchrl.envs.registry import make_task
        >>> task = make_task("arm2dof")
        >>> roles = {"train": "random_sine", "validation": ["validation_sine"], "test": ["sine"]}
        >>> controller, summary = build_sysid(task=task, roles=roles, env=task.env("sine"), total_frames=960,
        ...                                   gains=None, gain_settings={}, alpha=(5.0, 0.1, 1.0), seed=0)
        >>> summary["samples"], summary["fit_rank"]
        (96, 6)
    """
    if not 0 < identification_fraction <= 1:
        raise ValueError(f"algo.build.identification_fraction: expected a share in (0, 1], got {identification_fraction}.")
    started = time.perf_counter()
    steps = max(int(round(identification_fraction * total_frames / num_envs)) * num_envs, num_envs)
    q, qdot, qddot, u = excitation_samples(task, roles["train"], steps, (noise_fraction * env.action_high.double()).tolist(),
                                           systems=num_envs, seed=seed)
    regressor = regressor_for(env)
    fit = fit_inertial_parameters(regressor, q, qdot, qddot, u, iterations=fit_iterations)
    model = RigidBodyModel(regressor, fit["theta"])
    if gains is None:
        gains = lyapunov_gains(model, reference_samples(task, roles["train"])[0], env.control_dt, **gain_settings)
    controller = make_controller(model, env, **gains, alpha=alpha)
    summary = {"samples": steps, "identification_steps": steps, "train_time_s": time.perf_counter() - started,
               "parameters": fit["theta"].tolist(), "least_squares_physical": fit["ls_physical"],
               "fit_relative_residual": fit["relative_residual"], "fit_rank": fit["rank"]}
    if logger is not None:
        logger.log_scalar("sysid/fit_relative_residual", fit["relative_residual"], step=steps)
    return controller, summary


__all__ = ["build_sysid", "reference_samples", "regressor_for"]
