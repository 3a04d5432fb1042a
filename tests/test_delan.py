import pytest
import torch

from llearn_torchrl.envs import TwoLinkArm
from llearn_torchrl.models import DeLaN


@pytest.fixture(params=[(2, True, "softplus", {}),
                        (3, [True, False, True], "tanh", {"diagonal_shift": 1.0, "diagonal_min": 0.1, "energy_scale": 1e-3}),
                        (3, True, "tanh", {"energy_scale": 0.3, "learn_energy_scale": True}),
                        (3, [True, True, False], "tanh", {"energy_scale": 0.3, "potential_scale": 20.0,
                                                          "learn_energy_scale": True}),
                        (3, [True, False, True], "tanh", {"potential_scale": 5.0, "potential_basis": "multilinear",
                                                          "basis_scale": "fan_in"}),
                        (3, [True, False, True], "tanh", {"potential_scale": 5.0, "potential_basis": "chain",
                                                          "basis_scale": 0.5, "chain_rank": 4}),
                        (3, [True, False, True], "tanh", {"energy_scale": 0.3, "inertia_basis": "multilinear",
                                                          "inertia_rows": 4, "potential_basis": "multilinear"}),
                        (4, [True, False, True, True], "tanh", {"energy_scale": 0.3, "inertia_basis": "chain",
                                                                "inertia_rank": 3}),
                        (3, [True, False, True], "tanh", {"potential_scale": 5.0, "potential_basis": "chain",
                                                          "potential_network": False})],
                ids=["arm-like", "mixed-scaled", "learned-scale", "potential-unit", "multilinear-basis", "chain-basis",
                     "inertia-basis", "inertia-chain", "basis-only-potential"])
def model(request):
    n, angular, activation, kwargs = request.param
    model = DeLaN(n, hidden_sizes=(16, 16), angular=angular, activation=activation, **kwargs).double()
    if model.learn_energy_scale:  # away from its initial 0, so every path must carry the factor
        with torch.no_grad():
            model.log_energy_gain.fill_(0.7)
    if model.potential_basis == "multilinear":  # away from their initial 0, so every path must carry the basis
        with torch.no_grad():
            model.potential_weights.normal_(generator=torch.Generator().manual_seed(1))
    if model.inertia_basis == "multilinear":  # F^T F as large as the factor's R R^T, so every path must carry it
        with torch.no_grad():
            model.inertia_weights.mul_(30.0)
    if model.inertia_basis == "chain":  # the same, and the joint maps well away from the identity
        with torch.no_grad():
            model.inertia_out.mul_(30.0)
            model.inertia_cores.normal_(generator=torch.Generator().manual_seed(3))
    if model.potential_basis == "chain":  # the right end away from its initial 0: the basis is no longer zero
        with torch.no_grad():
            model.chain_ends[1].normal_(generator=torch.Generator().manual_seed(1))
    return model


def test_learned_energy_factor_scales_every_term_and_trains():
    torch.manual_seed(0)
    model = DeLaN(2, hidden_sizes=(8,), energy_scale=0.5, learn_energy_scale=True).double()
    fixed = DeLaN(2, hidden_sizes=(8,), energy_scale=0.5).double()
    fixed.load_state_dict(model.state_dict(), strict=False)
    q, qdot, qddot = _states(2)
    with torch.no_grad():
        model.log_energy_gain.fill_(torch.log(torch.tensor(2.0)))
    for learned, base in zip(model.terms(q, qdot), fixed.terms(q, qdot)):
        torch.testing.assert_close(learned, 2 * base)
    for method in ("structured", "hessian"):
        torch.testing.assert_close(model.inverse_dynamics(q, qdot, qddot, method=method),
                                   2 * fixed.inverse_dynamics(q, qdot, qddot, method=method))
    grad, = torch.autograd.grad(model.inverse_dynamics(q, qdot, qddot).square().sum(), [model.log_energy_gain])
    assert grad != 0 and "log_energy_gain" in dict(model.named_parameters())
    assert "log_energy_gain" not in dict(fixed.named_parameters())


