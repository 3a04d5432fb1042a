"""Tests of the Crazyflie 2.0 attitude environment (PyBullet) and its rigid-body oracle model."""
from __future__ import annotations

import math

import pybullet as p
import pytest
import torch
from torchrl.envs.utils import check_env_specs

from llearn_torchrl.envs.crazyflie import (
    CF2X,
    CF2X_URDF,
    CrazyflieAttitude,
    CrazyflieEnv,
    CrazyflieParameters,
    body_rates_to_euler_rates,
    crazyflie_trajectory,
    euler_rate_matrix,
    euler_rates_to_body_rates,
    rotation_matrix,
)
from llearn_torchrl.envs.tracking import TrackingEnvBase
from llearn_torchrl.evaluation import evaluate_tracking
from llearn_torchrl.modules import LyapunovController

DT = 1 / 48


@pytest.fixture
def make_env():
    envs = []

    def make(*args, **kwargs):
        envs.append(CrazyflieEnv(*args, **kwargs))
        return envs[-1]

    yield make
    for env in envs:
        env.close()


def oracle(env, Lambda=30.0, H=6e-4):  # the gains of configs/env/crazyflie.yaml
    return LyapunovController(
        CrazyflieAttitude.from_urdf(), Lambda=Lambda, H=H, action_low=env.action_low, action_high=env.action_high
    )


def midpoint_samples(rollout):
    """``((q_k + q_k+1)/2, (qd_k + qd_k+1)/2, (qd_k+1 - qd_k)/dt, u_applied_k)`` along a single rollout."""
    q = torch.cat([rollout["q"][:1], rollout["next", "q"]]).double()
    qd = torch.cat([rollout["qdot"][:1], rollout["next", "qdot"]]).double()
    return (q[1:] + q[:-1]) / 2, (qd[1:] + qd[:-1]) / 2, (qd[1:] - qd[:-1]) / DT, rollout["next", "u_applied"].double()


# ------------------------------------------------------------------------------------------------ model
def test_urdf_mass_and_inertia_read_back(make_env):
    env = make_env()
    cid, body = env._clients[0], env._bodies[0]
    mass, _, inertia = p.getDynamicsInfo(body, -1, physicsClientId=cid)[:3]
    assert mass == pytest.approx(CF2X.mass, rel=1e-9)
    assert inertia == pytest.approx(CF2X.inertia, rel=1e-9)
    rotor_masses = [p.getDynamicsInfo(body, j, physicsClientId=cid)[0] for j in range(4)]
    assert rotor_masses == [0.0] * 4  # the whole 0.027 kg sits in the base
    assert CrazyflieAttitude.from_urdf(CF2X_URDF).inertia.tolist() == pytest.approx(CF2X.inertia, rel=1e-6)


def test_parameters_match_the_facts():
    assert CF2X.rotor_offset == pytest.approx(0.03253, abs=1e-5)
    assert CF2X.hover_rpm == pytest.approx(14476, rel=1e-3)
    assert CF2X.max_rpm == pytest.approx(22502, rel=1e-3)
    roll, pitch, yaw = CF2X.torque_limits
    assert roll == pitch == pytest.approx(8.6e-3, rel=0.01) and yaw == pytest.approx(3.3e-3, rel=0.01)


def test_euler_rate_conversion_round_trips():
    g = torch.Generator().manual_seed(0)
    span = torch.tensor([6.0, 2.4, 12.0], dtype=torch.float64)  # |pitch| < 1.2 rad, away from the singularity
    q = (torch.rand(256, 3, generator=g, dtype=torch.float64) - 0.5) * span
    qdot = torch.randn(256, 3, generator=g, dtype=torch.float64)
    omega = euler_rates_to_body_rates(q, qdot)
    torch.testing.assert_close(body_rates_to_euler_rates(q, omega), qdot)
    # The kinetic energy is the same in both coordinates: 1/2 qd^T D qd = 1/2 w^T J w.
    D = CrazyflieAttitude().double().mass_matrix(q)
    J = torch.tensor(CF2X.inertia, dtype=torch.float64)
    torch.testing.assert_close((qdot.unsqueeze(-2) @ D @ qdot.unsqueeze(-1)).flatten(), (J * omega**2).sum(-1))


def test_rotation_matrix_is_pybullets_convention():
    for q in ([0.3, -0.2, 1.1], [-1.0, 0.7, -2.5], [0.0, 0.0, 3.0]):
        expected = torch.tensor(p.getMatrixFromQuaternion(p.getQuaternionFromEuler(q)), dtype=torch.float64)
        torch.testing.assert_close(rotation_matrix(torch.tensor(q, dtype=torch.float64)).flatten(), expected)


