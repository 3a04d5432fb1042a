"""PlanarArm against a numerical Euler-Lagrange derivation, and PlanarArmEnv with the true-model controller."""
import math

import pytest
import torch
from torch.func import grad, hessian, jacfwd, jvp, vmap

from llearn_torchrl.envs.planar import PlanarArm, PlanarArmEnv, planar_trajectory
from llearn_torchrl.envs.rigid_body import TwoLinkArm
from llearn_torchrl.envs.trajectories import SineTrajectory
from llearn_torchrl.evaluation import evaluate_tracking
from llearn_torchrl.modules import LyapunovController

F64 = torch.float64


# ----------------------------------------------------------------- the reference derivation, independent of planar.py
def _arm_parameters(n: int, generator: torch.Generator) -> dict:
    """Random, distinct per-link parameters (a uniform rod's inertia on odd links, a given one on even links)."""
    rand = lambda lo, hi: lo + (hi - lo) * torch.rand(n, generator=generator, dtype=F64)  # noqa: E731
    masses, lengths = rand(0.5, 2.0), rand(0.3, 1.2)
    inertias = torch.where(torch.arange(n) % 2 == 0, masses * lengths**2 / 12, rand(0.0, 0.2))
    return dict(masses=masses, lengths=lengths, inertias=inertias, payload=0.4, gravity_constant=9.81)


