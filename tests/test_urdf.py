"""Tests of the URDF manipulator environment (PyBullet) and its oracle model, on the KUKA iiwa of pybullet_data."""
from __future__ import annotations

import copy
import pickle

import pybullet as p
import pytest
import torch
from torchrl.envs.utils import check_env_specs

from llearn_torchrl.envs.trajectories import SineTrajectory
from llearn_torchrl.envs.urdf import IIWA_NOMINAL, URDFArm, URDFArmEnv, iiwa_trajectory, iiwa_urdf_path
from llearn_torchrl.evaluation import evaluate_tracking
from llearn_torchrl.modules import LyapunovController

IIWA = iiwa_urdf_path()
BACKENDS = ["pybullet", "pinocchio"]


def make_arm(backend):
    if backend == "pinocchio":
        pytest.importorskip("pinocchio", reason="pinocchio (pip install pin) is not installed")
    return URDFArm(IIWA, backend=backend)


@pytest.fixture
def make_env():
    envs = []

    def make(trajectory=None, **kwargs):
        envs.append(URDFArmEnv(IIWA, trajectory or iiwa_trajectory("sine", duration=2.0), **kwargs))
        return envs[-1]

    yield make
    for env in envs:
        env.close()


@pytest.fixture(scope="module")
def bullet():
    """A PyBullet client holding the iiwa as the env loads it, for PyBullet's own dynamics."""
    cid = p.connect(p.DIRECT)
    p.setGravity(0, 0, -9.81, physicsClientId=cid)
    body = p.loadURDF(IIWA, useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=cid)
    yield cid, body
    p.disconnect(physicsClientId=cid)


def random_states(m=16, seed=0):
    g = torch.Generator().manual_seed(seed)
    q = (torch.rand(m, 7, generator=g, dtype=torch.float64) - 0.5) * 3.0  # inside every joint's limits
    return q, torch.randn(m, 7, generator=g, dtype=torch.float64), torch.randn(m, 7, generator=g, dtype=torch.float64)


def zero_torque(td):
    td["action"] = torch.zeros(td.shape + (7,))
    return td


# ------------------------------------------------------------------------------------------------ model
def test_joints_and_limits_read_from_the_urdf():
    arm = URDFArm(IIWA, backend="pybullet")
    assert arm.joint_names == tuple(f"lbr_iiwa_joint_{i}" for i in range(1, 8))
    lower, upper = arm.position_limits
    assert upper.tolist() == pytest.approx([2.96706, 2.0944, 2.96706, 2.0944, 2.96706, 2.0944, 3.05433], abs=1e-5)
    assert (lower == -upper).all()
    assert arm.velocity_limits.tolist() == [10.0] * 7 and arm.effort_limits.tolist() == [300.0] * 7
    assert arm.urdf_damping.tolist() == [0.5] * 7  # <dynamics damping="0.5"> on every joint


@pytest.mark.parametrize("backend", BACKENDS)
def test_oracle_matches_pybullet_inverse_dynamics(backend, bullet):
    cid, body = bullet
    arm = make_arm(backend)
    q, qd, qdd = random_states()
    D, C, G = arm.terms(q, qd)
    assert D.dtype == torch.float64 and D.shape == (16, 7, 7) and C.shape == (16, 7, 7) and G.shape == (16, 7)
    tau = (D @ qdd.unsqueeze(-1) + C @ qd.unsqueeze(-1)).squeeze(-1) + G
    for i in range(16):
        ref = p.calculateInverseDynamics(body, q[i].tolist(), qd[i].tolist(), qdd[i].tolist(), physicsClientId=cid)
        mass = p.calculateMassMatrix(body, q[i].tolist(), physicsClientId=cid)
        assert tau[i].tolist() == pytest.approx(ref, abs=1e-9)
        assert D[i].numpy() == pytest.approx(torch.tensor(mass, dtype=torch.float64).numpy(), abs=1e-12)
    # batched over several leading dims, in q's dtype
    D32 = arm.terms(q[:6].reshape(2, 3, 7).float(), qd[:6].reshape(2, 3, 7).float())[0]
    assert D32.shape == (2, 3, 7, 7) and D32.dtype == torch.float32


