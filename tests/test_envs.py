import math
import warnings

import pytest
import torch
from torchrl.envs.utils import check_env_specs, step_mdp

from llearn_torchrl.envs import (
    Arm2DOFEnv,
    ChirpTrajectory,
    MultiSineTrajectory,
    QuinticTrajectory,
    RandomMultiSine,
    SineTrajectory,
    SmoothStart,
    SplineTrajectory,
    StepTrajectory,
    Trajectory,
    TrajectoryStack,
    TwoLinkArm,
    arm_trajectory,
)
from llearn_torchrl.envs.arm2dof import ARM_PROTOCOL, ARM_TRAJECTORIES
from llearn_torchrl.envs.planar import PlanarArm
from llearn_torchrl.envs.trajectories import random_spline
from llearn_torchrl.evaluation import evaluate_suite, evaluate_tracking
from llearn_torchrl.modules import LyapunovController

# D, C, G of the arm at fixed states, printed by an independent numpy implementation of the benchmark's conventions.
REFERENCE_TERMS = [
    ((0.3, -0.7), (1.0, -0.5), [[2.4308421872844885, 0.7154210936422443], [0.7154210936422443, 0.333]],
     [[-0.16105442180942275, 0.16105442180942275], [-0.3221088436188455, 0.0]], [2.4384828719976808, -1.9100969690239307]),
    ((1.2, 0.4), (-2.0, 1.5), [[2.587060994002885, 0.7935304970014425], [0.7935304970014425, 0.333]],
     [[-0.2920637567314879, 0.09735458557716263], [-0.3894183423086505, 0.0]], [18.61786367292632, 4.902908522918583]),
]


@pytest.mark.parametrize("q, qdot, D_ref, C_ref, G_ref", REFERENCE_TERMS)
def test_arm_terms_match_independent_reference(q, qdot, D_ref, C_ref, G_ref):
    D, C, G = TwoLinkArm().double().terms(torch.tensor([q], dtype=torch.float64), torch.tensor([qdot], dtype=torch.float64))
    torch.testing.assert_close(D[0], torch.tensor(D_ref, dtype=torch.float64))
    torch.testing.assert_close(C[0], torch.tensor(C_ref, dtype=torch.float64))
    torch.testing.assert_close(G[0], torch.tensor(G_ref, dtype=torch.float64))


def test_payload_shifts_mass_and_gravity():
    base, heavy = TwoLinkArm(), TwoLinkArm(payload=0.5)
    q = torch.tensor([[0.5, 0.5]])
    assert heavy.gravity(q)[0, 1] > base.gravity(q)[0, 1] * 1.5
    assert heavy.mass_matrix(q)[0, 1, 1] > base.mass_matrix(q)[0, 1, 1]


@pytest.mark.parametrize("batch", [(), (3,)])
def test_arm_env_specs(batch):
    check_env_specs(Arm2DOFEnv("sine", batch_size=batch))