def test_oracle_model_is_euler_equations_with_skew_property():
    model = CrazyflieAttitude().double()
    g = torch.Generator().manual_seed(1)
    q = torch.randn(64, 3, generator=g, dtype=torch.float64) * 0.6
    qd = torch.randn(64, 3, generator=g, dtype=torch.float64)
    qdd = torch.randn(64, 3, generator=g, dtype=torch.float64)
    D, C, G = model.terms(q, qd)
    assert torch.count_nonzero(G) == 0
    # D dot = dD/dq . qdot (directional derivative); D dot - 2 C must be skew-symmetric.
    _, Ddot = torch.func.jvp(model.mass_matrix, (q,), (qd,))
    N = Ddot - 2 * C
    torch.testing.assert_close(N, -N.transpose(-1, -2), atol=1e-18, rtol=0)
    # Euler's equations through u = W^T tau: omega_dot = W qdd + W_dot qd, tau = J omega_dot + omega x J omega.
    J = torch.tensor(CF2X.inertia, dtype=torch.float64)
    W = euler_rate_matrix(q)
    _, Wdot = torch.func.jvp(euler_rate_matrix, (q,), (qd,))
    omega = (W @ qd.unsqueeze(-1)).squeeze(-1)
    omega_dot = (W @ qdd.unsqueeze(-1) + Wdot @ qd.unsqueeze(-1)).squeeze(-1)
    tau = J * omega_dot + torch.linalg.cross(omega, J * omega)
    expected = (W.transpose(-1, -2) @ tau.unsqueeze(-1)).squeeze(-1)
    torch.testing.assert_close(model.inverse_dynamics(q, qd, qdd), expected)


def test_model_rejects_bad_input():
    with pytest.raises(ValueError, match="3 positive principal moments"):
        CrazyflieAttitude([1e-5, -1e-5, 2e-5])
    with pytest.raises(ValueError, match=r"shape \[\*B, 3\]"):
        CrazyflieAttitude().terms(torch.zeros(2, 2), torch.zeros(2, 2))


# ------------------------------------------------------------------------------------------ trajectories
def test_trajectories():
    step = crazyflie_trajectory("step")
    t = torch.tensor([[1.0], [3.0], [5.0], [7.0], [9.0]])
    torch.testing.assert_close(step(t)[0], torch.tensor(
        [[0.0, 0.0, 0.0], [0.2, 0.2, 0.0], [-0.2, 0.2, 0.0], [-0.2, -0.2, 0.0], [0.2, -0.2, 0.0]]))
    sine = crazyflie_trajectory("sine")
    q, qd, _ = sine(torch.tensor([[0.5]]))
    torch.testing.assert_close(q, torch.tensor([[0.2, 0.2 * math.sin(math.pi / 4), 0.1]]))
    torch.testing.assert_close(qd[0, 2], torch.tensor(0.2))
    assert step.duration == sine.duration == 10.0
    with pytest.raises(ValueError, match="expected one of"):
        crazyflie_trajectory("circle")


# ------------------------------------------------------------------------------------------- environment
@pytest.mark.parametrize("batch_size", [(), (2,)])
def test_check_env_specs(make_env, batch_size):
    check_env_specs(make_env("sine", batch_size=batch_size))


def test_env_rejects_bad_arguments():
    with pytest.raises(ValueError, match="multiple of sim_dt"):
        CrazyflieEnv(control_dt=1 / 50)
    with pytest.raises(ValueError, match="positive limits"):
        CrazyflieEnv(torque_limit=[0.01, 0.0, 0.003])
    with pytest.raises(ValueError, match="expected params' 0.03 kg"):
        CrazyflieEnv(params=CrazyflieParameters(mass=0.03))
    with pytest.raises(ValueError, match="3 coordinates"):
        CrazyflieEnv(crazyflie_trajectory("sine", amplitude=0.1, frequency=1.0, rate=0.0, n_dof=2))
    with pytest.raises(ValueError, match="altitude_reward"):
        CrazyflieEnv(altitude_reward=(0.2, 0.0))
    with pytest.raises(ValueError, match="max_tracking_error"):
        CrazyflieEnv(max_tracking_error=0.0)