def test_energy_unit_is_a_tensor_the_weights_carry_and_assigning_it_rescales_every_term():
    """A collector's workers get the model's tensors, not its attributes: the unit must be one of them."""
    torch.manual_seed(0)
    model = DeLaN(2, hidden_sizes=(8,), energy_scale=0.5).double()
    q, qdot, qddot = _states(2)
    before = model.inverse_dynamics(q, qdot, qddot)
    model.energy_scale = 1.5
    torch.testing.assert_close(model.inverse_dynamics(q, qdot, qddot), 3 * before)
    assert "_energy_scale" in dict(model.named_buffers()) and "_energy_scale" not in model.state_dict()
    with pytest.raises(ValueError, match="energy_scale must be > 0"):
        model.energy_scale = 0.0


def test_potential_unit_scales_the_gravity_alone_and_follows_the_energy_unit_when_unset():
    torch.manual_seed(0)
    plain = DeLaN(3, hidden_sizes=(8,), energy_scale=0.5).double()
    own = DeLaN(3, hidden_sizes=(8,), energy_scale=0.5, potential_scale=20.0).double()
    own.load_state_dict(plain.state_dict())
    q, qdot, qddot = _states(3)
    (D0, C0, G0), (D1, C1, G1) = plain.terms(q, qdot), own.terms(q, qdot)
    torch.testing.assert_close(D1, D0)
    torch.testing.assert_close(C1, C0)
    torch.testing.assert_close(G1, 40 * G0)  # s_P / s = 20 / 0.5
    torch.testing.assert_close(own.potential(q), 40 * plain.potential(q))
    for method in ("structured", "hessian"):
        torch.testing.assert_close(own.inverse_dynamics(q, qdot, qddot, method=method),
                                   plain.inverse_dynamics(q, qdot, qddot, method=method) + 39 * G0)
    # the unit is absolute: a new energy unit leaves the gravity where it was
    own.energy_scale = 1.0
    torch.testing.assert_close(own.terms(q, qdot)[2], G1)
    assert plain.potential_scale is None and own.potential_scale == 20.0
    assert "_potential_scale" in dict(own.named_buffers()) and "_potential_scale" not in own.state_dict()
    own.potential_scale = None
    torch.testing.assert_close(own.terms(q, qdot)[2], 2 * G0)  # back to the energy unit, now 1.0
    with pytest.raises(ValueError, match="potential_scale must be > 0 or None"):
        own.potential_scale = -1.0


def _states(n, batch=32):
    return (torch.randn(batch, n, dtype=torch.float64) for _ in range(3))


def test_mass_matrix_symmetric_positive_definite(model):
    q, _, _ = _states(model.n_dof, 256)
    D = model.mass_matrix(q * 3)
    torch.testing.assert_close(D, D.transpose(-1, -2))
    assert torch.linalg.eigvalsh(D).min() >= model.energy_scale * model.epsilon * (1 - 1e-9)


def test_ddot_minus_two_c_is_skew_symmetric(model):
    q, qdot, x = _states(model.n_dof)
    _, C, _ = model.terms(q, qdot)
    # dD/dt along qdot by central differences in float64
    h = 1e-6
    D_dot = (model.mass_matrix(q + h * qdot) - model.mass_matrix(q - h * qdot)) / (2 * h)
    form = (x.unsqueeze(-2) @ (D_dot - 2 * C) @ x.unsqueeze(-1)).squeeze()
    assert form.abs().max() < 1e-6 * model.energy_scale


def test_structured_terms_equal_proposition_1(model):
    q, qdot, _ = _states(model.n_dof)
    for fast, ref in zip(model.terms(q, qdot), model.terms_from_lagrangian(q, qdot)):
        torch.testing.assert_close(fast, ref, atol=1e-10 * model.energy_scale, rtol=1e-10)