@pytest.mark.parametrize("ref", [
    SineTrajectory(amplitude=[0.5, 0.2], frequency=[1.0, 1.5], duration=5.0, rate=[0.0, 0.2], phase=0.3),
    QuinticTrajectory(start=[0.1, 0.0], goal=[math.pi / 4, math.pi / 3], move_time=2.0, duration=5.0),
    ChirpTrajectory([0.5, 0.4], 0.3, 3.0, 5.0),
    MultiSineTrajectory([[0.3, 0.1], [0.2, 0.2]], [[1.0, 2.5], [0.7, 3.1]], 5.0, phase=[[0.1, 0.2], [0.3, 0.4]],
                        rate=[0.0, 0.5]),
    SmoothStart(SineTrajectory(0.5, [1.0, 2.0], 5.0), 1.0),
    SplineTrajectory([0.0, 1.0, 2.5, 4.0], [[0.0, 0.0], [0.5, -0.3], [-0.2, 0.4], [0.1, 0.1]], 5.0),
    RandomMultiSine(2, 5.0, amplitude=0.8, rate=(-1.0, 1.0), batch_size=()),
], ids=["sine", "quintic", "chirp", "multisine", "smooth_start", "spline", "random_family"])
def test_trajectory_derivatives_match_finite_differences(ref):
    t = torch.linspace(0.05, 3.9, 60, dtype=torch.float64).unsqueeze(-1)
    h = 1e-5
    q_p, qd_p, _ = ref(t + h)
    q_m, qd_m, _ = ref(t - h)
    _, qd, qdd = ref(t)
    torch.testing.assert_close((q_p - q_m) / (2 * h), qd, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close((qd_p - qd_m) / (2 * h), qdd, atol=1e-4, rtol=1e-4)


def test_quintic_endpoints_and_step_values():
    ref = QuinticTrajectory(start=[0.0, 0.0], goal=[math.pi / 4, math.pi / 3], move_time=2.0, duration=10.0)
    q, qd, qdd = ref(torch.tensor([[0.0], [2.0], [9.0]], dtype=torch.float64))
    torch.testing.assert_close(q[1], torch.tensor([math.pi / 4, math.pi / 3], dtype=torch.float64))
    assert qd.abs().max() < 1e-12 and qdd[[0, 2]].abs().max() < 1e-12
    step = StepTrajectory([0.0, 2.0, 4.0], [[0.0], [0.2], [-0.2]], duration=6.0)
    assert step(torch.tensor([[1.9], [2.0], [5.0]]))[0].flatten().tolist() == pytest.approx([0.0, 0.2, -0.2])


def test_trajectory_rejects_bad_input():
    with pytest.raises(ValueError, match="expected a scalar or 2 values"):
        SineTrajectory(amplitude=[0.1, 0.2, 0.3], frequency=[1.0, 2.0], duration=1.0, n_dof=2)
    with pytest.raises(ValueError, match="shape \\[\\*B, 1\\]"):
        SineTrajectory(0.1, 1.0, duration=1.0)(torch.zeros(3))
    # a spline that holds its last point for as long as it lasts has no time for its waypoints
    with pytest.raises(ValueError, match="expected 0 <= hold < duration, got hold=2.0 and duration=2.0"):
        random_spline([-1.0], [1.0], waypoints=4, duration=2.0, hold=2.0, generator=torch.Generator().manual_seed(0))


def test_oracle_matches_reference_figures():
    """The true-model controller with Lambda=20, H=5 reproduces the independently computed oracle figures."""
    for trajectory, rmse, itae in [("sine", 0.00394, 0.1016), ("quintic", 0.00029, 0.0022)]:
        env = Arm2DOFEnv(trajectory)
        controller = LyapunovController(TwoLinkArm(), 20.0, 5.0, action_low=-30.0, action_high=30.0)
        metrics, rollout = evaluate_tracking(env, controller)
        assert rollout.shape[0] == env.horizon
        assert metrics["rmse"] == pytest.approx(rmse, rel=0.02)
        assert metrics["itae"] == pytest.approx(itae, rel=0.08)


def test_reset_does_not_rewrite_returned_observations():
    env = Arm2DOFEnv("quintic", batch_size=2)
    td = env.reset()
    td["action"] = torch.full((2, 2), 20.0)
    out = env.step(td)
    q_before = out["next", "q"].clone()
    env.reset()
    torch.testing.assert_close(out["next", "q"], q_before)
    assert q_before.abs().sum() > 0


def test_partial_reset_and_truncation():
    env = Arm2DOFEnv("quintic", batch_size=2)
    ro = env.rollout(env.horizon + 5, break_when_any_done=False)
    assert ro["next", "truncated"][:, env.horizon - 1].all()
    assert not ro["next", "truncated"][:, : env.horizon - 1].any()
    # after the automatic reset the episode clock restarts
    assert ro["time"][:, env.horizon].abs().max() == 0


class _IndexingRamp(Trajectory):
    """A custom reference whose evaluate only takes ``[B, 1]`` times: the env must fall back to step-by-step."""

    n_dof, duration = 2, 0.5

    def evaluate(self, t):
        assert t.dim() == 2, "this reference takes [B, 1] times only"
        return t[:, [0, 0]] * 0.1, torch.full((t.shape[0], 2), 0.1, dtype=t.dtype), torch.zeros(t.shape[0], 2, dtype=t.dtype)


@pytest.mark.parametrize("make", [
    lambda: Arm2DOFEnv(RandomMultiSine(2, duration=0.5, amplitude=0.3, batch_size=3), batch_size=3, max_tracking_error=0.05),
    lambda: Arm2DOFEnv(TrajectoryStack([SineTrajectory(0.2, 1.0, 0.5, n_dof=2),
                                        QuinticTrajectory([0, 0], [0.3, 0.1], 0.3, duration=0.3)]), batch_size=2),
    lambda: Arm2DOFEnv(ChirpTrajectory(0.2, 0.5, 3.0, 0.5, n_dof=2), batch_size=()),
    lambda: Arm2DOFEnv(_IndexingRamp(), batch_size=2),
], ids=["family-partial-resets", "stack", "unbatched", "custom-fallback"])
def test_the_reference_table_gives_the_evaluated_reference_at_every_step(make):
    """The env tabulates each episode's reference at reset; through partial resets (a family redrawing members,
    a stack's short member ending first, runaway bounds ending episodes) it must give what evaluating the reference
    at the step's time gives."""
    env = make()
    env.set_seed(1)
    td = env.reset()
    gen = torch.Generator().manual_seed(0)
    checked = 0
    for _ in range(3 * env.horizon):
        td["action"] = 30 * (2 * torch.rand(td["q"].shape, generator=gen) - 1)
        td = env.step_and_maybe_reset(td)[1]
        expected = env.trajectory(td["time"].to(torch.float32))
        for key, value in zip(("q_ref", "qdot_ref", "qddot_ref"), expected):
            torch.testing.assert_close(td[key], value, rtol=0, atol=0)
        checked += 1
    assert checked == 3 * env.horizon
    assert (env._table is None) == isinstance(env.trajectory, _IndexingRamp)


def test_divergence_terminates_with_finite_data():
    env = Arm2DOFEnv("quintic", max_velocity=0.5)
    td = env.reset()
    for _ in range(20):
        td["action"] = torch.full((2,), 30.0)
        td = env.step(td)
        if td["next", "terminated"].any():
            break
        td = step_mdp(td)
    assert td["next", "terminated"].all() and td["next", "done"].all()
    assert torch.isfinite(td["next", "qdot"]).all()


def test_action_is_clipped_to_torque_limit():
    env = Arm2DOFEnv("quintic")
    td = env.reset()
    td["action"] = torch.tensor([100.0, -100.0])
    out = env.step(td)
    assert out["next", "u_applied"].tolist() == [30.0, -30.0]


def test_gymnasium_registration_passes_checker():
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    env = gym.make("llearn_torchrl/Arm2DOF-v0", trajectory="quintic")
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    total = 0
    for _ in range(env.unwrapped.env.horizon):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample() * 0)
        total += 1
        if terminated or truncated:
            break
    assert truncated and total == 480
    assert env.action_space.contains(env.action_space.sample())