def test_backends_agree_and_C_is_christoffel():
    pytest.importorskip("pinocchio")
    q, qd, _ = random_states(8, seed=1)
    pin_terms = URDFArm(IIWA, backend="pinocchio").terms(q, qd)
    bullet_terms = URDFArm(IIWA, backend="pybullet").terms(q, qd)  # C by polarisation: the Christoffel C
    for a, b in zip(pin_terms, bullet_terms):
        torch.testing.assert_close(a, b, atol=1e-10, rtol=0)


@pytest.mark.parametrize("backend", BACKENDS)
def test_Ddot_minus_2C_is_skew_symmetric(backend):
    arm = make_arm(backend)
    q, qd, _ = random_states(8, seed=2)
    h = 1e-6
    D_dot = (arm.mass_matrix(q + h * qd) - arm.mass_matrix(q - h * qd)) / (2 * h)
    S = D_dot - 2 * arm.coriolis(q, qd)
    assert (S + S.mT).abs().max() < 1e-7
    assert S.abs().max() > 1e-2  # not trivially zero


def test_oracle_copies_and_pickles():
    arm = URDFArm(IIWA)
    q, qd, _ = random_states(2)
    expected = arm.terms(q, qd)[2]
    for clone in (copy.deepcopy(arm), pickle.loads(pickle.dumps(arm))):
        torch.testing.assert_close(clone.terms(q, qd)[2], expected)


def test_oracle_rejects_bad_input(tmp_path):
    with pytest.raises(FileNotFoundError, match="expected a URDF file"):
        URDFArm(tmp_path / "missing.urdf")
    with pytest.raises(ValueError, match="expected backend"):
        URDFArm(IIWA, backend="mujoco")
    with pytest.raises(ValueError, match=r"expected q and qdot of shape \[\*B, 7\]"):
        URDFArm(IIWA).terms(torch.zeros(3), torch.zeros(3))
    urdf = tmp_path / "slider.urdf"
    urdf.write_text(
        '<robot name="s"><link name="a"/><link name="b"><inertial><mass value="1"/>'
        '<inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>'
        '<joint name="j" type="prismatic"><parent link="a"/><child link="b"/>'
        '<limit lower="0" upper="1" effort="1" velocity="1"/></joint></robot>'
    )
    with pytest.raises(ValueError, match="expected only revolute"):
        URDFArm(urdf)


# ------------------------------------------------------------------------------------------ trajectories
@pytest.mark.parametrize("name", ["sine", "quintic"])
def test_iiwa_references_inside_the_limits(name):
    arm = URDFArm(IIWA)
    ref = iiwa_trajectory(name)
    t = torch.arange(int(ref.duration * 240) + 1, dtype=torch.float64).unsqueeze(-1) / 240
    q, qd, qdd = ref(t)
    lower, upper = arm.position_limits
    assert ((q > lower + 0.3) & (q < upper - 0.3)).all()
    assert (qd.abs() < 0.1 * arm.velocity_limits).all()
    ratio = arm.inverse_dynamics(q, qd, qdd).abs() / arm.effort_limits
    assert ratio.max() < 0.2  # computed torque peaks at ~14% of the limits
    assert q[0].tolist() == pytest.approx(IIWA_NOMINAL)
    with pytest.raises(ValueError, match="expected one of"):
        iiwa_trajectory("circle")


# ----------------------------------------------------------------------------------------- environment
def test_specs_and_rollout_shapes(make_env):
    env = make_env(batch_size=3)
    check_env_specs(env)
    assert env.joint_names == env.coordinate_names == URDFArm(IIWA).joint_names
    assert env.action_high.tolist() == [300.0] * 7 and env.horizon == 96
    td = env.rollout(4, zero_torque)
    assert td["next", "q"].shape == (3, 4, 7) and td["next", "u_applied"].shape == (3, 4, 7)
    # starts at rest on the reference
    torch.testing.assert_close(td["q"][:, 0], torch.tensor([IIWA_NOMINAL] * 3))
    assert td["qdot"][:, 0].abs().max() == 0


