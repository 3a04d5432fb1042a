import pytest
import torch
from tensordict import TensorDict

from llearn_torchrl.envs import Arm2DOFEnv, TwoLinkArm
from llearn_torchrl.models import DeLaN
from llearn_torchrl.modules import LyapunovController
from llearn_torchrl.objectives import DeLaNLoss


def _batch(n=16):
    return TensorDict({
        "q": torch.randn(n, 2), "qdot": torch.randn(n, 2), "action": torch.randn(n, 2),
        "next": {"q": torch.randn(n, 2), "qdot": torch.randn(n, 2), "qddot_true": torch.randn(n, 2)},
    }, batch_size=[n])


def test_outputs_and_input_left_unchanged():
    loss = DeLaNLoss(DeLaN(2), control_dt=1 / 48)
    data = _batch()
    before = data.clone()
    out = loss(data)
    assert set(out.keys()) == {"loss_delan", "force_rmse", "force_relative_error"}
    assert out["loss_delan"].requires_grad and not out["force_rmse"].requires_grad
    assert not out["force_relative_error"].requires_grad
    assert (data == before).all()


def test_relative_force_error_is_the_error_over_the_force_rms():
    """force_relative_error = RMS(u_hat - u) / RMS(u): a model predicting half the force is 50 % off."""
    from llearn_torchrl.models import InverseDynamicsMLP

    model = InverseDynamicsMLP(2, hidden_sizes=(4,))
    loss = DeLaNLoss(model, control_dt=1 / 48)
    data = _batch()
    q, qdot, qddot, u = loss.samples(data)
    with torch.no_grad():
        u_hat = model.inverse_dynamics(q, qdot, qddot)
        data["action"] = 2 * u_hat  # the model predicts exactly half of the applied force
    out = loss(data)
    assert float(out["force_relative_error"]) == pytest.approx(0.5, rel=1e-5)


def test_gradients_reach_only_the_model():
    model = DeLaN(2)
    loss = DeLaNLoss(model, control_dt=1 / 48)
    loss(_batch())["loss_delan"].backward()
    grads = {name: p.grad for name, p in loss.named_parameters()}
    assert grads and all(name.startswith("model.") for name in grads)
    assert any(g is not None and g.abs().sum() > 0 for g in grads.values())


@pytest.mark.parametrize("acceleration", ["finite_difference", "simulator"])
def test_methods_agree(acceleration):
    data = _batch()
    torch.manual_seed(0)
    model = DeLaN(2).double()
    a = DeLaNLoss(model, control_dt=1 / 48, acceleration=acceleration)(data.double())["loss_delan"]
    b = DeLaNLoss(model, control_dt=1 / 48, method="hessian", acceleration=acceleration)(data.double())["loss_delan"]
    torch.testing.assert_close(a, b)


def test_set_keys_remaps_inputs():
    loss = DeLaNLoss(DeLaN(2), control_dt=1 / 48)
    loss.set_keys(action=("next", "u_applied"))
    data = _batch()
    data["next", "u_applied"] = data.pop("action")
    assert ("next", "u_applied") in loss.in_keys
    loss(data)


def test_finite_difference_samples_are_consistent_with_the_plant():
    """On real arm transitions, the midpoint finite-difference samples satisfy the true dynamics closely."""
    env = Arm2DOFEnv("sine", batch_size=4)
    policy = LyapunovController(TwoLinkArm(), 20.0, 5.0, action_low=-30.0, action_high=30.0)
    data = env.rollout(200, policy).reshape(-1)
    loss = DeLaNLoss(DeLaN(2), control_dt=env.control_dt)
    q, qdot, qddot, u = loss.samples(data)
    residual = TwoLinkArm().inverse_dynamics(q, qdot, qddot) - u
    assert residual.norm(dim=-1).max() < 0.05


def test_bad_input_is_reported_by_key():
    loss = DeLaNLoss(DeLaN(2), control_dt=1 / 48)
    data = _batch()
    data["qdot"][0, 0] = float("nan")
    with pytest.raises(ValueError, match="'qdot' contains NaN"):
        loss(data)
    data = _batch()
    data["action"] = torch.randn(16, 3)
    with pytest.raises(ValueError, match="'action' must be a float tensor with 2 coordinates"):
        loss(data)
    with pytest.raises(KeyError, match="no 'q' entry"):
        loss(_batch().exclude("q"))
    with pytest.raises(ValueError, match="unknown method"):
        DeLaNLoss(DeLaN(2), control_dt=1 / 48, method="magic")