@pytest.mark.parametrize("payload", [0.0, 0.5])
def test_arm_closed_form_forward_dynamics_matches_the_generic_solve(payload):
    from llearn_torchrl.systems import LagrangianSystem

    torch.manual_seed(0)
    arm = TwoLinkArm(payload=payload)
    q, qdot, u = (x.double() for x in torch.randn(3, 64, 2).unbind(0))
    generic = LagrangianSystem.forward_dynamics(arm, q, qdot, 10 * u)
    torch.testing.assert_close(arm.forward_dynamics(q, qdot, 10 * u), generic, rtol=1e-12, atol=1e-10)


# ---------------------------------------------------------------------------------- references of the protocol


def test_smooth_start_and_family_start_at_rest_and_the_family_redraws_only_reset_members():
    family = RandomMultiSine(2, 5.0, amplitude=1.0, offset=(-1.0, 1.0), batch_size=6, seed=3)
    q0, qd0, _ = family(torch.zeros(6, 1, dtype=torch.float64))
    assert qd0.abs().max() == 0
    before = family(torch.full((6, 1), 2.0, dtype=torch.float64))[0]
    family.resample(torch.tensor([False, True, False, False, False, True]), torch.Generator().manual_seed(0))
    after = family(torch.full((6, 1), 2.0, dtype=torch.float64))[0]
    assert (after != before).any(-1).tolist() == [False, True, False, False, False, True]
    member = family.member(1)  # a fixed copy of member 1
    torch.testing.assert_close(member(torch.full((1, 1), 2.0, dtype=torch.float64))[0][0], after[1])