def test_velocity_motors_off_gravity_units_and_joint_order(make_env):
    env = make_env(iiwa_trajectory("sine", amplitude=0.0), batch_size=2)
    td = env.reset()
    q0 = td["q"].clone()
    td["action"] = torch.zeros(2, 7)
    for _ in range(24):  # 0.5 s unactuated: the arm falls
        td = env.step(td)["next"]
        td["action"] = torch.zeros(2, 7)
    assert (td["q"] - q0).abs().max() > 0.3
    td = env.reset()
    gravity = env.oracle().gravity(td["q"])
    for _ in range(48):  # 1 s holding the oracle's gravity torque: nearly still
        td["action"] = gravity
        td = env.step(td)["next"]
    assert (td["q"] - q0).abs().max() < 1e-3
    torch.testing.assert_close(td["u_applied"], gravity)


def test_torque_is_clipped_to_the_limit(make_env):
    env = make_env(torque_limit=[5.0] * 6 + [1.0], gravity=0.0)
    td = env.reset()
    td["action"] = torch.full((7,), 50.0)
    out = env.step(td)["next"]
    assert out["u_applied"].tolist() == [5.0] * 6 + [1.0]


def test_runaway_ends_the_episode(make_env):
    env = make_env()
    assert env.max_velocity == 20.0  # twice the iiwa's 10 rad/s, below PyBullet's 100 rad/s clamp
    td = env.rollout(10, lambda td: td.set("action", torch.full((7,), 300.0)))
    assert td["next", "terminated"][-1].item() and td.shape[-1] < 10


def test_damping_and_friction_dissipate_energy(make_env):
    """Zero gravity and torque from random initial velocities: the kinetic energy 1/2 qdot^T D qdot is conserved by
    the bare arm, dissipated by joint damping, and the friction's stiction stops the arm at once."""
    arm = URDFArm(IIWA)
    energy = lambda q, qd: 0.5 * (qd.unsqueeze(-2) @ arm.mass_matrix(q) @ qd.unsqueeze(-1)).squeeze()  # noqa: E731
    kinds = {"free": {}, "damped": {"joint_damping": 0.2}, "friction": {"joint_friction": 100.0}}
    final = {}
    for kind, kwargs in kinds.items():
        env = make_env(gravity=0.0, initial_noise=(0.0, 0.5), **kwargs)
        env.set_seed(1)
        td = env.rollout(24, zero_torque)
        e0 = energy(td["q"][0], td["qdot"][0])
        final[kind] = energy(td["next", "q"][-1], td["next", "qdot"][-1]) / e0
    assert final["free"] == pytest.approx(1.0, abs=0.02)
    assert final["damped"] < 0.9
    assert final["friction"] < 1e-8


def test_urdf_damping_is_rejected_as_unstable():
    with pytest.raises(ValueError, match="unstable at sim_dt"):
        URDFArmEnv(IIWA, iiwa_trajectory("sine"), joint_damping=None)  # the URDF's 0.5 on a ~1e-3 kg m^2 wrist


def test_env_rejects_bad_arguments():
    with pytest.raises(ValueError, match="expected a trajectory of 7 coordinates"):
        URDFArmEnv(IIWA, SineTrajectory(0.1, 1.0, duration=1.0, n_dof=2))
    with pytest.raises(ValueError, match="position limits"):
        URDFArmEnv(IIWA, iiwa_trajectory("sine", amplitude=2.0))
    with pytest.raises(ValueError, match="multiple of sim_dt"):
        URDFArmEnv(IIWA, iiwa_trajectory("sine"), control_dt=0.01)
    with pytest.raises(ValueError, match="torque_limit: expected a scalar or 7 values"):
        URDFArmEnv(IIWA, iiwa_trajectory("sine"), torque_limit=[1.0, 2.0])


def test_oracle_lyapunov_controller_tracks(make_env):
    env = make_env()
    arm = env.oracle()
    D0 = arm.mass_matrix(torch.tensor(IIWA_NOMINAL, dtype=torch.float64))
    # H a multiple of the mass matrix: a scalar H small enough for the ~1e-3 kg m^2 wrist is far too weak elsewhere.
    controller = LyapunovController(arm, Lambda=20.0, H=15.0 * D0, action_low=env.action_low, action_high=env.action_high)
    metrics, rollout = evaluate_tracking(env, controller)
    assert rollout.shape[-1] == env.horizon
    assert metrics["rmse"] < 0.01
    assert (rollout["next", "q"][-1] - rollout["next", "q_ref"][-1]).abs().max() < 2e-3