def test_hessian_and_structured_inverse_dynamics_agree(model):
    q, qdot, qddot = _states(model.n_dof)
    u_fast = model.inverse_dynamics(q, qdot, qddot)
    u_hess = model.inverse_dynamics(q, qdot, qddot, method="hessian")
    torch.testing.assert_close(u_fast, u_hess, atol=1e-10 * model.energy_scale, rtol=1e-10)
    # and their parameter gradients agree too
    g_fast = torch.autograd.grad(u_fast.sum(), list(model.parameters()), allow_unused=True)
    g_hess = torch.autograd.grad(model.inverse_dynamics(q, qdot, qddot, method="hessian").sum(),
                                 list(model.parameters()), allow_unused=True)
    for a, b in zip(g_fast, g_hess):
        if a is None or b is None:
            assert a is None and b is None
        else:
            torch.testing.assert_close(a, b, atol=1e-9, rtol=1e-9)


def test_angular_coordinates_are_periodic():
    model = DeLaN(2, angular=True)
    q, qdot = torch.randn(4, 2), torch.randn(4, 2)
    for a, b in zip(model.terms(q, qdot), model.terms(q + 2 * torch.pi, qdot)):
        torch.testing.assert_close(a, b, atol=1e-4, rtol=1e-4)


def test_multilinear_basis_holds_a_chains_gravity_exactly():
    """A 3-link planar chain's potential is w^T phi(q) for some w: least squares on the basis alone recovers G to
    float precision (the networks' part set to zero), with no parameter of the chain given to the model."""
    from llearn_torchrl.envs.planar import PlanarArm

    arm = PlanarArm(3, masses=[1.0, 0.7, 0.4], lengths=[0.7, 0.5, 0.3])
    model = DeLaN(3, hidden_sizes=(8,), potential_basis="multilinear").double()
    assert model.potential_weights.numel() == 27 and not model.potential_weights.any()
    with torch.no_grad():
        model.potential_net[-1].weight.zero_()
    q = torch.rand(200, 3, dtype=torch.float64) * 4 - 2
    # the basis's gradients, one weight at a time, regress the true G
    columns = []
    with torch.no_grad():
        for k in range(27):
            model.potential_weights.zero_()
            model.potential_weights[k] = 1.0
            columns.append(model.gravity(q).reshape(-1))
        # gelsd (SVD): the constant function has no gradient, a zero column that the default driver can misjudge
        w = torch.linalg.lstsq(torch.stack(columns, -1), arm.gravity(q).reshape(-1, 1), driver="gelsd").solution.squeeze(-1)
        model.potential_weights.copy_(w)
        q_new = torch.rand(50, 3, dtype=torch.float64) * 4 - 2
        torch.testing.assert_close(model.gravity(q_new), arm.gravity(q_new), atol=1e-9, rtol=1e-9)
    with pytest.raises(ValueError, match="potential_basis"):
        DeLaN(2, potential_basis="fourier")
    with pytest.raises(ValueError, match="basis_scale"):
        DeLaN(2, potential_basis="multilinear", basis_scale="wide")
    # fan_in: the same function at 1/sqrt(27) of the weights' scale
    scaled = DeLaN(3, hidden_sizes=(8,), potential_basis="multilinear", basis_scale="fan_in").double()
    scaled.load_state_dict(model.state_dict())
    with torch.no_grad():
        scaled.potential_weights.mul_(27 ** 0.5)
        torch.testing.assert_close(scaled.gravity(q_new), model.gravity(q_new))