def test_point_to_point_family_is_differentiated_exactly_fills_its_box_and_mixes_per_member():
    from llearn_torchrl.envs import RandomMixture, RandomPointToPoint

    moves = RandomPointToPoint(3, 5.0, low=-1.3, high=1.3, moves=2, batch_size=64, seed=1)
    t = torch.linspace(0.0, 5.0, 481, dtype=torch.float64).reshape(-1, 1, 1).expand(-1, 64, 1)  # time axis in front
    q, qd, qdd = moves(t)
    dt = 5.0 / 480
    torch.testing.assert_close((q[2:] - q[:-2]) / (2 * dt), qd[1:-1], atol=2e-3, rtol=0)
    torch.testing.assert_close((qd[2:] - qd[:-2]) / (2 * dt), qdd[1:-1], atol=6e-2, rtol=0)  # jerk jumps at a waypoint
    assert qd[[0, 240, 480]].abs().max() < 1e-12  # at rest at each waypoint
    torch.testing.assert_close(q[0], moves.waypoints[:, 0])
    member = moves.member(7)  # a fixed copy: the family's member 7 now, and still after the family redraws
    torch.testing.assert_close(member(t[:, :1])[0][:, 0], q[:, 7])
    moves.resample(torch.ones(64, dtype=torch.bool), torch.Generator().manual_seed(5))
    torch.testing.assert_close(member(t[:, :1])[0][:, 0], q[:, 7])
    assert not torch.equal(moves(t)[0][:, 7], q[:, 7])
    q, qd, qdd = moves(t)
    # the corners of the box: every coordinate beyond 0.8 in magnitude; a sine family over the same reach rarely is
    sines = RandomMultiSine(3, 5.0, amplitude=0.5, offset=(-0.8, 0.8), frequency=(0.3, 3.0), batch_size=64, seed=1)
    corner = lambda x: (x.abs() > 0.8).all(-1).double().mean().item()  # noqa: E731
    assert q.abs().max() <= 1.3 and corner(q) > 0.02 and corner(sines(t)[0]) < 0.005  # uniform: (0.5 / 1.3)^3

    mix = RandomMixture([sines, moves], seed=2)
    picked = mix.choice.clone()
    assert 0 < picked.sum() < 64
    out = mix(t)
    for j, family in enumerate((sines, moves)):
        for a, b in zip(out, family(t)):
            torch.testing.assert_close(a[:, picked == j], b[:, picked == j])
    mask = torch.zeros(64, dtype=torch.bool)
    mask[:5] = True
    before = mix(t)[0]
    mix.resample(mask, torch.Generator().manual_seed(0))
    assert torch.equal(mix(t)[0][:, 5:], before[:, 5:])
    with pytest.raises(ValueError, match="one n_dof, duration and batch_shape"):
        RandomMixture([sines, RandomPointToPoint(3, 4.0, low=-1.0, high=1.0, batch_size=64)])


def test_env_starts_every_system_at_rest_at_its_reference_start():
    refs = TrajectoryStack({"a": SineTrajectory(0.2, 1.0, 2.0, n_dof=2, offset=[0.3, -0.4]),
                            "b": QuinticTrajectory([0.5, 0.1], [0.0, 0.0], 1.0, 2.0)})
    env = Arm2DOFEnv(refs, batch_size=2)
    td = env.reset()
    torch.testing.assert_close(td["q"], torch.tensor([[0.3, -0.4], [0.5, 0.1]]))
    assert td["qdot"].abs().max() == 0
    family_env = Arm2DOFEnv("random_sine", batch_size=4)
    td = family_env.reset()
    torch.testing.assert_close(td["q"], td["q_ref"])


def test_a_stack_scores_each_reference_over_its_own_duration():
    short, long = SineTrajectory(0.2, 2.0, 0.5, n_dof=2), SineTrajectory(0.2, 1.0, 1.5, n_dof=2)
    env = Arm2DOFEnv(TrajectoryStack({"short": short, "long": long}), batch_size=2)
    controller = LyapunovController(TwoLinkArm(), 20.0, 5.0, action_low=-30.0, action_high=30.0)
    result = evaluate_suite(env, controller)
    assert result.metrics["short"]["steps"] == 24 and result.metrics["long"]["steps"] == 72
    assert result.plant_steps == 96 and result.transitions().shape == (96,)
    alone = evaluate_suite(Arm2DOFEnv(TrajectoryStack({"short": short}), batch_size=1), controller)
    assert alone.metrics["short"]["rmse"] == pytest.approx(result.metrics["short"]["rmse"], rel=1e-4)


