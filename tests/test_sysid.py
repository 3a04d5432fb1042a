"""The "structure known" peers (issue 9, items 2-3): the rigid-body regressors, the consistent least-squares fit,
``algo=sysid`` and ``algo=adaptive`` on tiny budgets."""
import pytest
import torch
from _cli import run_in_process

from llearn_torchrl.envs import CrazyflieAttitude, SineTrajectory, TwoLinkArm
from llearn_torchrl.envs.crazyflie import euler_rate_matrix
from llearn_torchrl.envs.planar import PlanarArm
from llearn_torchrl.models.rigid_body import AttitudeRegressor, PlanarArmRegressor, fit_inertial_parameters

torch.set_num_threads(1)


def _planar_urdf(masses, lengths, com, inertias) -> str:
    """A planar chain in the URDF's x-y plane, joints about z, hanging along -y at q = 0 (the PlanarArm's
    conventions with gravity along -y): link i's centre of mass at (c_y, -c_x) in its frame."""
    links = ['<link name="base"/>']
    joints = []
    for i, (m, l_prev, (cx, cy), ic) in enumerate(zip(masses, [0.0] + list(lengths[:-1]), com, inertias)):
        links.append(f'<link name="l{i}"><inertial><origin xyz="{cy} {-cx} 0"/><mass value="{m}"/>'
                     f'<inertia ixx="1" iyy="1" izz="{ic}" ixy="0" ixz="0" iyz="0"/></inertial></link>')
        parent = "base" if i == 0 else f"l{i - 1}"
        joints.append(f'<joint name="j{i}" type="revolute"><parent link="{parent}"/><child link="l{i}"/>'
                      f'<origin xyz="0 {-l_prev} 0"/><axis xyz="0 0 1"/>'
                      '<limit lower="-10" upper="10" effort="100" velocity="100"/></joint>')
    return f'<robot name="planar">{"".join(links)}{"".join(joints)}</robot>'


def test_planar_regressor_matches_pinocchio_on_a_generated_urdf():
    pin = pytest.importorskip("pinocchio")  # the [sysid] extra; the regressor itself is pure torch
    gen = torch.Generator().manual_seed(0)
    n = 3
    masses, lengths = (0.5 + torch.rand(n, generator=gen)).tolist(), (0.5 + torch.rand(n, generator=gen)).tolist()
    com = (0.3 * torch.randn(n, 2, generator=gen)).tolist()  # off the link axis too: the gamma (sine) terms
    inertias = (0.05 + 0.1 * torch.rand(n, generator=gen)).tolist()
    model = pin.buildModelFromXML(_planar_urdf(masses, lengths, com, inertias))
    model.gravity.linear[:] = [0.0, -9.81, 0.0]
    data = model.createData()
    theta = torch.tensor([[m, m * cx, m * cy, ic + m * (cx * cx + cy * cy)]
                          for m, (cx, cy), ic in zip(masses, com, inertias)], dtype=torch.float64).flatten()
    regressor = PlanarArmRegressor(lengths).double()
    for q, v, a in torch.randn(4, 3, n, generator=gen, dtype=torch.float64):
        tau = pin.rnea(model, data, q.numpy(), v.numpy(), a.numpy())
        Y_pin = pin.computeJointTorqueRegressor(model, data, q.numpy(), v.numpy(), a.numpy())
        pi_pin = torch.cat([torch.as_tensor(model.inertias[i + 1].toDynamicParameters()) for i in range(n)])
        ours = regressor(q, v, v, a) @ theta
        torch.testing.assert_close(ours, torch.as_tensor(tau), rtol=1e-9, atol=1e-9)
        torch.testing.assert_close(ours, torch.as_tensor(Y_pin) @ pi_pin, rtol=1e-9, atol=1e-9)


def _parameters(arm: PlanarArm) -> torch.Tensor:
    """The true parameters of a PlanarArm in the regressor's layout (the payload part of the last link)."""
    rows = []
    for i in range(arm.n_links):
        m, length, inertia = float(arm.masses[i]), float(arm.lengths[i]), float(arm.inertias[i])
        mass, first, about_joint = m, m * length / 2, inertia + m * length**2 / 4
        if i == arm.n_links - 1:
            mass, first, about_joint = mass + arm.payload, first + arm.payload * length, about_joint + arm.payload * length**2
        rows.append([mass, first, 0.0, about_joint])
    return torch.tensor(rows, dtype=torch.float64).flatten()


