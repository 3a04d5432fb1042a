"""The Hessian path of eq. (11): the batched Hessian-vector product against the per-sample ``torch.func`` Hessians."""
import pytest
import torch
from tensordict import TensorDict
from torch.func import grad, jacfwd, vmap

from llearn_torchrl.models import DeLaN
from llearn_torchrl.objectives import DeLaNLoss
from llearn_torchrl.trainers import make_model


def _eq11_per_sample(model, q, qdot, qddot):
    """Eq. (11) term by term, one sample at a time: the materialised Hessians the batched path avoids."""
    def lagrangian(q_, qdot_):
        return model.lagrangian(q_.unsqueeze(0), qdot_.unsqueeze(0)).squeeze(0)

    def single(q_, qdot_, qddot_):
        hess_qdot, cross = jacfwd(grad(lagrangian, argnums=1), argnums=(1, 0))(q_, qdot_)
        return hess_qdot @ qddot_ + cross @ qdot_ - grad(lagrangian, argnums=0)(q_, qdot_)

    return vmap(single)(q, qdot, qddot)


def _batch(n, batch=64, dtype=torch.float32):
    g = torch.Generator().manual_seed(11)
    return TensorDict({
        "q": torch.randn(batch, n, generator=g, dtype=dtype), "qdot": torch.randn(batch, n, generator=g, dtype=dtype),
        "action": 5 * torch.randn(batch, n, generator=g, dtype=dtype),
        "next": {"q": torch.randn(batch, n, generator=g, dtype=dtype),
                 "qdot": torch.randn(batch, n, generator=g, dtype=dtype)},
    }, batch_size=[batch])


@pytest.mark.parametrize("n_dof", [2, 7])
def test_loss_equals_the_per_sample_hessians_on_a_fixed_batch(n_dof):
    """The training default (float32): same loss value and parameter gradients as eq. (11) with explicit Hessians."""
    model = make_model(n_dof)
    loss = DeLaNLoss(model, control_dt=1 / 48, method="hessian")
    data = _batch(n_dof)
    value = loss(data)["loss_delan"]
    q, qdot, qddot, u = loss.samples(data)
    reference = (_eq11_per_sample(model, q, qdot, qddot) - u).norm(dim=-1).mean()
    torch.testing.assert_close(value, reference)
    params = [p for p in model.parameters() if p.requires_grad]
    for a, b in zip(torch.autograd.grad(value, params, allow_unused=True),
                    torch.autograd.grad(reference, params, allow_unused=True)):
        assert (a is None) == (b is None)
        if a is not None:
            torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


def test_inverse_dynamics_matches_in_float64_with_batch_dims():
    """Mixed angular/linear coordinates, an energy scale, two batch dimensions: exact to float64 rounding."""
    model = DeLaN(3, hidden_sizes=(16,), angular=[True, False, True], energy_scale=1e-3, diagonal_min=0.1).double()
    q, qdot, qddot = torch.randn(3, 4, 5, 3, dtype=torch.float64).unbind(0)
    u = model.inverse_dynamics(q, qdot, qddot, method="hessian")
    assert u.shape == (4, 5, 3)
    reference = _eq11_per_sample(model, *(x.reshape(-1, 3) for x in (q, qdot, qddot))).reshape(4, 5, 3)
    torch.testing.assert_close(u, reference, rtol=1e-10, atol=1e-13)


def test_hessian_loss_traces_in_one_graph_under_torch_compile():
    """Dynamo traces eq. (11) without a graph break (the ``vmap(jacfwd(grad))`` form failed in its fake-tensor pass)."""
    model = DeLaN(2, hidden_sizes=(8,)).double()
    loss = DeLaNLoss(model, control_dt=1 / 48, method="hessian")
    data = _batch(2, batch=4, dtype=torch.float64)
    q, qdot, qddot, _ = loss.samples(data)
    compiled = torch.compile(lambda *x: model.inverse_dynamics(*x, method="hessian"), backend="eager", fullgraph=True)
    u = compiled(q, qdot, qddot)
    torch.testing.assert_close(u, model.inverse_dynamics(q, qdot, qddot))
    (g,) = torch.autograd.grad(u.square().sum(), [model.mass_net[0].weight])
    (g_eager,) = torch.autograd.grad(model.inverse_dynamics(q, qdot, qddot).square().sum(), [model.mass_net[0].weight])
    torch.testing.assert_close(g, g_eager)