def test_the_lyapunov_fast_path_gives_the_tensordict_rollout_s_figures():
    """evaluate_suite runs the controller on plain tensors; any other policy goes through env.rollout: same result."""
    from tensordict.nn import TensorDictModuleBase

    class Opaque(TensorDictModuleBase):  # hides the controller's type from evaluate_suite
        def __init__(self, inner):
            super().__init__()
            self.inner, self.in_keys, self.out_keys = inner, inner.in_keys, inner.out_keys

        def forward(self, td):
            return self.inner(td)

    controller = LyapunovController(TwoLinkArm(), 20.0, 5.0, A=0.01, action_low=-30.0, action_high=30.0)
    env = controller.wrap_env(Arm2DOFEnv(TrajectoryStack({"q": arm_trajectory("quintic", duration=3.0),
                                                          "c": arm_trajectory("chirp", duration=2.0)}), batch_size=2))
    fast, slow = evaluate_suite(env, controller), evaluate_suite(env, Opaque(controller))
    for name in ("q", "c"):
        assert fast.metrics[name]["rmse"] == slow.metrics[name]["rmse"]
        assert fast.metrics[name]["itae"] == slow.metrics[name]["itae"]


def test_the_protocol_s_roles_are_disjoint_and_every_name_builds():
    roles = ARM_PROTOCOL
    assert roles["train"] not in roles["validation"] + roles["test"]
    assert not set(roles["validation"]) & set(roles["test"])
    for name in ARM_TRAJECTORIES:
        ref = arm_trajectory(name, batch_size=(3,))
        assert isinstance(ref, Trajectory) and ref.n_dof == 2
    with pytest.raises(ValueError, match="Unknown arm trajectory"):
        arm_trajectory("zigzag")


@pytest.mark.parametrize("make", [lambda: (TwoLinkArm(payload=0.5), 0.0), lambda: (TwoLinkArm(), [0.3, 0.1]),
                                  lambda: (PlanarArm(3), 0.0), lambda: (PlanarArm(4), 0.2)],
                         ids=["arm", "arm friction", "planar3", "planar4 friction"])
def test_the_numpy_simulation_steps_as_the_torch_one(make):
    """On the CPU a system with ``numpy_max_batch`` is simulated in numpy: the same RK4 steps as torch's, to float32
    rounding, from the same states under the same forces (a diverging member included, with no numpy warning)."""
    from llearn_torchrl.envs.rigid_body import RigidBodyTrackingEnv

    system, friction = make()
    n = system.n_dof
    ref = SineTrajectory(amplitude=[0.3] * n, frequency=1.0, duration=1.0)
    envs = [RigidBodyTrackingEnv(system, ref, action_limit=40.0, friction=friction, batch_size=5) for _ in range(2)]
    assert envs[0]._numpy and system.numpy_max_batch >= 256
    envs[1]._numpy = False
    torch.manual_seed(0)
    q, qdot, u = torch.randn(5, n), 2 * torch.randn(5, n), 20 * torch.randn(5, n)
    qdot[0] = 1e30  # overflows within the step: both give non-finite values, with no numpy warning
    out = []
    for env in envs:
        env._q, env._qdot = q.clone(), qdot.clone()
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            steps = [env._simulate(u)["qddot_true"] for _ in range(3)]
        out.append((env._q, env._qdot, *steps))
    for fast, reference in zip(*out):
        assert fast.dtype == reference.dtype == torch.float32 and not torch.isfinite(fast[0]).all()
        torch.testing.assert_close(fast[1:], reference[1:], rtol=2e-5, atol=2e-5)



def test_a_system_without_numpy_dynamics_and_a_large_planar_batch_are_simulated_in_torch():
    from llearn_torchrl.envs.rigid_body import RigidBodyTrackingEnv
    from llearn_torchrl.systems import LagrangianSystem

    class TorchOnly(LagrangianSystem):  # a user's system: its terms only
        n_dof = 2

        def terms(self, q, qdot):
            return TwoLinkArm().terms(q, qdot)

    ref = SineTrajectory(amplitude=[0.3, 0.3], frequency=1.0, duration=1.0)
    envs = [RigidBodyTrackingEnv(system, ref, action_limit=40.0, batch_size=4) for system in (TorchOnly(), TwoLinkArm())]
    assert [env._numpy for env in envs] == [False, True]
    many = RigidBodyTrackingEnv(PlanarArm(3), SineTrajectory(amplitude=[0.3] * 3, frequency=1.0, duration=1.0),
                                action_limit=40.0, batch_size=512)
    assert not many._numpy  # beyond PlanarArm.numpy_max_batch
    torch.manual_seed(0)
    q, qdot, u = torch.randn(4, 2), torch.randn(4, 2), 10 * torch.randn(4, 2)
    for env in envs:
        env._q, env._qdot = q.clone(), qdot.clone()
        env._simulate(u)
    torch.testing.assert_close(envs[0]._q, envs[1]._q, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(envs[0]._qdot, envs[1]._qdot, rtol=1e-5, atol=1e-5)