@pytest.mark.parametrize("n", [1, 3])
def test_planar_regressor_is_the_plants_dynamics(n):
    gen = torch.Generator().manual_seed(n)
    arm = PlanarArm(n, masses=(0.5 + torch.rand(n, generator=gen)).tolist(), payload=0.4)
    regressor, theta = PlanarArmRegressor(arm.lengths).double(), _parameters(arm)
    q, qdot, qdot_r, qddot_r = torch.randn(4, 6, n, generator=gen, dtype=torch.float64)
    torch.testing.assert_close(regressor(q, qdot, qdot_r, qddot_r) @ theta, arm.tracking_force(q, qdot, qdot_r, qddot_r))
    torch.testing.assert_close(regressor.tracking_force(q, qdot, qdot_r, qddot_r, theta),
                               arm.tracking_force(q, qdot, qdot_r, qddot_r))
    for ours, plant in zip(regressor.terms(q, qdot, theta), arm.terms(q, qdot)):
        torch.testing.assert_close(ours, plant)


def test_attitude_regressor_with_a_full_inertia_is_eulers_equations():
    gen = torch.Generator().manual_seed(0)
    J = torch.tensor([[2.0, 0.3, -0.2], [0.3, 1.5, 0.1], [-0.2, 0.1, 2.5]], dtype=torch.float64)
    theta = torch.stack([J[0, 0], J[1, 1], J[2, 2], J[0, 1], J[0, 2], J[1, 2]])
    q, qdot, qddot = 0.6 * torch.randn(3, 8, 3, generator=gen, dtype=torch.float64)
    M = euler_rate_matrix(q)
    omega = (M @ qdot.unsqueeze(-1)).squeeze(-1)
    eps = 1e-6  # omega-dot = d/dt (W qdot) by a central difference along the motion
    ahead = (euler_rate_matrix(q + eps * qdot) @ (qdot + eps * qddot).unsqueeze(-1)).squeeze(-1)
    behind = (euler_rate_matrix(q - eps * qdot) @ (qdot - eps * qddot).unsqueeze(-1)).squeeze(-1)
    omega_dot = (ahead - behind) / (2 * eps)
    tau_b = omega_dot @ J + torch.linalg.cross(omega, omega @ J)
    expected = (M.mT @ tau_b.unsqueeze(-1)).squeeze(-1)
    torch.testing.assert_close(AttitudeRegressor().double()(q, qdot, qdot, qddot) @ theta, expected, rtol=1e-6, atol=1e-6)


def test_fit_is_physical_where_least_squares_is_not():
    """Forces of an inertia no body has (diag(1, 1, 3) breaks the triangle inequality J_z <= J_x + J_y): least
    squares returns it, the fit stays on the physical set and as close to the data as that allows."""
    gen = torch.Generator().manual_seed(0)
    regressor = AttitudeRegressor().double()
    q, qdot, qddot = 0.5 * torch.randn(3, 100, 3, generator=gen, dtype=torch.float64)
    u = CrazyflieAttitude([1.0, 1.0, 3.0]).double().inverse_dynamics(q, qdot, qddot)
    fit = fit_inertial_parameters(regressor, q, qdot, qddot, u)
    assert not fit["ls_physical"] and fit["rank"] == 6
    torch.testing.assert_close(fit["theta_ls"], torch.tensor([1.0, 1.0, 3.0, 0.0, 0.0, 0.0], dtype=torch.float64))
    eig = torch.linalg.eigvalsh(regressor.inertia(fit["theta"]))
    assert eig.min() > 0 and eig.sum() - 2 * eig.max() >= -1e-9  # positive definite, triangle inequality
    assert 0 < fit["relative_residual"] < 0.5


def test_fit_recovers_the_arm_from_its_own_samples():
    gen = torch.Generator().manual_seed(1)
    q, qdot, qddot = torch.randn(3, 300, 2, generator=gen, dtype=torch.float64)
    arm = TwoLinkArm()
    fit = fit_inertial_parameters(PlanarArmRegressor([1.0, 1.0]), q, qdot, qddot, arm.inverse_dynamics(q, qdot, qddot))
    assert fit["relative_residual"] < 1e-6 and fit["rank"] < 8  # link 1's mass is not identifiable apart
    D_fit = PlanarArmRegressor([1.0, 1.0]).double().terms(q, qdot, fit["theta"])[0]
    torch.testing.assert_close(D_fit, arm.mass_matrix(q), rtol=1e-5, atol=1e-6)


