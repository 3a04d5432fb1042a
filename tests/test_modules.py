import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.envs.utils import ExplorationType, set_exploration_type

from llearn_torchrl.envs import Arm2DOFEnv, RigidBodyTrackingEnv, SineTrajectory, TwoLinkArm
from llearn_torchrl.evaluation import evaluate_tracking
from llearn_torchrl.models import DeLaN
from llearn_torchrl.modules import AnnealedGaussianNoise, LyapunovController, inertia_noise_scale


def _controller(model=None, **kw):
    return LyapunovController(model or TwoLinkArm(), 20.0, 5.0, action_low=-30.0, action_high=30.0, **kw)


def test_true_model_controller_tracks_sine():
    metrics, _ = evaluate_tracking(Arm2DOFEnv("sine"), _controller())
    assert metrics["rmse"] < 0.005


def test_lyapunov_function_does_not_increase_on_the_learned_model():
    """Closed loop where the plant is the learned model itself: V = 1/2 s^T D s of eq. (18) is non-increasing."""
    torch.manual_seed(0)
    model = DeLaN(2, hidden_sizes=(16, 16))
    for p in model.parameters():
        p.requires_grad_(False)
    dt = 1 / 2000  # fine control step: the continuous-time argument of Proposition 2
    # 0.7 s (1,400 steps at batch 1): V falls to ~2.5e-3 of V[0] there, 1.9e-4 by 1 s
    ref = SineTrajectory(amplitude=0.5, frequency=[1.0, 1.5], duration=0.7)
    env = RigidBodyTrackingEnv(model, ref, action_limit=1e6, control_dt=dt, substeps=1)
    controller = LyapunovController(model, 20.0, 5.0, control_dt=dt)
    ro = env.rollout(env.horizon, controller)
    q, qdot = ro["next", "q"], ro["next", "qdot"]
    s = ro["next", "qdot_ref"] + (ro["next", "q_ref"] - q) @ controller.Lambda.T - qdot
    V = 0.5 * (s.unsqueeze(-2) @ model.mass_matrix(q) @ s.unsqueeze(-1)).squeeze()
    assert V[0] > 1e-3  # there is something to dissipate
    assert (V.diff() <= 1e-6 * V[0]).all()
    assert V[-1] < 1e-2 * V[0]


def test_integral_state_is_primed_and_reset_inside_a_collector():
    controller = _controller(A=2.0)
    env = controller.wrap_env(Arm2DOFEnv("quintic", batch_size=2))
    collector = Collector(env, controller, frames_per_batch=2 * 500, total_frames=2 * 500,
                          auto_register_policy_transforms=False)
    data = next(iter(collector))
    collector.shutdown()
    d_hat = data["d_hat"]
    assert d_hat.abs().max() > 0
    starts = data["is_init"].squeeze(-1)
    assert starts[:, 0].all() and starts[:, env.horizon].all()
    assert d_hat[starts].abs().max() == 0  # reset at each episode start


def test_controller_requires_primer_when_integral_is_on():
    controller = _controller(A=2.0)
    with pytest.raises(KeyError, match="wrap_env"):
        Arm2DOFEnv("quintic").rollout(2, controller)


def test_controller_rejects_bad_inputs_and_never_exceeds_limits():
    controller = _controller()
    td = Arm2DOFEnv("quintic").reset()
    bad = td.clone()
    bad["q_ref"][0] = float("nan")
    with pytest.raises(ValueError, match="'q_ref' contains NaN"):
        controller(bad)
    bad = td.clone().set("qdot", torch.zeros(3))
    with pytest.raises(ValueError, match="'qdot' must have 2 coordinates"):
        controller(bad)
    bad = td.clone().set("q", torch.zeros(2, dtype=torch.long))
    with pytest.raises(TypeError, match="floating-point"):
        controller(bad)
    far = td.clone().set("q_ref", torch.tensor([3.0, -3.0]))
    u = controller(far)["action"]
    assert u.abs().max() <= 30.0
    with pytest.raises(ValueError, match="positive definite"):
        LyapunovController(TwoLinkArm(), Lambda=-1.0, H=5.0)


def test_noise_schedule_follows_algorithm_1():
    noise = AnnealedGaussianNoise(4.0, total_frames=100, frames_per_batch=25, action_low=-30, action_high=30)
    sigmas = []
    with set_exploration_type(ExplorationType.RANDOM):
        for _ in range(4):
            sigmas.append(float(noise.sigma))
            for _ in range(5):
                noise(TensorDict(action=torch.zeros(5, 2), batch_size=[5]))
    assert sigmas == pytest.approx([4.0 * (1 - k / 4) for k in range(1, 5)])
    td = TensorDict(action=torch.zeros(5, 2), batch_size=[5])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        assert noise(td)["action"].abs().max() == 0


def test_noise_is_clipped_to_actuator_limits():
    noise = AnnealedGaussianNoise(100.0, total_frames=100, frames_per_batch=10, action_low=-1.0, action_high=1.0)
    with set_exploration_type(ExplorationType.RANDOM):
        out = noise(TensorDict(action=torch.zeros(1000, 2), batch_size=[1000]))["action"]
    assert out.abs().max() <= 1.0 and out.std() > 0.5