def test_inertia_basis_holds_a_planar_chains_mass_matrix_exactly():
    """A planar chain's kinetic energy is sum_k |F_k(q) qdot|^2 / 2, F_k = (sqrt(m_k) times link k's centre-of-mass
    velocity in its own frame; sqrt(I_k) times its rate): each entry a sum of cos / sin of q_{i+1} + ... + q_k, so
    multilinear. A least-squares fit of such F's (built from the chain's geometry, not from its mass matrix) on the
    model's own basis leaves no residual, and F^T F is the arm's D at other states. That is the span argument, not a
    training run: the training's figures are in docs/results.md."""
    from llearn_torchrl.envs.planar import PlanarArm

    masses, lengths = torch.tensor([1.0, 0.7, 0.4], dtype=torch.float64), torch.tensor([0.7, 0.5, 0.3], dtype=torch.float64)
    arm = PlanarArm(3, masses=masses.tolist(), lengths=lengths.tolist())
    model = DeLaN(3, hidden_sizes=(8,), inertia_basis="multilinear").double()
    assert model.inertia_weights.shape == (27, 9, 3)

    def chain_F(q):  # [N, 3 links x 3 rows, 3]
        theta = q.cumsum(-1)
        F = torch.zeros(q.shape[0], 3, 3, 3, dtype=torch.float64)
        for k in range(3):
            arms = torch.cat([lengths[:k], lengths[k:k + 1] / 2])  # each link's lever to link k's centre of mass
            for j in range(k + 1):
                rel = theta[:, j:k + 1] - theta[:, k:k + 1]
                F[:, k, 0, j] = masses[k].sqrt() * (arms[j:] * rel.cos()).sum(-1)
                F[:, k, 1, j] = masses[k].sqrt() * (arms[j:] * rel.sin()).sum(-1)
                F[:, k, 2, j] = (masses[k] * lengths[k] ** 2 / 12).sqrt()
        return F.flatten(1, 2)

    q = torch.rand(200, 3, dtype=torch.float64) * 6 - 3
    phi, _ = model._multilinear(q, False)
    fit = torch.linalg.lstsq(phi, chain_F(q).flatten(1))
    torch.testing.assert_close(phi @ fit.solution, chain_F(q).flatten(1), atol=1e-10, rtol=0)  # in the span
    with torch.no_grad():
        model.inertia_weights.copy_(fit.solution.view(27, 9, 3) / model._inertia_factor)
    fresh = torch.rand(50, 3, dtype=torch.float64) * 6 - 3
    F = model._inertia(fresh, False)[0]
    torch.testing.assert_close(F.transpose(-1, -2) @ F, arm.mass_matrix(fresh), atol=1e-9, rtol=1e-9)
    model.reset_basis()
    torch.testing.assert_close(model.inertia_weights, DeLaN._inertia_start(27, 9, 3).double())
    # auto: built up to basis_max_functions functions, none above (the iiwa's 2,187); the networks unchanged
    torch.manual_seed(0)
    plain = DeLaN(7, hidden_sizes=(8,))
    torch.manual_seed(0)
    auto = DeLaN(7, hidden_sizes=(8,), inertia_basis="auto")
    assert auto.inertia_basis is None and all(torch.equal(p, auto.state_dict()[k]) for k, p in plain.state_dict().items())
    torch.manual_seed(0)
    small = DeLaN(2, hidden_sizes=(8,), inertia_basis="auto")
    torch.manual_seed(0)
    assert small.inertia_basis == "multilinear" and all(
        torch.equal(p, small.state_dict()[k]) for k, p in DeLaN(2, hidden_sizes=(8,)).state_dict().items())
    with pytest.raises(ValueError, match="inertia_basis"):
        DeLaN(3, inertia_basis="tree")
    with pytest.raises(ValueError, match="large_inertia_basis"):
        DeLaN(3, large_inertia_basis="multilinear")
    with pytest.raises(ValueError, match="inertia_rank"):
        DeLaN(3, inertia_basis="chain", inertia_rank=0)
    with pytest.raises(ValueError, match="inertia_rows"):
        DeLaN(3, inertia_basis="multilinear", inertia_rows=0)