def _kinematics(q: torch.Tensor, p: dict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Centres of mass ``[n, 2]``, link orientations ``[n]`` and the tip ``[2]``, walking the chain joint by joint."""
    joint, angle = torch.zeros(2, dtype=q.dtype), torch.zeros((), dtype=q.dtype)
    centres, angles = [], []
    for i in range(q.shape[-1]):
        angle = angle + q[i]  # each joint relative to the previous link; the first from the downward vertical
        down = torch.stack([torch.sin(angle), -torch.cos(angle)])  # the link's direction: (0, -1) at angle 0, CCW
        centres.append(joint + 0.5 * p["lengths"][i] * down)
        angles.append(angle)
        joint = joint + p["lengths"][i] * down
    return torch.stack(centres), torch.stack(angles), joint


def _potential(q, p):
    centres, _, tip = _kinematics(q, p)
    return p["gravity_constant"] * ((p["masses"] * centres[:, 1]).sum() + p["payload"] * tip[1])


def _lagrangian(q, qdot, p):
    """``L = T - P`` with ``T`` from the velocities of the kinematics (a jvp), nothing taken from the closed form."""
    (_, _, _), (v_centres, omegas, v_tip) = jvp(lambda x: _kinematics(x, p), (q,), (qdot,))
    kinetic = 0.5 * ((p["masses"] * v_centres.pow(2).sum(-1)).sum() + (p["inertias"] * omegas**2).sum())
    kinetic = kinetic + 0.5 * p["payload"] * v_tip.pow(2).sum()
    return kinetic - _potential(q, p)


def _reference_terms(q, qdot, p):
    """``D = d2L/dqdot2``, ``C`` from the Christoffel symbols of ``dD/dq`` and ``G = dP/dq``, for one state."""
    mass = lambda x: hessian(_lagrangian, argnums=1)(x, qdot, p)  # noqa: E731  (T is quadratic in qdot)
    D = mass(q)
    dD = jacfwd(mass)(q)  # dD[i, j, k] = dD_ij / dq_k
    christoffel = 0.5 * (dD + dD.permute(0, 2, 1) - dD.permute(2, 0, 1))  # c_ijk = (d_k D_ij + d_j D_ik - d_i D_jk) / 2
    C = christoffel @ qdot
    G = grad(_potential)(q, p)
    return D, C, G


def _reference_generalised_force(q, qdot, qddot, p):
    """``d/dt (dL/dqdot) - dL/dq`` along ``(qdot, qddot)``."""
    momentum = lambda x, v: grad(_lagrangian, argnums=1)(x, v, p)  # noqa: E731
    _, momentum_rate = jvp(momentum, (q, qdot), (qdot, qddot))
    return momentum_rate - grad(_lagrangian, argnums=0)(q, qdot, p)


def _random_states(n, batch, generator, dtype=F64):
    q = (2 * torch.rand(batch, n, generator=generator, dtype=F64) - 1) * math.pi
    qdot, qddot = 2 * torch.randn(2, batch, n, generator=generator, dtype=F64)
    return q.to(dtype), qdot.to(dtype), qddot.to(dtype)


def _arm(p: dict) -> PlanarArm:
    return PlanarArm(len(p["masses"]), p["masses"].tolist(), p["lengths"].tolist(), p["inertias"].tolist(),
                     payload=p["payload"], gravity_constant=p["gravity_constant"])


# ----------------------------------------------------------------------------------------------------- the plant
@pytest.mark.parametrize("n", [2, 3, 5])
def test_terms_match_euler_lagrange(n):
    gen = torch.Generator().manual_seed(n)
    p = _arm_parameters(n, gen)
    q, qdot, qddot = _random_states(n, 16, gen)
    D_ref, C_ref, G_ref = vmap(lambda a, b: _reference_terms(a, b, p))(q, qdot)
    D, C, G = _arm(p).terms(q, qdot)
    torch.testing.assert_close(D, D_ref, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(C, C_ref, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(G, G_ref, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("n", [2, 3, 5])
def test_equations_of_motion_match_euler_lagrange(n):
    gen = torch.Generator().manual_seed(10 + n)
    p = _arm_parameters(n, gen)
    arm = _arm(p)
    q, qdot, qddot = _random_states(n, 16, gen)
    u_ref = vmap(lambda a, b, c: _reference_generalised_force(a, b, c, p))(q, qdot, qddot)
    D, C, G = arm.terms(q, qdot)
    u_terms = (D @ qddot.unsqueeze(-1) + C @ qdot.unsqueeze(-1)).squeeze(-1) + G
    torch.testing.assert_close(u_terms, u_ref, rtol=1e-11, atol=1e-11)
    torch.testing.assert_close(arm.inverse_dynamics(q, qdot, qddot), u_ref, rtol=1e-11, atol=1e-11)
    torch.testing.assert_close(arm.forward_dynamics(q, qdot, u_ref), qddot, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("n", [2, 4, 6])
def test_ddot_minus_two_c_is_skew_and_d_is_positive_definite(n):
    gen = torch.Generator().manual_seed(20 + n)
    arm = _arm(_arm_parameters(n, gen))
    q, qdot, _ = _random_states(n, 32, gen)
    D, C, _ = arm.terms(q, qdot)
    _, D_dot = jvp(arm.mass_matrix, (q,), (qdot,))
    N = D_dot - 2 * C
    torch.testing.assert_close(N, -N.mT, rtol=0, atol=1e-12)
    torch.testing.assert_close(D, D.mT, rtol=0, atol=1e-12)
    assert (torch.linalg.eigvalsh(D) > 0).all()


@pytest.mark.parametrize("payload", [0.0, 0.7])
@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_two_links_are_the_papers_arm(payload, dtype):
    gen = torch.Generator().manual_seed(3)
    q, qdot, u = _random_states(2, 64, gen, dtype)
    planar, paper = PlanarArm(2, masses=1, lengths=1, inertias=0.083, payload=payload), TwoLinkArm(payload=payload)
    tol = dict(rtol=1e-5, atol=1e-5) if dtype == torch.float32 else dict(rtol=1e-12, atol=1e-12)
    for ours, theirs in zip(planar.terms(q, qdot), paper.terms(q, qdot)):
        assert ours.dtype == dtype
        torch.testing.assert_close(ours, theirs, **tol)
    torch.testing.assert_close(planar.forward_dynamics(q, qdot, u), paper.forward_dynamics(q, qdot, u), **tol)
    torch.testing.assert_close(planar.inverse_dynamics(q, qdot, u), paper.inverse_dynamics(q, qdot, u), **tol)


def test_batch_shapes_and_rod_inertia():
    arm = PlanarArm(3, masses=[1.0, 2.0, 3.0], lengths=0.5)
    torch.testing.assert_close(arm.inertias, torch.tensor([1.0, 2.0, 3.0], dtype=F64) * 0.25 / 12)
    q = torch.randn(2, 5, 3)
    D, C, G = arm.terms(q, q)
    assert D.shape == C.shape == (2, 5, 3, 3) and G.shape == (2, 5, 3)
    assert arm.forward_dynamics(q, q, q).shape == arm.inverse_dynamics(q, q, q).shape == (2, 5, 3)
    assert arm.forward_dynamics(q[0, 0], q[0, 0], q[0, 0]).shape == (3,)


def test_gravity_torque_and_default_limit():
    arm = PlanarArm(2, inertias=0.083)
    # stretched out sideways: joint 1 carries (0.5 + 1.0 + 0.5) kg m of first moment, joint 2 0.5 kg m
    torch.testing.assert_close(arm.max_gravity_torque(), torch.tensor([2.0, 0.5], dtype=F64) * 9.81)
    torch.testing.assert_close(arm.max_gravity_torque(), arm.gravity(torch.tensor([math.pi / 2, 0.0], dtype=F64)))
    assert arm.default_torque_limit() == pytest.approx(29.43)  # the paper's arm: 30 N m
    q = (torch.rand(1000, 4, dtype=F64) * 2 - 1) * math.pi
    heavy = PlanarArm(4, masses=[2.0, 1.5, 1.0, 0.5], payload=0.3)
    assert (heavy.gravity(q).abs() <= heavy.max_gravity_torque() + 1e-9).all()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(n_links=0), "n_links: expected an integer >= 1, got 0"),
        (dict(n_links=2.5), "n_links: expected an integer >= 1, got 2.5"),
        (dict(n_links=3, masses=[1.0, 2.0]), "masses: expected a scalar or 3 values"),
        (dict(n_links=2, lengths=[1.0, -1.0]), "expected masses > 0 and lengths > 0"),
        (dict(n_links=2, masses=0.0), "expected masses > 0 and lengths > 0"),
        (dict(n_links=2, inertias=-0.1), "inertias: expected values >= 0"),
        (dict(n_links=2, payload=-1.0), "payload: expected a finite mass >= 0, got -1.0"),
        (dict(n_links=2, payload=math.inf), "payload: expected a finite mass >= 0, got inf"),
        (dict(n_links=2, masses=math.nan), "masses: expected finite values"),
        (dict(n_links=2, gravity_constant=math.inf), "gravity_constant: expected a finite value"),
    ],
)
def test_argument_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PlanarArm(**kwargs)


def test_env_argument_validation():
    with pytest.raises(ValueError, match="trajectory has 2 coordinates but the system has 3"):
        PlanarArmEnv(3, SineTrajectory(0.1, 1.0, duration=1.0, n_dof=2))
    with pytest.raises(ValueError, match="expected one of"):
        PlanarArmEnv(3, "quintic")
    with pytest.raises(ValueError, match="expected gravity_constant != 0"):
        PlanarArmEnv(2, gravity_constant=0.0)
    assert PlanarArmEnv(2, gravity_constant=0.0, torque_limit=5.0).action_high.tolist() == [5.0, 5.0]


# ------------------------------------------------------------------------------------------------------- the env
def test_env_batched_rollout():
    env = PlanarArmEnv(4, batch_size=3, torque_limit=[40.0, 30.0, 20.0, 10.0], friction=0.1)
    assert env.coordinate_names == ("q1", "q2", "q3", "q4") and env.trajectory_name == "sine"
    assert env.horizon == 960 and env.action_high.tolist() == [40.0, 30.0, 20.0, 10.0]
    rollout = env.rollout(6)
    assert rollout["next", "q"].shape == rollout["next", "qddot_true"].shape == (3, 6, 4)
    assert rollout["observation"].shape == (3, 6, 17) and torch.isfinite(rollout["next", "q"]).all()
    default = PlanarArmEnv(3)
    assert default.batch_size == () and default.action_high.tolist() == pytest.approx([66.2175] * 3)
    torch.testing.assert_close(default.trajectory.frequency, torch.tensor([1.0, 1.3, 1.6], dtype=F64))


def test_true_model_controller_tracks_the_default_reference():
    env = PlanarArmEnv(3, planar_trajectory(3, duration=2.5))
    limit = env.system.default_torque_limit()
    # H proportional to the mass matrix at rest (every mode decays at 10/s): the paper's scalar H = 5 is unstable at
    # 48 Hz from 3 links, where the light distal mode's gain H / lambda_min(D) ~ 130/s exceeds what the period allows
    H = 10.0 * PlanarArm(3).mass_matrix(torch.zeros(3, dtype=F64))
    controller = LyapunovController(PlanarArm(3), Lambda=20.0, H=H, action_low=-limit, action_high=limit)
    metrics, rollout = evaluate_tracking(env, controller)
    assert rollout.shape == (env.horizon,) == (120,)
    error = (rollout["next", "q"] - rollout["next", "q_ref"]).abs()
    assert metrics["rmse"] < 3e-3 and error[-24:].max() < 2e-3, metrics
    assert rollout["action"].abs().max() < 0.6 * limit  # the default limit leaves headroom on the default reference


def test_the_inverse_inertia_fit_recovers_the_chains_inertia_where_the_forward_fit_shrinks_it():
    """Open-loop excitation of the 3-link arm as the identification does it (15 % of the limits, bursts of 12
    steps, seed 3), 1,600 steps: the constant inertia fitted as acceleration on force lies within 20 % of the true
    mean D's diagonal, the forward fit (force on acceleration) well below it (measured 2026-12-18, as ratios to the
    truth: inverse 0.93, 0.95, 0.91; forward 0.17, 0.22, 0.52; at a default run's 400 steps the inverse fit's seeds
    3-5 spread over 0.79-1.53). The true model is the yardstick only."""
    from llearn_torchrl.envs.registry import make_task
    from llearn_torchrl.trainers.identification import estimate_scales, excitation_samples

    task = make_task("planar", {"n_links": 3})
    env = task.env("random_mix", batch_size=8)
    sigma = (0.15 * env.action_high).tolist()  # algo.noise_fraction of the limits
    samples = excitation_samples(task, "random_mix", 1600, sigma, systems=8, seed=3, env_kwargs={"max_tracking_error": 1.0})
    truth = task.true_model().mass_matrix(samples[0]).mean(0).diagonal()
    fits = {fit: torch.tensor(estimate_scales(*samples, inertia_fit=fit)["diagonal_inertia"]) / truth
            for fit in ("forward", "inverse")}
    assert ((fits["inverse"] > 0.8) & (fits["inverse"] < 1.2)).all(), fits
    assert (fits["forward"] < 0.6).all(), fits
