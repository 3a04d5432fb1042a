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


def _compiled_and_eager(compile):
    torch.manual_seed(0)
    eager = DeLaN(2, hidden_sizes=(8,), potential_basis="multilinear")
    compiled = DeLaN(2, hidden_sizes=(8,), potential_basis="multilinear")
    compiled.load_state_dict(eager.state_dict())
    with torch.no_grad():
        compiled.potential_weights.normal_()
        eager.potential_weights.copy_(compiled.potential_weights)
    return (DeLaNLoss(eager, control_dt=1 / 48), DeLaNLoss(compiled, control_dt=1 / 48, compile=compile))


def test_the_compiled_loss_gives_the_eager_loss_and_gradients():
    """``compile=<backend>`` traces the model's part into one graph (``aot_eager``: dynamo and AOT autograd without
    inductor's C++ build, which costs CI half a minute) and gives the eager figures and parameter gradients."""
    import torch._dynamo.utils

    eager, compiled = _compiled_and_eager("aot_eager")
    graphs = torch._dynamo.utils.counters["stats"]["unique_graphs"]
    data = _batch(32)
    for _ in range(2):  # the second call runs the graph the first compiled
        out_e, out_c = eager(data), compiled(data)
        for key in out_e.keys():
            torch.testing.assert_close(out_c[key], out_e[key], rtol=1e-5, atol=1e-6)
        eager.model.zero_grad()
        compiled.model.zero_grad()
        out_e["loss_delan"].backward()
        out_c["loss_delan"].backward()
        for (name, p_e), p_c in zip(eager.model.named_parameters(), compiled.model.parameters()):
            torch.testing.assert_close(p_c.grad, p_e.grad, rtol=1e-4, atol=1e-6, msg=name)
    assert torch._dynamo.utils.counters["stats"]["unique_graphs"] == graphs + 1
    assert compiled.compile == "aot_eager"
    with pytest.raises(KeyError, match="'action'"):  # the input checks stay eager
        compiled(data.exclude("action"))


def test_a_failing_compiler_falls_back_to_eager_with_a_warning():
    import torch._dynamo

    def failing(gm, example_inputs):
        raise RuntimeError("no C++ compiler here")

    torch._dynamo.register_backend(failing, name="llearn_test_failing")
    eager, compiled = _compiled_and_eager("llearn_test_failing")
    data = _batch()
    with pytest.warns(RuntimeWarning, match="torch.compile failed.*no C\\+\\+ compiler.*runs eagerly"):
        out = compiled(data)
    assert compiled.compile is False
    torch.testing.assert_close(out["loss_delan"], eager(data)["loss_delan"])


@pytest.mark.parametrize("value", [1, "no_such_backend"])
def test_a_bad_compile_setting_is_refused(value):
    with pytest.raises(ValueError, match="compile"):
        DeLaNLoss(DeLaN(2), control_dt=1 / 48, compile=value)