def test_reward_adds_the_altitude_term(make_env):
    """Zero error at the 'step' start: w_p + w_v + w_z; tilted without compensation it sinks and the term falls."""
    env = make_env("step", reward_weights=(1.0, 0.2), altitude_reward=(0.5, 0.1))
    td = env.step(env.reset().set("action", torch.zeros(3)))
    assert float(td["next", "reward"]) == pytest.approx(1.7, abs=1e-3)
    env.tilt_compensation = False
    td = env.rollout(48, lambda td: td.set("action", torch.tensor([2e-5, 0.0, 0.0])), break_when_any_done=False)
    sunk = env.start_height - float(env.position[2])
    assert sunk > 0.01
    expected = TrackingEnvBase._reward(env, td["next"][-1]) + 0.5 * math.exp(-((sunk / 0.1) ** 2))
    torch.testing.assert_close(td["next", "reward"][-1], expected)


def test_lost_tracking_terminates_the_episode(make_env):
    """Full roll torque tips the drone past the bound within a second: terminated there, not truncated."""
    env = make_env("step", max_tracking_error=1.0)
    td = env.rollout(48, lambda td: td.set("action", torch.tensor([8e-3, 0.0, 0.0])))
    assert td.shape[-1] < 48 and td["next", "terminated"][-1].all() and not td["next", "truncated"].any()
    assert (td["next", "q"][-1] - td["next", "q_ref"][-1]).abs().max() > 1.0
    assert (td["next", "q"][:-1] - td["next", "q_ref"][:-1]).abs().max() <= 1.0


def test_hover_at_baseline_thrust_holds_altitude(make_env):
    """Zero generalised force for 1 s: altitude within 1 mm, attitude within 1e-6 rad, rotors at the hover rpm."""
    env = make_env("step")
    rollout = env.rollout(48, lambda td: td.set("action", torch.zeros(3)))
    assert rollout.shape[-1] == 48
    assert abs(float(env.position[2]) - env.start_height) < 1e-3
    assert rollout["next", "q"].abs().max() < 1e-6
    torch.testing.assert_close(rollout["next", "rpm"][-1], torch.full((4,), CF2X.hover_rpm), rtol=1e-4, atol=0)


def test_reset_is_deterministic(make_env):
    env = make_env("step")
    policy = oracle(env)
    first = env.rollout(24, policy)
    second = env.rollout(24, policy)
    assert torch.equal(first["next", "q"], second["next", "q"])


def test_state_is_kinematically_consistent(make_env):
    """Observed Euler rates integrate to the observed Euler angles: (q_k+1 - q_k)/dt ~ (qd_k + qd_k+1)/2."""
    env = make_env("sine", dtype=torch.float64)
    rollout = env.rollout(env.horizon, oracle(env))
    q = torch.cat([rollout["q"][:1], rollout["next", "q"]])
    qd = torch.cat([rollout["qdot"][:1], rollout["next", "qdot"]])
    mismatch = (q.diff(dim=0) / DT - (qd[1:] + qd[:-1]) / 2)[5:]  # after the start-up transient
    assert mismatch.abs().max() < 5e-3  # rates ~0.6 rad/s; trapezoid and integrator errors are ~1e-3


def test_lagrange_identity_on_simulated_data(make_env):
    """u_applied = D qdd + C qd + G of the rigid-body model on midpoint finite-difference samples.

    PyBullet's first-order integrator at 240 Hz leaves a residual of about 0.2-0.4 % here (0.6 % in other runs);
    the tolerance is 1 % of the force's norm over the rollout.
    """
    env = make_env("step", dtype=torch.float64)
    rollout = env.rollout(env.horizon, oracle(env))
    q, qd, qdd, u = midpoint_samples(rollout)
    u_model = CrazyflieAttitude.from_urdf().double().inverse_dynamics(q, qd, qdd)
    assert (u_model - u).norm() / u.norm() < 0.01


def test_u_applied_reports_rotor_saturation(make_env):
    """Commands beyond what the rotors give: u_applied is the clipped force, and it is the one that obeys eq. (4).

    The oracle with H = 1e-3 (the issue: "already saturates the rotors") and action limits wider than the rotors'
    on the step reference: most steps saturate; the applied force matches the model within 1 %, the commanded one
    misses by more than 5 %.
    """
    env = make_env("step", dtype=torch.float64, torque_limit=[0.02, 0.02, 0.01])
    rollout = env.rollout(env.horizon, oracle(env, Lambda=25.0, H=1e-3))
    q, qd, qdd, u = midpoint_samples(rollout)
    commanded = rollout["action"]
    saturated = (u - commanded).abs().max(-1).values > 1e-6
    assert saturated.double().mean() > 0.25
    assert (rollout["next", "rpm"] <= CF2X.max_rpm * (1 + 1e-9)).all() and (rollout["next", "rpm"] >= 0).all()
    u_model = CrazyflieAttitude().double().inverse_dynamics(q, qd, qdd)[saturated]
    u, commanded = u[saturated], commanded[saturated]
    assert (u_model - u).norm() / u.norm() < 0.01
    assert (u_model - commanded).norm() / commanded.norm() > 0.05