def test_sysid_run_matches_the_oracle_and_counts_its_excitation(tmp_path):
    common = ["+env=arm2dof", "env.test_trajectories=[quintic]", "logger=none", "plot=false", "progress=false"]
    sysid = run_in_process(tmp_path / "sysid", *common, "algo=sysid", "collector.total_frames=480",
                           "algo.build.identification_fraction=1.0")
    oracle = run_in_process(tmp_path / "oracle", *common, "algo=oracle")
    assert sysid["samples"] == sysid["identification_steps"] == 480 and sysid["least_squares_physical"] in (True, False)
    assert sysid["test"]["quintic"]["rmse"] < 1.1 * oracle["test"]["quintic"]["rmse"]
    assert (tmp_path / "sysid" / "stability.json").is_file()


def test_adaptive_run_tracks_and_counts_every_step(tmp_path):
    result = run_in_process(tmp_path, "+env=arm2dof", "algo=adaptive", "collector.total_frames=1200",
                            "algo.build.rates=[0.1]", "env.test_trajectories=[fast_sine]", "logger=none",
                            "plot=false", "progress=false")
    # the excitation and one rollout of each validation reference (validation_sine, validation_move)
    assert result["adaptation_rate"] == 0.1 and result["samples"] == 48 + 2 * 240
    assert result["gains"]["normalisation"] > 0
    # without the normaliser or without the composite term it loses track here (0.3-0.6 rad, docs/baselines.md)
    assert result["test"]["fast_sine"]["rmse"] < 0.005


def _arm_law(**kwargs):
    """The adaptive law on the paper's arm at the true parameters (a plumbing check: the tests may read the plant),
    with a fast rate: the gains of the rule's size at 48 Hz."""
    from llearn_torchrl.baselines.adaptive import AdaptiveController

    regressor = PlanarArmRegressor([1.0, 1.0])
    theta = torch.tensor([1.0, 0.5, 0.0, 0.083 + 0.25, 1.0, 0.5, 0.0, 0.083 + 0.25])
    return theta, AdaptiveController(regressor, theta, 24.0, torch.tensor([[50.0, 16.0], [16.0, 7.0]]),
                                     20.0 * torch.eye(8), floor=1e-3, action_low=-30.0, action_high=30.0, **kwargs)


@pytest.mark.parametrize("normalised", [False, True])
def test_adaptive_update_is_bounded_only_when_normalised(normalised):
    """The arm's sine starts off its reference's velocity: the plain Euler step of Gamma Y^T s, with Y quadratic in
    that transient (qddot_r = qddot_d + Lambda qdot-tilde), throws the estimate far from the true parameters in a few
    steps; the normaliser bounds the step's stiffness, and the estimate stays near them."""
    from llearn_torchrl.baselines.adaptive import critical_stiffness
    from llearn_torchrl.envs import Arm2DOFEnv
    from llearn_torchrl.evaluation import evaluate_controllers

    H = torch.tensor([[50.0, 16.0], [16.0, 7.0]])  # as build_adaptive's: the step never stiffer than critical
    nu = 1 / (2 * critical_stiffness(H, TwoLinkArm().mass_matrix(torch.zeros(1, 2))[0])) if normalised else 0.0
    theta, law = _arm_law(normalisation=nu)
    env = Arm2DOFEnv(SineTrajectory(0.5, [1.0, 1.5], 6 / 48, n_dof=2), batch_size=1)
    final = {}
    step = law.step

    def recording(*args):
        u, final["theta"] = step(*args)
        return u, final["theta"]

    law.step = recording
    evaluate_controllers(env, {"adaptive": law}, ["sine"])
    drift = float((final["theta"][0] - theta).norm() / theta.norm())
    assert (drift < 0.5) if normalised else (drift > 5.0), drift


def test_adaptive_prediction_term_relaxes_to_the_recorded_forces():
    """With the tracking error at zero only the composite term moves the estimate: from theta_hat(0) = 0 it
    relaxes at the prediction rate to parameters that reproduce the recorded forces (the base parameters)."""
    from llearn_torchrl.baselines.adaptive import prediction_term

    gen = torch.Generator().manual_seed(0)
    q, qdot, qddot = torch.randn(3, 200, 2, generator=gen)
    u = TwoLinkArm().inverse_dynamics(q, qdot, qddot)
    regressor = PlanarArmRegressor([1.0, 1.0])
    _, law = _arm_law(prediction=prediction_term(regressor, (q, qdot, qddot, u), 8.0))
    theta = regressor.project(torch.zeros(1, 8), 1e-3)
    on_reference = q[:1], qdot[:1], q[:1], qdot[:1], qddot[:1]
    for _ in range(96):  # 2 s at 48 Hz: 16 time constants of the 8 / s relaxation
        _, theta = law.step(*on_reference, theta)
    predicted = regressor(q, qdot, qdot, qddot) @ theta[0]
    assert float((predicted - u).norm() / u.norm()) < 0.02