def test_chain_inertia_basis_holds_a_planar_chains_mass_matrix_exactly():
    """The body-frame velocity recursion of a planar chain, V_k = (omega, v_x, v_y) of link k in its own frame:
    omega_k = omega_{k-1} + qdot_k and v_k = R(q_k)^T (v_{k-1} + omega_{k-1} x l_{k-1}), each map affine in
    (cos q_k, sin q_k); S_k maps V_k to sqrt(m_k) times the centre of mass's velocity and sqrt(I_k) omega_k. Maps set
    by hand from the chain's geometry (not from its mass matrix) give F^T F = the arm's D, so r = 3 holds any planar
    chain; auto builds the chain above basis_max_functions only where large_inertia_basis asks for it."""
    from llearn_torchrl.envs.planar import PlanarArm

    masses, lengths = [1.0, 0.7, 0.4, 0.3], [0.7, 0.5, 0.3, 0.4]
    arm = PlanarArm(4, masses=masses, lengths=lengths)
    model = DeLaN(4, hidden_sizes=(8,), inertia_basis="chain", inertia_rank=3).double()
    assert model.inertia_rows == 12 and model.inertia_cores.shape == (4, 3, 3, 3)
    f64 = {"dtype": torch.float64}
    cores, motion, out = torch.zeros(4, 3, 3, 3, **f64), torch.zeros(4, 3, **f64), torch.zeros(4, 3, 3, **f64)
    for k in range(4):
        motion[k, 0] = 1.0
        if k:  # (omega, v) -> (omega, R(q_k)^T (v + omega e_z x (l, 0)))
            lever = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [lengths[k - 1], 0.0, 1.0]], **f64)
            for slot, rot in ((1, [[1.0, 0.0], [0.0, 1.0]]), (2, [[0.0, 1.0], [-1.0, 0.0]])):  # R^T = c I + s J
                block = torch.zeros(3, 3, **f64)
                block[1:, 1:] = torch.tensor(rot, **f64)
                cores[k, slot] = block @ lever
            cores[k, 0, 0, 0] = 1.0  # omega passes on, whatever q_k
        m, inertia = masses[k], masses[k] * lengths[k] ** 2 / 12
        out[k] = torch.tensor([[0.0, m ** 0.5, 0.0], [m ** 0.5 * lengths[k] / 2, 0.0, m ** 0.5],
                               [inertia ** 0.5, 0.0, 0.0]], **f64)  # v_c = v + omega e_z x (l / 2, 0)
    with torch.no_grad():
        model.inertia_cores.copy_(cores)
        model.inertia_motion.copy_(motion)
        model.inertia_out.copy_(out)
    q = torch.rand(50, 4, dtype=torch.float64) * 6 - 3
    F = model._inertia(q, False)[0]
    torch.testing.assert_close(F.transpose(-1, -2) @ F, arm.mass_matrix(q), atol=1e-9, rtol=1e-9)
    model.reset_basis()
    torch.testing.assert_close(model.inertia_out, DeLaN._inertia_chain_start(4, 3)[2].double())
    assert DeLaN(7, hidden_sizes=(8,), inertia_basis="auto").inertia_basis is None
    chain = DeLaN(7, hidden_sizes=(8,), inertia_basis="auto", large_inertia_basis="chain")
    assert chain.inertia_basis == "chain" and chain.inertia_rows == 42
    assert DeLaN(2, hidden_sizes=(8,), inertia_basis="auto", large_inertia_basis="chain").inertia_basis == "multilinear"
    # a threshold of its own: the multilinear inertia up to 27 functions (3 angles), the chain above
    kinds = [DeLaN(n, hidden_sizes=(8,), inertia_basis="auto", large_inertia_basis="chain", inertia_max_functions=27,
                   inertia_rank=3).inertia_basis for n in (3, 4)]
    assert kinds == ["multilinear", "chain"]
    with pytest.raises(ValueError, match="inertia_max_functions"):
        DeLaN(3, inertia_max_functions=0)