def test_yaw_is_unwrapped(make_env):
    env = make_env(crazyflie_trajectory("sine", rate=[0.0, 0.0, 0.6]))  # yaw reference reaches 6 rad
    metrics, rollout = evaluate_tracking(env, oracle(env))
    assert rollout["next", "q"][-1, 2] > 5.5
    assert metrics["rmse"] < 0.01


# ---------------------------------------------------------------------------------------------- oracle
# Measured (Lambda = 30, H = 6e-4): step RMSE 0.0445, ITAE 0.450; sine RMSE 0.00020, ITAE 0.0079.
@pytest.mark.parametrize(("trajectory", "max_rmse", "max_itae"), [("step", 0.07, 1.0), ("sine", 0.002, 0.05)])
def test_oracle_tracks(make_env, trajectory, max_rmse, max_itae):
    env = make_env(trajectory)
    metrics, rollout = evaluate_tracking(env, oracle(env))
    assert rollout.shape[-1] == env.horizon
    assert metrics["rmse"] < max_rmse and metrics["itae"] < max_itae, metrics
    assert abs(float(env.position[2]) - env.start_height) < 0.1  # flew on its thrust, nowhere near the ground


def test_thrust_exerts_no_torque_on_a_spinning_drone(make_env):
    """Zero generalised force while spinning: the world-frame angular momentum is conserved (regression test).

    Rotor forces applied on PyBullet's rotor links in LINK_FRAME fail this (about 30 % drift in 1 s); applied on the
    base at the rotor positions they pass.
    """
    env = make_env("step", dtype=torch.float64)
    cid, body = env._clients[0], env._bodies[0]
    omega_world = [0.5, -0.3, 0.2]
    J = torch.diag(torch.tensor(CF2X.inertia, dtype=torch.float64))
    momentum = J @ torch.tensor(omega_world, dtype=torch.float64)  # level: body = world axes
    td = env.reset()
    p.resetBaseVelocity(body, [0, 0, 0], omega_world, physicsClientId=cid)
    for _ in range(48):
        td = env.step(td.set("action", torch.zeros(3, dtype=torch.float64)))["next"]
    _, quat = p.getBasePositionAndOrientation(body, physicsClientId=cid)
    R = torch.tensor(p.getMatrixFromQuaternion(quat), dtype=torch.float64).reshape(3, 3)
    w = torch.tensor(p.getBaseVelocity(body, physicsClientId=cid)[1], dtype=torch.float64)
    momentum_end = R @ J @ R.T @ w
    assert (momentum_end - momentum).norm() / momentum.norm() < 1e-3


def test_the_agile_reference_discriminates_a_model_from_none(make_env):
    """The paper's references cannot tell a model from none: on the step the same law with D = C = G = 0 tracks as
    well as with the true model, so the bars above say nothing about a model. On the agile family (1 rad roll and
    pitch, yaw 2t), with the gains of the rule (sized at the training family's attitudes), the true model is at
    least 3x better than no model, so a check passed there does."""
    from llearn_torchrl.models import ModelFree
    from llearn_torchrl.modules import lyapunov_gains

    family = crazyflie_trajectory("random_attitude", batch_size=(16,))
    workspace = torch.cat([family(torch.full((16, 1), t))[0] for t in (0.5, 1.5, 2.5, 3.5, 4.5)])
    gains = lyapunov_gains(CrazyflieAttitude.from_urdf(), workspace, 1 / 48)

    def controller(model, env):
        return LyapunovController(model, **gains, action_low=env.action_low, action_high=env.action_high)

    scores = {}
    for name in ("agile_sine", "step"):
        env = make_env(name)
        for label, model in (("model", CrazyflieAttitude.from_urdf()), ("none", ModelFree(3))):
            ctrl = controller(model, env)
            scores[name, label] = evaluate_tracking(ctrl.wrap_env(env), ctrl)[0]["rmse"]
    assert 3 * scores["agile_sine", "model"] <= scores["agile_sine", "none"], scores
    assert scores["step", "none"] < 3 * scores["step", "model"], scores  # the paper's step does not discriminate