class _FixedInertia(torch.nn.Module):
    """A coupled mass matrix that depends on q (a 2x heavier first joint where q_1 > 0)."""

    n_dof = 2

    def mass_matrix(self, q):
        base = torch.tensor([[4.0, 1.0], [1.0, 0.5]], dtype=q.dtype)
        return base * torch.where(q[..., :1] > 0, 2.0, 1.0).unsqueeze(-1)


def test_inertia_shaped_noise_is_the_mass_matrix_times_acceleration_noise():
    """u' - u = D(q) eps, eps ~ N(0, sigma^2): its covariance is sigma^2 D D^T at each state, and no noise in eval."""
    torch.manual_seed(0)
    noise = AnnealedGaussianNoise(0.5, total_frames=10**8, frames_per_batch=10**6, action_low=-1e3, action_high=1e3,
                                  inertia=_FixedInertia())
    assert "q" in noise.in_keys
    for sign, factor in ((-1.0, 1.0), (1.0, 2.0)):
        sigma = float(noise.sigma)
        q = torch.full((200_000, 2), sign)
        with set_exploration_type(ExplorationType.RANDOM):
            du = noise(TensorDict(action=torch.zeros(200_000, 2), q=q, batch_size=[200_000]))["action"]
        D = factor * torch.tensor([[4.0, 1.0], [1.0, 0.5]])
        assert torch.allclose(du.T.cov(), sigma**2 * D @ D.T, rtol=0.03, atol=0.01)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        td = TensorDict(action=torch.zeros(5, 2), q=torch.ones(5, 2), batch_size=[5])
        assert noise(td)["action"].abs().max() == 0


def test_inertia_noise_scale_keeps_every_joint_within_its_share_of_the_limit():
    model, q = _FixedInertia(), torch.cat([torch.full((19, 2), -1.0), torch.full((1, 2), 1.0)])
    rows = torch.tensor([[4.0, 1.0], [1.0, 0.5]]).norm(dim=-1)  # the 90 % quantile sees the lighter states only
    limits = torch.tensor([30.0, 3.0])
    scale = inertia_noise_scale(model, q, limits, 0.15)
    assert scale == pytest.approx(float((0.15 * limits / rows).min()), rel=1e-6)
    assert (scale * rows <= 0.15 * limits + 1e-9).all() and torch.isclose(scale * rows, 0.15 * limits).any()
    assert inertia_noise_scale(model, q, limits, 0.15, quantile=1.0) == pytest.approx(scale / 2, rel=1e-6)
    with pytest.raises(ValueError, match="fraction > 0"):
        inertia_noise_scale(model, q, limits, 0.0)
    with pytest.raises(ValueError, match="shape"):
        inertia_noise_scale(model, q[:, :1], limits, 0.1)


def test_noisy_policy_in_sequence():
    policy = TensorDictSequential(_controller(), AnnealedGaussianNoise(1.0, total_frames=10, frames_per_batch=5,
                                                                       action_low=-30, action_high=30))
    td = Arm2DOFEnv("quintic").reset()
    with set_exploration_type(ExplorationType.RANDOM):
        noisy = policy(td.clone())["action"]
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        clean = policy(td.clone())["action"]
    assert not torch.allclose(noisy, clean)


@pytest.mark.parametrize("bases", [{}, {"potential_basis": "auto", "inertia_basis": "auto"},
                                   {"potential_basis": "chain", "inertia_basis": "chain"}],
                         ids=["networks", "cli-bases", "chain-bases"])
def test_deployable_step_matches_the_module_and_survives_export(tmp_path, bases):
    """ControllerStep gives the TensorDict module's action and d_hat update; a saved torch.export graph does too, with
    the CLI's bases (multilinear potential and inertia) and with the chain ones."""
    from llearn_torchrl import ControllerStep
    from llearn_torchrl.trainers import make_model

    torch.manual_seed(0)
    env = Arm2DOFEnv("sine", batch_size=3)
    model = make_model(2, **bases)
    with torch.no_grad():  # the bases away from their starts, so the graph must carry them
        for name, p in model.named_parameters():
            if name.startswith(("potential_weights", "chain_", "inertia_")):
                p.add_(0.05 * torch.randn_like(p))
    ctrl = LyapunovController(model, Lambda=20.0, H=5.0, A=0.01, action_low=-30.0, action_high=30.0)
    wrapped = ctrl.wrap_env(env)
    td = wrapped.reset()
    td["d_hat"] = torch.randn(3, 2)
    td["is_init"] = torch.zeros(3, 1, dtype=torch.bool)
    expected = ctrl(td.clone())
    step = ctrl.deployable()
    assert isinstance(step, ControllerStep)
    inputs = tuple(td[k] for k in ("q", "qdot", "q_ref", "qdot_ref", "qddot_ref", "d_hat", "time"))
    u, d_hat = step(*inputs)
    torch.testing.assert_close(u, expected["action"])
    torch.testing.assert_close(d_hat, expected["next", "d_hat"])
    path = tmp_path / "controller.pt2"
    torch.export.save(torch.export.export(step, inputs), path)
    loaded = torch.export.load(path).module()
    u2, d_hat2 = loaded(*(x + 0.01 for x in inputs))  # new values through the same graph
    u3, d_hat3 = step(*(x + 0.01 for x in inputs))
    torch.testing.assert_close(u2, u3)
    torch.testing.assert_close(d_hat2, d_hat3)
    assert not torch.allclose(u2, u)