def test_chain_basis_holds_a_planar_chains_gravity_exactly_and_starts_at_zero():
    """A planar chain's potential -g sum_k mu_k cos(theta_k), theta_k = q_1 + ... + q_k, is a product of one 3 x 3
    core per joint (the running (cos theta, sin theta) and the sum so far): cores set by hand from the chain's first
    moments, padded to rank 5, give its G to float precision. That is the span argument, not a fit; the fit's own
    check is the iiwa's (docs/results.md)."""
    from llearn_torchrl.envs.planar import PlanarArm

    arm = PlanarArm(3, masses=[1.0, 0.7, 0.4], lengths=[0.7, 0.5, 0.3])
    model = DeLaN(3, hidden_sizes=(8,), potential_basis="chain").double()
    q = torch.rand(50, 3, dtype=torch.float64) * 4 - 2
    assert model.chain_cores.shape == (3, 3, 5, 5)
    torch.testing.assert_close(model._basis(q, True)[1], torch.zeros(50, 3, dtype=torch.float64))  # starts at zero
    with torch.no_grad():
        model.potential_net[-1].weight.zero_()
        model.potential_net[-1].bias.zero_()
        cores = torch.zeros(3, 3, 5, 5, dtype=torch.float64)
        for k, a in enumerate(-arm.g * arm.first_moments):
            cores[k, 0, 2, 2] = 1.0  # the sum so far carries over
            cores[k, 1, :2, :2] = torch.eye(2)  # cos q_k: (c, s) -> (c cos q_k, s cos q_k) ...
            cores[k, 2, 0, 1], cores[k, 2, 1, 0] = 1.0, -1.0  # ... plus sin q_k (-s, c): a rotation by q_k
            cores[k, 1, 0, 2], cores[k, 2, 1, 2] = a, -a  # the sum gains a cos(theta_k)
        model.chain_cores.copy_(cores)
        model.chain_ends.zero_()
        model.chain_ends[0, 0], model.chain_ends[1, 2] = 1.0, 1.0  # theta_0 = 0; read the sum
        torch.testing.assert_close(model.gravity(q), arm.gravity(q), atol=1e-9, rtol=1e-9)
        model.remove_basis()
        assert model.potential_basis is None and not hasattr(model, "chain_cores")
        torch.testing.assert_close(model.gravity(q), torch.zeros(50, 3, dtype=torch.float64))
    with pytest.raises(ValueError, match="chain_rank"):
        DeLaN(3, potential_basis="chain", chain_rank=0)
    with pytest.raises(ValueError, match="large_basis"):
        DeLaN(3, potential_basis="auto", large_basis="fourier")
    # auto above basis_max_functions with large_basis="chain": a chain at large_basis_scale, the networks unchanged
    torch.manual_seed(0)
    plain = DeLaN(7, hidden_sizes=(8,), potential_basis="auto")
    torch.manual_seed(0)
    chained = DeLaN(7, hidden_sizes=(8,), potential_basis="auto", large_basis="chain", large_basis_scale=0.5)
    assert plain.potential_basis is None and (chained.potential_basis, chained.basis_scale) == ("chain", 0.5)
    assert all(torch.equal(p, chained.state_dict()[k]) for k, p in plain.state_dict().items())


def test_potential_network_off_leaves_the_basis_alone_and_auto_follows_the_basis():
    """potential_network=False: the network's weights no longer reach P-hat or G-hat on any path (a network
    perturbed by hand changes nothing), the basis does; "auto" turns the network off where a basis is built and back
    on when remove_basis drops it; False without a basis is an error at construction."""
    torch.manual_seed(0)
    q, qdot, qddot = _states(3)
    model = DeLaN(3, hidden_sizes=(8,), potential_basis="multilinear", potential_network=False).double()
    with torch.no_grad():
        model.potential_weights.normal_(generator=torch.Generator().manual_seed(1))
    before = [model.potential(q), model.terms(q, qdot)[2], model.inverse_dynamics(q, qdot, qddot),
              model.inverse_dynamics(q, qdot, qddot, method="hessian")]
    with torch.no_grad():
        model.potential_net[-1].bias.add_(3.0)
        model.potential_net[-1].weight.normal_()
    after = [model.potential(q), model.terms(q, qdot)[2], model.inverse_dynamics(q, qdot, qddot),
             model.inverse_dynamics(q, qdot, qddot, method="hessian")]
    for a, b in zip(before, after):
        torch.testing.assert_close(a, b)
    torch.testing.assert_close(model.terms(q, qdot)[2], model.scale() * model._ratio * model._basis(q, True)[1])
    model.inverse_dynamics(q, qdot, qddot).square().sum().backward()
    assert model.potential_net[-1].weight.grad is None and model.potential_weights.grad is not None
    with_net = DeLaN(3, hidden_sizes=(8,), potential_basis="multilinear").double()
    with_net.load_state_dict(model.state_dict())
    assert not torch.allclose(with_net.terms(q, qdot)[2], model.terms(q, qdot)[2])  # the network does count there
    auto = DeLaN(3, hidden_sizes=(8,), potential_basis="auto", potential_network="auto")
    assert auto.potential_basis == "multilinear" and not auto.potential_network_used
    auto.remove_basis()
    assert auto.potential_network_used
    model.remove_basis()  # the basis was the whole potential: the network takes it over
    assert model.potential_network == "auto" and model.potential_network_used
    rebuilt = DeLaN(3, hidden_sizes=(8,), potential_basis=None, potential_network=model.potential_network).double()
    rebuilt.load_state_dict(model.state_dict())  # a checkpoint's resolved kwargs rebuild it
    torch.testing.assert_close(rebuilt.terms(q, qdot)[2], model.terms(q, qdot)[2])
    assert DeLaN(7, hidden_sizes=(8,), potential_basis="auto", potential_network="auto").potential_network_used
    assert DeLaN(3, hidden_sizes=(8,), potential_basis="multilinear", potential_network=0).potential_network is False
    with pytest.raises(ValueError, match="needs a potential_basis"):
        DeLaN(3, potential_network=False)
    with pytest.raises(ValueError, match="potential_network must be"):
        DeLaN(3, potential_basis="chain", potential_network="yes")


def test_auto_basis_is_built_up_to_its_size_limit():
    # 3^5 = 243 functions: built at the default limit; 3^4 * 2 = 162 (one linear joint) too; 3^7 = 2187 is not
    assert DeLaN(5, hidden_sizes=(8,), potential_basis="auto").potential_basis == "multilinear"
    assert DeLaN(5, hidden_sizes=(8,), angular=[True] * 4 + [False], potential_basis="auto",
                 basis_max_functions=162).potential_weights.numel() == 162
    large = DeLaN(7, hidden_sizes=(8,), potential_basis="auto")
    assert large.potential_basis is None and not hasattr(large, "potential_weights")
    assert DeLaN(3, hidden_sizes=(8,), potential_basis="auto", basis_max_functions=26).potential_basis is None
    # the resolved model is the one an explicit choice builds: same parameters, same forward pass
    torch.manual_seed(0)
    auto = DeLaN(3, hidden_sizes=(8,), potential_basis="auto")
    torch.manual_seed(0)
    explicit = DeLaN(3, hidden_sizes=(8,), potential_basis="multilinear")
    assert auto.state_dict().keys() == explicit.state_dict().keys()
    with pytest.raises(ValueError, match="basis_max_functions"):
        DeLaN(3, potential_basis="auto", basis_max_functions=0)
    # large_basis_scale: above the limit the basis is built at that scale (below it, basis_scale is kept), and the
    # resolved scale rebuilds the same model from an explicit choice, as a checkpoint does
    q = torch.randn(4, 3, dtype=torch.float64)
    fan = DeLaN(3, hidden_sizes=(8,), potential_basis="auto", basis_max_functions=26, large_basis_scale="fan_in").double()
    small = DeLaN(3, hidden_sizes=(8,), potential_basis="auto", large_basis_scale="fan_in")
    assert fan.potential_basis == "multilinear" and fan.basis_scale == "fan_in" and small.basis_scale == 1.0
    with torch.no_grad():
        fan.potential_weights.normal_()
    rebuilt = DeLaN(3, hidden_sizes=(8,), potential_basis=fan.potential_basis, basis_scale=fan.basis_scale).double()
    rebuilt.load_state_dict(fan.state_dict())
    torch.testing.assert_close(rebuilt.potential(q), fan.potential(q))
    unit = DeLaN(3, hidden_sizes=(8,), potential_basis="multilinear").double()  # the same weights at scale 1
    unit.load_state_dict(fan.state_dict())
    net = DeLaN(3, hidden_sizes=(8,), potential_basis="multilinear").double()
    net.load_state_dict({**fan.state_dict(), "potential_weights": torch.zeros(27, dtype=torch.float64)})
    torch.testing.assert_close(unit.potential(q) - net.potential(q), 27 ** 0.5 * (fan.potential(q) - net.potential(q)))
    with pytest.raises(ValueError, match="large_basis_scale must be a positive number"):
        DeLaN(3, potential_basis="auto", large_basis_scale=0.0)


def test_constructor_errors():
    with pytest.raises(ValueError, match="activation"):
        DeLaN(2, activation="relu")
    with pytest.raises(ValueError, match="epsilon"):
        DeLaN(2, epsilon=0.0)
    with pytest.raises(ValueError, match="angular"):
        DeLaN(2, angular=[True])


@pytest.mark.slow
def test_delan_recovers_arm_dynamics():
    """Trained on arm data (exact inverse dynamics at sampled states), DeLaN recovers D, C and G on held-out states."""
    arm = TwoLinkArm()
    gen = torch.Generator().manual_seed(0)

    def sample(n):
        q = (torch.rand(n, 2, generator=gen) - 0.5) * 2.0
        qdot = torch.randn(n, 2, generator=gen)
        qddot = torch.randn(n, 2, generator=gen) * 3
        return q, qdot, qddot, arm.inverse_dynamics(q, qdot, qddot)

    model = DeLaN(2, hidden_sizes=(32, 32))
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, 1500)
    q, qdot, qddot, u = sample(4096)
    for _ in range(1500):
        idx = torch.randint(0, 4096, (256,), generator=gen)
        loss = (model.inverse_dynamics(q[idx], qdot[idx], qddot[idx]) - u[idx]).pow(2).sum(-1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    q, qdot, _, _ = sample(500)
    with torch.no_grad():
        D, C, G = model.terms(q, qdot)
        Dt, Ct, Gt = arm.terms(q, qdot)
    rel = lambda a, b, dims: ((a - b).norm(dim=dims) / b.norm(dim=dims).clamp_min(1e-3)).median()  # noqa: E731
    assert rel(D, Dt, (-1, -2)) < 0.05
    assert (C - Ct).norm(dim=(-1, -2)).median() < 0.05 * Ct.norm(dim=(-1, -2)).median() + 0.02
    assert rel(G, Gt, -1) < 0.05


def test_inertia_prior_starts_the_mass_matrix_at_a_given_constant_and_leaves_the_derivatives_alone():
    """``inertia_prior=M``: with the factor network's outputs at zero, D-hat is M at every q (so C-hat is 0), and
    its Jacobians are those of the same network without the offset; it takes no matrix that is not positive
    definite, and ``None`` removes it."""
    from llearn_torchrl.models import DeLaN

    M = torch.tensor([[16.0, 8.0, 3.0], [8.0, 8.5, 2.0], [3.0, 2.0, 1.2]])
    model = DeLaN(3, hidden_sizes=(8,), activation="tanh", diagonal_shift=1.0, diagonal_min=0.1, energy_scale=0.3)
    q, qdot = torch.randn(4, 3), torch.randn(4, 3)
    D_before, C_before, _ = model.terms(q, qdot)
    model.inertia_prior = M
    torch.testing.assert_close(torch.tensor(model.inertia_prior), M)
    D, C, _ = model.terms(q, qdot)
    assert not torch.allclose(D, D_before)
    with torch.no_grad():
        model.mass_net[-1].weight.zero_()
        model.mass_net[-1].bias.zero_()
    D0, C0, _ = model.terms(q, qdot)
    torch.testing.assert_close(D0, M.expand(4, 3, 3), atol=1e-4, rtol=1e-5)
    assert C0.abs().max() < 1e-6
    rebuilt = DeLaN(3, hidden_sizes=(8,), activation="tanh", diagonal_shift=1.0, diagonal_min=0.1, energy_scale=0.3,
                    inertia_prior=model.inertia_prior)  # what a checkpoint's model kwargs rebuild
    rebuilt.load_state_dict(model.state_dict())
    torch.testing.assert_close(rebuilt.mass_matrix(q), D0)
    with pytest.raises(ValueError, match="inertia_prior must be positive definite"):
        model.inertia_prior = torch.diag(torch.tensor([1.0, 1.0, -0.5]))
    with pytest.raises(ValueError, match=r"inertia_prior must be a finite symmetric \[3, 3\] matrix"):
        model.inertia_prior = torch.eye(2)
    model.inertia_prior = None
    assert model.inertia_prior is None and not torch.allclose(model.mass_matrix(q), D0)
