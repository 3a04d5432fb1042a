r"""Deep Lagrangian Network (DeLaN), Section III-B of the paper.

The learned Lagrangian is eq. (9),

.. math::

    \hat L(q, \dot q) = \tfrac12 \dot q^\top \hat D_\vartheta(q) \dot q - \hat P_\xi(q), \qquad
    \hat D_\vartheta = \hat R_\vartheta \hat R_\vartheta^\top + \epsilon I,

with :math:`\hat R_\vartheta` lower triangular with a positive diagonal, so :math:`\hat D` is symmetric positive
definite by construction. Two derivative paths give the same dynamics:

* the *hessian* path differentiates :math:`\hat L` itself with ``torch.func`` (eq. 10-11 for the inverse model,
  eqs. 13-15 of Proposition 1 for :math:`\hat D, \hat C, \hat G`);
* the *structured* path differentiates each network by hand, layer by layer: :meth:`DeLaN.terms` propagates the
  whole Jacobian in forward mode and assembles :math:`\hat C` from Christoffel symbols of
  :math:`\partial \hat D / \partial q`; the loss's inverse dynamics takes one directional derivative (forward
  mode) and one pull-back (reverse mode, written out) instead, whatever :math:`n`. No nested autograd, a fraction
  of the cost. The tests check that both paths agree to float tolerance.
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn
from torch.func import grad, jacfwd, vmap

from llearn_torchrl.systems import LagrangianSystem

# activation and its derivative, the latter from the pre-activation z and the output a (tanh' = 1 - a^2 reuses a;
# addcmul, since a Python scalar minus a float32 tensor costs an extra conversion op)
_ACTIVATIONS = {
    "softplus": (F.softplus, lambda z, a: torch.sigmoid(z)),
    "tanh": (torch.tanh, lambda z, a: torch.addcmul(a.new_ones(()), a, a, value=-1.0)),
}


class DeLaN(LagrangianSystem):
    r"""A Lagrangian :math:`\hat L_{\vartheta,\xi}(q, \dot q)` learned by two smooth MLPs (eq. 9).

    Args:
        n_dof: number of generalised coordinates ``n``.
        hidden_sizes: widths of the hidden layers of both networks.
        activation: ``"softplus"`` or ``"tanh"`` (smooth: the dynamics need derivatives of the networks).
        angular: which coordinates are angles; those enter the networks as ``(sin q, cos q)``, which makes the
            learned model periodic in them. A bool applies to all coordinates.
        epsilon: the small constant :math:`\epsilon` (the paper's :math:`\tau`) added to the diagonal of :math:`\hat D`.
        diagonal_shift: constant added to the raw diagonal outputs before the softplus, which sets the scale of
            :math:`\hat D` at initialisation (``softplus(shift)**2 + epsilon``).
        diagonal_min: lower bound added to the diagonal of :math:`\hat R` after the softplus, so
            :math:`\hat D \succeq (\text{diagonal\_min}^2 + \epsilon) I` and :math:`\hat R = 0` (a saddle of
            :math:`\hat R \hat R^\top`) cannot be reached.
        energy_scale: the networks work in units of this scale: :math:`\hat L = s\,(\tfrac12 \dot q^\top (\hat R
            \hat R^\top + \epsilon I) \dot q - \hat P_{net})`. Set it to the system's typical inertia (1 for the
            arm, ~1e-5 kg m^2 for the Crazyflie) so the networks' outputs stay of order one.
        learn_energy_scale: beyond the paper, learn a factor on ``energy_scale``: :math:`s = s_0 e^{\gamma}` with
            :math:`\gamma` a parameter (0 at first). An estimated unit can be far off the one the networks need: on
            a 5-link arm, whose inertia's eigenvalues span 1,350x, the estimated geometric mean (0.16) missed 38 % of
            the torque after 3,000 offline updates, and 1.6 % with the factor learned (section ``chain-fit`` of
            docs/results.md, ``benchmarks/chain_fit.py``). Online, with inertia-shaped noise, it trained a 5-link
            arm on one seed of three, at 3x issue 8's budget (section ``planar-chains``).
        potential_scale: beyond the paper, a unit of its own for the potential: :math:`\hat P = s_P \hat P_{net}`
            (times the learned factor, if any), where eq. (9) has one unit :math:`s` for both energies. ``None``: the
            paper's single unit. Inertia and gravity differ in scale by the plant's :math:`g / l`: on a 3-link arm
            whose identified inertia unit is 0.2 kg m^2, a 30 N m gravity torque asks the potential network for
            outputs of ~150, which Adam reaches slowly; in the typical force's unit (~10 N m) it is ~3. Offline,
            on inertia-shaped data, that took the held-out torque error from 11 % to 0.6 % on 3 links and from 47 %
            to 1.2 % on 5 (section ``chain-fit`` of docs/results.md).
        potential_basis: beyond the paper, ``None`` (the potential is the network alone, eq. 9) or
            ``"multilinear"``: :math:`\hat P_{net}(q) + w^\top \phi(q)` with :math:`\phi(q) = \bigotimes_i (1, \cos q_i,
            \sin q_i)` over the angles (:math:`(1, q_i)` over the linear coordinates) and :math:`w` learned, zero at
            first. The centre of mass of every link of a serial chain of revolute joints is multilinear in the
            :math:`(\cos q_i, \sin q_i)`, so its gravity potential lies in this span exactly, whatever the chain's
            masses and geometry: a structural prior like the periodicity of ``angular``, no plant's parameters. The
            basis has :math:`3^{n_a} 2^{n_l}` functions (2,187 at ``n = 7``). ``"auto"``: ``"multilinear"`` where the
            basis has at most ``basis_max_functions`` functions, ``None`` above. On the 7-DOF iiwa the full basis's
            2,187 weights, each moved by about the learning rate per Adam step, wrecked the first rounds' models
            (validation 2.6-5.1x worse on three seeds, section ``potential-basis-selection`` of docs/results.md),
            where 243 (the 5-link arm) did not. L-Learning's identification phase can still drop an ``"auto"`` basis
            (:meth:`remove_basis`) where the excitation shows next to no gravity-like force
            (:class:`~llearn_torchrl.trainers.LLearningTrainer`'s ``basis_min_share``; ``basis_auto`` says whether
            the model was asked for ``"auto"``).
            ``"chain"``: :math:`\hat P_{net}(q) + u^\top M_1(q_1) \cdots M_n(q_n) v` (:meth:`_chain`), one learned
            ``chain_rank x chain_rank`` core per coordinate, affine in :math:`(\cos q_k, \sin q_k)`: the part of the
            multilinear span a serial chain's gravity can occupy, exact at rank 5, in :math:`3 n r^2 + 2 r` weights
            (535 at ``n = 7``, ``r = 5``) where the multilinear basis needs :math:`3^n`.
        potential_network: beyond the paper, whether :math:`\hat P` keeps eq. (9)'s network beside a basis:
            ``True`` (:math:`\hat P_{net} + ` the basis), ``False`` (the basis alone: needs one) or ``"auto"`` (the
            network only where no basis is built, or once :meth:`remove_basis` dropped it). A basis that holds
            every serial chain's potential leaves the network only errors to add: fitted afresh on a 3-link arm's
            buffer (12,000 updates), :math:`\hat G`'s RMS error along fresh splines was 0.0071 N m at the shoulder
            with the network and 0.0005 without; on a 5-link arm's, 0.18 and 0.026 (docs/results.md,
            ``potential-network-offline``); in training it lost on validation (``potential-network-selection``).
            The network is built either way (its weights are drawn as before, so every other parameter is the
            same); unused, it gets no gradient. ``potential_network_used`` is the resolved choice.
        basis_max_functions: the largest basis ``"auto"`` builds at ``basis_scale``.
        large_basis_scale: ``"auto"`` above ``basis_max_functions``: ``None`` builds no basis there; a number or
            ``"fan_in"`` builds ``large_basis`` at that scale instead of ``basis_scale`` (``basis_scale`` then holds
            it).
        large_basis: what ``"auto"`` builds above ``basis_max_functions`` where ``large_basis_scale`` is set:
            ``"multilinear"`` (the full basis) or ``"chain"``.
        chain_rank: the chain basis's core size ``r``.
        inertia_basis: beyond the paper, ``None`` (:math:`\hat D` is the network's factor alone, eq. 13) or
            ``"multilinear"``: :math:`\hat D = s\,(\hat R \hat R^\top + F^\top F + \epsilon I)` with
            :math:`F(q) = c \sum_f \phi_f(q) W_f` (:meth:`_inertia`), :math:`\phi` the potential's multilinear basis
            and each :math:`W_f` a learned ``inertia_rows x n`` matrix. A serial chain's kinetic energy is
            :math:`\tfrac12 \sum_k \lVert \sqrt{\mathcal M_k} J_k(q) \dot q \rVert^2`, with link ``k``'s body
            Jacobian :math:`J_k` a product of one rotation per joint before it, so multilinear in the
            :math:`(\cos q_i, \sin q_i)`: its mass matrix is such an :math:`F^\top F` exactly (3 rows per link of a
            planar chain, 6 of a spatial one; a drone's Euler-rate map, 3 rows), positive semi-definite by
            construction, whatever the masses and geometry. ``"auto"``: ``"multilinear"`` where the basis has at most
            ``basis_max_functions`` functions, ``None`` above (the iiwa's 2,187 would need 92k weights per row
            block).
            ``"chain"``: :math:`F \dot q` is the stack of :math:`S_k V_k`, :math:`V_k = X_k(q_k) V_{k-1} + b_k \dot
            q_k` (:meth:`_inertia_chain`), ``inertia_rank``-vectors with learned maps :math:`X_k` affine in
            :math:`(\cos q_k, \sin q_k)`, motions :math:`b_k` and outputs :math:`S_k`: the body-frame velocity
            recursion of a serial chain in its coordinates' order, base to tip, so its kinetic energy is exactly
            such a :math:`\tfrac12 \lVert F \dot q \rVert^2` at rank 6 (3 on a planar chain), in :math:`n (4 r^2 +
            r)` weights (1,050 at ``n = 7``) where the multilinear basis needs :math:`3^n \cdot 3 n^2`.
            ``large_inertia_basis="chain"`` makes ``"auto"`` build it above ``basis_max_functions``.
        inertia_rows: the rows of :math:`F` (``None``: ``3 n``; the chain's are ``n x inertia_rank``).
        large_inertia_basis: what ``"auto"`` builds above ``basis_max_functions``: ``None`` or ``"chain"``.
        inertia_max_functions: the largest multilinear inertia basis ``"auto"`` builds (``None``:
            ``basis_max_functions``); ``large_inertia_basis`` above it.
        inertia_rank: the chain inertia basis's ``r``.
        basis_scale: the factor on :math:`w^\top \phi`: a number, or ``"fan_in"`` for :math:`1/\sqrt{|\phi|}`, which
            keeps an optimiser step on all of :math:`w` (Adam moves each weight by about its learning rate) from
            moving the potential more as the basis grows (on the chain basis: the factor on its product,
            ``"fan_in"`` one over the root of its number of weights).
        inertia_prior: beyond the paper, a constant mass matrix ``[n, n]`` (positive definite, in the plant's units)
            that :math:`\hat D` starts from: a constant offset on the raw factor outputs, chosen so that outputs of
            zero give :math:`\hat R \hat R^\top + \epsilon I = M / s`. The networks then learn how :math:`\hat D(q)`
            departs from it. ``None``: no offset, :math:`\hat D` starts at ``softplus(shift)**2 + epsilon`` times the
            unit, whatever the plant's inertia looks like. L-Learning's identification can set it from its fitted
            constant inertia (``algo.inertia_prior``).

    Examples:
        >>> import torch
        >>> model = DeLaN(n_dof=2)
        >>> q, qdot = torch.randn(5, 2), torch.randn(5, 2)
        >>> D, C, G = model.terms(q, qdot)
        >>> D.shape, C.shape, G.shape
        (torch.Size([5, 2, 2]), torch.Size([5, 2, 2]), torch.Size([5, 2]))
        >>> bool((torch.linalg.eigvalsh(D) > 0).all())
        True
    """

    def __init__(
        self,
        n_dof: int,
        hidden_sizes: Sequence[int] = (64, 64),
        activation: str = "softplus",
        angular: bool | Sequence[bool] = True,
        epsilon: float = 1e-3,
        diagonal_shift: float = 0.0,
        diagonal_min: float = 0.0,
        energy_scale: float = 1.0,
        learn_energy_scale: bool = False,
        potential_scale: float | None = None,
        inertia_prior: Sequence[Sequence[float]] | torch.Tensor | None = None,
        potential_basis: str | None = None,
        basis_scale: float | str = 1.0,
        basis_max_functions: int = 243,
        large_basis_scale: float | str | None = None,
        large_basis: str = "multilinear",
        chain_rank: int = 5,
        inertia_basis: str | None = None,
        inertia_rows: int | None = None,
        large_inertia_basis: str | None = None,
        inertia_rank: int = 6,
        inertia_max_functions: int | None = None,
        potential_network: bool | str = True,
    ) -> None:
        super().__init__()
        if n_dof < 1:
            raise ValueError(f"DeLaN: expected n_dof >= 1, got {n_dof}.")
        if activation not in _ACTIVATIONS:
            raise ValueError(f"DeLaN: unknown activation {activation!r}, expected one of {sorted(_ACTIVATIONS)}.")
        if epsilon <= 0:
            raise ValueError(f"DeLaN: epsilon must be > 0 to keep the mass matrix positive definite, got {epsilon}.")
        if diagonal_min < 0:
            raise ValueError(f"DeLaN: diagonal_min must be >= 0, got {diagonal_min}.")
        self.diagonal_shift, self.diagonal_min = float(diagonal_shift), float(diagonal_min)
        # a buffer, not a Python float: a collector's worker processes receive the model's tensors when the weights
        # are synced, never its attributes, so a unit set after they started (the identification's) reaches them only
        # this way. Not persistent: checkpoints keep it in the model's kwargs, as before
        self.register_buffer("_energy_scale", torch.ones((), dtype=torch.float64), persistent=False)
        # 0 means "the energy unit" (the paper's single unit); buffers for the same reason as _energy_scale. The
        # ratio s_P / s_0 is kept up to date by both setters, so the hot paths pay one multiplication for it
        self.register_buffer("_potential_scale", torch.zeros((), dtype=torch.float64), persistent=False)
        self.register_buffer("_ratio", torch.ones((), dtype=torch.float64), persistent=False)
        self.energy_scale = energy_scale  # the property's setter checks it
        self.potential_scale = potential_scale
        self.learn_energy_scale = bool(learn_energy_scale)
        if self.learn_energy_scale:
            self.log_energy_gain = nn.Parameter(torch.zeros(()))
        angular = [bool(angular)] * n_dof if isinstance(angular, bool) else [bool(a) for a in angular]
        if len(angular) != n_dof:
            raise ValueError(f"DeLaN: expected {n_dof} entries in angular, got {len(angular)}.")
        self.n_dof, self.epsilon, self.activation = n_dof, float(epsilon), activation
        self.hidden_sizes = tuple(int(h) for h in hidden_sizes)
        self.register_buffer("angular", torch.tensor(angular))
        # a Python copy for branching: torch.export cannot guard on a buffer's value (the deployable step's export)
        self._angular_flags = tuple(angular)
        idx = torch.arange(n_dof)
        self.register_buffer("_angular_idx", idx[self.angular], persistent=False)
        self.register_buffer("_linear_idx", idx[~self.angular], persistent=False)
        eye = torch.eye(n_dof)  # selection matrices: d q_i / d q_k for the angular / linear inputs
        self.register_buffer("_select_angular", eye[:, self.angular].contiguous(), persistent=False)
        self.register_buffer("_select_linear", eye[:, ~self.angular].contiguous(), persistent=False)
        n_features = n_dof + int(sum(angular))
        n_tril = n_dof * (n_dof + 1) // 2
        self.mass_net = self._mlp(n_features, n_tril)
        self.potential_net = self._mlp(n_features, 1)
        if potential_basis not in (None, "multilinear", "chain", "auto"):
            raise ValueError(f"DeLaN: unknown potential_basis {potential_basis!r}, expected None, 'multilinear', "
                             "'chain' or 'auto'.")
        if large_basis not in ("multilinear", "chain"):
            raise ValueError(f"DeLaN: unknown large_basis {large_basis!r}, expected 'multilinear' or 'chain'.")
        if int(chain_rank) < 1:
            raise ValueError(f"DeLaN: chain_rank must be >= 1, got {chain_rank}.")
        self.chain_rank = int(chain_rank)
        n_functions = n_basis = 3 ** int(sum(angular)) * 2 ** (n_dof - int(sum(angular)))  # the multilinear basis's
        self.basis_auto = potential_basis == "auto"
        for name, value in (("basis_scale", basis_scale), ("large_basis_scale", large_basis_scale)):
            if value is None and name == "large_basis_scale":
                continue
            if value != "fan_in" and (value is None or isinstance(value, str) or not float(value) > 0):
                raise ValueError(f"DeLaN: {name} must be a positive number or 'fan_in', got {value!r}.")
        if potential_basis == "auto":
            if int(basis_max_functions) < 1:
                raise ValueError(f"DeLaN: basis_max_functions must be >= 1, got {basis_max_functions}.")
            potential_basis = None
            if n_basis <= int(basis_max_functions):
                potential_basis = "multilinear"
            elif large_basis_scale is not None:
                potential_basis, basis_scale = large_basis, large_basis_scale
        self.potential_basis = potential_basis  # resolved: None, "multilinear" or "chain"
        self.basis_scale = basis_scale  # resolved: what an explicit basis needs to rebuild this model
        if potential_network not in (True, False, "auto"):
            raise ValueError(f"DeLaN: potential_network must be True, False or 'auto', got {potential_network!r}.")
        if potential_network != "auto":  # 1 and 0 compare equal to True and False: keep the identity checks below exact
            potential_network = bool(potential_network)
        if potential_network is False and potential_basis is None:
            raise ValueError("DeLaN: potential_network=False leaves no potential: it needs a potential_basis "
                             "('multilinear', 'chain', or 'auto' where that builds one); got none.")
        self.potential_network = potential_network
        if potential_basis == "multilinear":
            self.potential_weights = nn.Parameter(torch.zeros(n_basis))
        elif potential_basis == "chain":
            cores, ends = self._chain_start(n_dof, self.chain_rank)
            self.chain_cores, self.chain_ends = nn.Parameter(cores), nn.Parameter(ends)
            n_basis = cores.numel() + ends.numel()
        self._basis_factor = n_basis ** -0.5 if basis_scale == "fan_in" else float(basis_scale)
        if inertia_basis not in (None, "multilinear", "chain", "auto"):
            raise ValueError(f"DeLaN: unknown inertia_basis {inertia_basis!r}, expected None, 'multilinear', 'chain' "
                             "or 'auto'.")
        if large_inertia_basis not in (None, "chain"):
            raise ValueError(f"DeLaN: unknown large_inertia_basis {large_inertia_basis!r}, expected None or 'chain'.")
        if inertia_max_functions is not None and int(inertia_max_functions) < 1:
            raise ValueError(f"DeLaN: inertia_max_functions must be >= 1 or None, got {inertia_max_functions}.")
        if inertia_basis == "auto":
            most = basis_max_functions if inertia_max_functions is None else inertia_max_functions
            inertia_basis = "multilinear" if n_functions <= int(most) else large_inertia_basis
        self.inertia_basis = inertia_basis  # resolved: None, "multilinear" or "chain"
        if int(inertia_rank) < 1:
            raise ValueError(f"DeLaN: inertia_rank must be >= 1, got {inertia_rank}.")
        if inertia_basis == "chain" and inertia_rows is not None:
            raise ValueError(f"DeLaN: the chain inertia basis has n_dof x inertia_rank rows; got inertia_rows="
                             f"{inertia_rows}, expected None (set inertia_rank instead).")
        if inertia_rows is not None and int(inertia_rows) < 1:
            raise ValueError(f"DeLaN: inertia_rows must be >= 1 or None, got {inertia_rows}.")
        self.inertia_rank = int(inertia_rank)
        if inertia_basis == "chain":
            self.inertia_rows = n_dof * self.inertia_rank
        else:
            self.inertia_rows = 3 * n_dof if inertia_rows is None else int(inertia_rows)
        if inertia_basis == "multilinear":
            self.inertia_weights = nn.Parameter(self._inertia_start(n_functions, self.inertia_rows, n_dof))
        elif inertia_basis == "chain":
            cores, motion, out = self._inertia_chain_start(n_dof, self.inertia_rank)
            self.inertia_cores, self.inertia_motion = nn.Parameter(cores), nn.Parameter(motion)
            self.inertia_out = nn.Parameter(out)
        # 1 / sqrt(sum_f phi_f^2) (each angle's factor (1, cos, sin) has squared norm 2): F's entries start at the
        # weights' scale, whatever n
        self._inertia_factor = 2.0 ** (-0.5 * int(sum(angular)))
        # Scatter matrix from the packed lower triangle to the flattened n x n factor, diagonal entries first.
        rows, cols = torch.tril_indices(n_dof, n_dof)
        order = torch.cat([torch.nonzero(rows == cols).flatten(), torch.nonzero(rows != cols).flatten()])
        scatter = torch.zeros(n_tril, n_dof * n_dof)
        scatter[torch.arange(n_tril), (rows * n_dof + cols)[order]] = 1.0
        self.register_buffer("_scatter", scatter)
        # the offset on the raw factor outputs (packed as they are) and the matrix it came from; buffers, not
        # persistent, for the same reason as _energy_scale: checkpoints keep the matrix in the model's kwargs
        self.register_buffer("_raw_prior", torch.zeros(n_tril), persistent=False)
        self.register_buffer("_prior", torch.zeros(n_dof, n_dof, dtype=torch.float64), persistent=False)
        self.inertia_prior = inertia_prior

    def remove_basis(self) -> None:
        """Drop the potential basis: ``potential_basis`` becomes ``None`` and the model computes what one built
        without it would (its weights were zero at first; no random draw made them, so the networks are the same).
        An optimiser built before keeps the parameter, which gets no gradient and so never moves.

        Examples:
            >>> model = DeLaN(2, hidden_sizes=(8,), potential_basis="auto")
            >>> model.remove_basis()
            >>> model.potential_basis, hasattr(model, "potential_weights")
            (None, False)
        """
        if self.potential_basis is None:
            return
        for name in ("potential_weights", "chain_cores", "chain_ends"):
            if hasattr(self, name):
                delattr(self, name)
        self.potential_basis = None
        if self.potential_network is False:  # the basis was the whole potential: the network takes it over
            self.potential_network = "auto"

    @property
    def potential_network_used(self) -> bool:
        r"""Whether :math:`\hat P` includes the network now (``potential_network`` resolved against the basis)."""
        return self.potential_network is True or self.potential_basis is None

    def reset_basis(self) -> None:
        """The bases' weights as a newly built model's (zero on the multilinear basis; the chain's and the inertia
        basis's fixed starts).

        Examples:
            >>> model = DeLaN(3, hidden_sizes=(8,), potential_basis="chain")
            >>> start = model.chain_cores.detach().clone()
            >>> with torch.no_grad():
            ...     _ = model.chain_cores.add_(1.0)
            >>> model.reset_basis()
            >>> torch.equal(model.chain_cores, start)
            True
        """
        with torch.no_grad():
            if self.potential_basis == "multilinear":
                self.potential_weights.zero_()
            elif self.potential_basis == "chain":
                cores, ends = self._chain_start(self.n_dof, self.chain_rank)
                self.chain_cores.copy_(cores)
                self.chain_ends.copy_(ends)
            if self.inertia_basis == "multilinear":
                self.inertia_weights.copy_(self._inertia_start(*self.inertia_weights.shape))
            elif self.inertia_basis == "chain":
                for p, start in zip((self.inertia_cores, self.inertia_motion, self.inertia_out),
                                    self._inertia_chain_start(self.n_dof, self.inertia_rank)):
                    p.copy_(start)

    @staticmethod
    def _chain_start(n: int, r: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The chain basis's first ``(cores [n, 3, r, r], ends [2, r])``. Each core starts at the identity plus a
        small fixed draw on its ``cos``/``sin`` slots and the right end at zero: the basis starts at zero, as the
        multilinear one does, and its first gradient (in the right end) is already a function of every coordinate.
        The draw has a generator of its own, so the networks' weights are the ones a model without the basis gets."""
        generator = torch.Generator().manual_seed(0)
        cores = torch.zeros(n, 3, r, r)
        cores[:, 0] = torch.eye(r)
        cores[:, 1:] = torch.randn(n, 2, r, r, generator=generator) / r
        ends = torch.zeros(2, r)
        ends[0] = torch.randn(r, generator=generator) / r ** 0.5
        return cores, ends

    @staticmethod
    def _inertia_start(functions: int, rows: int, n: int) -> torch.Tensor:
        r"""The inertia basis's first weights ``[functions, rows, n]``: a small fixed draw (std 0.03, a generator of its
        own, so the networks get the weights a model without the basis gets). Not zero: :math:`F^\top F` has no gradient at
        :math:`F = 0`. :math:`F^\top F` then starts near ``rows * 1e-3`` in the energy unit, next to the factor's
        :math:`\hat R \hat R^\top` of order one."""
        return torch.randn(functions, rows, n, generator=torch.Generator().manual_seed(1)) * 0.03

    @staticmethod
    def _inertia_chain_start(n: int, r: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        r"""The chain inertia basis's first ``(cores [n, 3, r, r], motion [n, r], out [n, r, r])``: each core the
        identity plus a small draw on its ``cos``/``sin`` slots (as the chain potential's), the motion vectors of
        unit scale, the outputs a small draw (std 0.03, as the multilinear inertia basis's weights), so that
        :math:`F^\top F` starts small next to :math:`\hat R \hat R^\top` and every weight has a gradient. A
        generator of its own: the networks get the weights a model without the basis gets."""
        generator = torch.Generator().manual_seed(2)
        cores = torch.zeros(n, 3, r, r)
        cores[:, 0] = torch.eye(r)
        cores[:, 1:] = torch.randn(n, 2, r, r, generator=generator) / r
        motion = torch.randn(n, r, generator=generator) / r ** 0.5
        return cores, motion, torch.randn(n, r, r, generator=generator) * 0.03

    def _factors(self, q: torch.Tensor, with_gradient: bool):
        """Each coordinate's factor ``(1, cos q_k, sin q_k)`` (``(1, q_k)`` on a linear one) over ``q [N, n]``, and
        their slopes ``f_k'`` where the gradient is asked for (an empty list otherwise)."""
        factors, slopes = [], []
        for k in range(self.n_dof):
            qk = q[:, k:k + 1]
            one, zero = torch.ones_like(qk), torch.zeros_like(qk)
            if self._angular_flags[k]:
                c, s = torch.cos(qk), torch.sin(qk)
                factors.append(torch.cat([one, c, s], -1))
                if with_gradient:
                    slopes.append(torch.cat([zero, -s, c], -1))
            else:
                factors.append(torch.cat([one, qk], -1))
                if with_gradient:
                    slopes.append(torch.cat([zero, one], -1))
        return factors, slopes

    def _multilinear(self, q: torch.Tensor, with_gradient: bool):
        r"""The full multilinear basis :math:`\phi(q)` ``[N, K]`` over ``q [N, n]`` and, optionally, its derivative
        :math:`\partial_{q_k} \phi` ``[n, N, K]`` (the inertia basis needs every function's, not one contraction)."""
        factors, slopes = self._factors(q, with_gradient)

        def product(parts):
            out = parts[0]
            for part in parts[1:]:
                out = (out.unsqueeze(-1) * part.unsqueeze(-2)).flatten(-2)
            return out

        phi = product(factors)
        if not with_gradient:
            return phi, None
        return phi, torch.stack([product([*factors[:k], slopes[k], *factors[k + 1:]]) for k in range(self.n_dof)])

    def _inertia(self, q: torch.Tensor, with_gradient: bool):
        r"""The inertia basis's :math:`F(q)` ``[N, m, n]`` over ``q`` flattened to ``[N, n]`` and, optionally, its
        derivatives :math:`\partial_{q_k} F` ``[n, N, m, n]`` (``None`` otherwise)."""
        q = q.reshape(-1, self.n_dof)
        if self.inertia_basis == "chain":
            return self._inertia_chain(q, with_gradient)
        phi, dphi = self._multilinear(q, with_gradient)
        W = self.inertia_weights.to(q.dtype).flatten(1) * self._inertia_factor
        shape = (self.inertia_rows, self.n_dof)
        return (phi @ W).unflatten(-1, shape), None if dphi is None else (dphi @ W).unflatten(-1, shape)

    def _core_maps(self, q: torch.Tensor, cores: torch.Tensor, with_gradient: bool = True):
        r"""Per-coordinate maps :math:`M_k(q_k) = A_k + B_k \cos q_k + C_k \sin q_k` (:math:`A_k + B_k q_k` on a
        linear coordinate) from ``cores [n, 3, r, r]`` over ``q [N, n]``, and optionally their slopes :math:`M_k'`,
        both ``[n, N, r, r]`` (``None`` for the slopes otherwise): the chain potential's and the chain inertia's."""
        flags = self.angular  # the buffer, [n]: broadcasts over the batch
        zero, one, c, s = torch.zeros_like(q), torch.ones_like(q), torch.cos(q), torch.sin(q)
        cores = cores.to(q.dtype)
        factors = torch.stack([one, torch.where(flags, c, q), torch.where(flags, s, zero)], -1)
        M = torch.einsum("bka,kaij->kbij", factors, cores)
        if not with_gradient:
            return M, None
        slopes = torch.stack([zero, torch.where(flags, -s, one), torch.where(flags, c, zero)], -1)
        return M, torch.einsum("bka,kaij->kbij", slopes, cores)

    def _inertia_chain(self, q: torch.Tensor, with_gradient: bool):
        r"""The chain inertia basis's :math:`F(q)` ``[N, n r, n]`` and, optionally, :math:`\partial_{q_k} F`
        ``[n, N, n r, n]``: link ``k``'s block is :math:`S_k V_k` with :math:`V_k = X_k(q_k) V_{k-1} + b_k
        e_k^\top` (``[N, r, n]``, column ``j`` the body velocity a unit rate of joint ``j`` gives link ``k``), the
        body-frame velocity recursion of a serial chain, so :math:`\tfrac12 \lVert F \dot q \rVert^2 = \sum_k
        \tfrac12 \lVert S_k V_k \dot q \rVert^2` is its kinetic energy with :math:`S_k^\top S_k` link ``k``'s
        spatial inertia, exactly at ``r = 6`` (3 on a planar chain)."""
        n = self.n_dof
        X, dX = self._core_maps(q, self.inertia_cores)
        b = self.inertia_motion.to(q.dtype)
        S = self.inertia_out.to(q.dtype)
        eye = torch.eye(n, dtype=q.dtype, device=q.device)
        V = dV = None
        blocks, dblocks = [], []
        for k in range(n):
            joint = b[k].unsqueeze(-1) * eye[k]  # [r, n]: joint k's motion in its own column
            if V is None:
                V = joint.expand(q.shape[0], -1, -1)
                if with_gradient:
                    dV = V.new_zeros(n, *V.shape)
            else:
                if with_gradient:  # d V_k / d q_j: X_k carries every earlier joint's, and q_k enters through X_k'
                    dV = X[k] @ dV + eye[k].view(n, 1, 1, 1) * (dX[k] @ V)
                V = X[k] @ V + joint
            blocks.append(S[k] @ V)
            if with_gradient:
                dblocks.append(S[k] @ dV)
        F = torch.cat(blocks, -2)
        return F, torch.cat(dblocks, -2) if with_gradient else None

    def _inertia_chain_force(self, q, qdot, qddot):
        r"""The chain inertia basis's share of :math:`\hat u` (energy unit), as :meth:`_inertia_force` defines it,
        from recursions over the links with no :math:`F` formed. Forward: the body velocities :math:`V_k` and their
        rates :math:`\dot V_k = X_k \dot V_{k-1} + \dot q_k X_k' V_{k-1} + b_k \ddot q_k` (so :math:`a_k = S_k V_k`,
        :math:`\dot a_k = S_k \dot V_k`). Backward, with :math:`G_k = S_k^\top S_k`: :math:`\mu_k = G_k V_k +
        X_{k+1}^\top \mu_{k+1}` (the pull-back of :math:`a`) and :math:`\rho_k = G_k \dot V_k + X_{k+1}^\top
        \rho_{k+1} + \dot q_{k+1} X_{k+1}'^\top \mu_{k+1}`. Joint ``k``'s force is then :math:`b_k^\top \rho_k -
        \mu_k^\top X_k' V_{k-1}`, which is :math:`(F^\top \dot a + \dot F^\top a)_k - ((\partial_q a)^\top a)_k`.
        Each sweep carries its two vectors side by side, one batched product per map and link."""
        n = self.n_dof
        qd, qdd = qdot.reshape(-1, n), qddot.reshape(-1, n)
        X, dX = self._core_maps(q.reshape(-1, n), self.inertia_cores)
        b = self.inertia_motion.to(q.dtype)
        S = self.inertia_out.to(q.dtype)
        G = S.transpose(-1, -2) @ S  # S_k^T a_k = G_k V_k: the outputs a_k are never formed
        states, turns = [], []  # [V_k, V_dot_k] as [N, r, 2]; X_k' V_{k-1} [N, r, 1]
        for k in range(n):
            joint = torch.stack([qd[:, k:k + 1] * b[k], qdd[:, k:k + 1] * b[k]], -1)  # b_k (qdot_k, qddot_k)
            if k:
                turn = dX[k] @ states[-1][..., :1]
                joint = joint + X[k] @ states[-1] + torch.cat([torch.zeros_like(turn), qd[:, k:k + 1, None] * turn], -1)
                turns.append(turn)
            states.append(joint)
        pulls = [None] * n  # [mu_k, rho_k] as [N, r, 2]
        for k in range(n - 1, -1, -1):
            pull = G[k] @ states[k]
            if k < n - 1:
                after = pulls[k + 1]
                bent = qd[:, k + 1:k + 2, None] * (dX[k + 1].transpose(-1, -2) @ after[..., :1])
                pull = pull + X[k + 1].transpose(-1, -2) @ after + torch.cat([torch.zeros_like(bent), bent], -1)
            pulls[k] = pull
        pulls = torch.stack(pulls)  # [n, N, r, 2]
        force = (pulls[..., 1] * b.unsqueeze(1)).sum(-1)  # b_k^T rho_k, [n, N]
        if n > 1:
            bend = (pulls[1:, ..., 0] * torch.stack(turns).squeeze(-1)).sum(-1)  # mu_k^T X_k' V_{k-1}
            force = torch.cat([force[:1], force[1:] - bend])
        return force.T.reshape(q.shape)

    def _mlp(self, n_in: int, n_out: int) -> nn.ModuleList:
        sizes = (n_in, *self.hidden_sizes, n_out)
        return nn.ModuleList(nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:]))

    def _basis(self, q: torch.Tensor, with_gradient: bool):
        r"""``potential_basis``'s :math:`w^\top \phi(q)` (``[*B]``) and, optionally, its gradient in ``q``
        (``[*B, n]``); only called with a basis, so the default model's hot paths pay nothing for it.

        :math:`w^\top \phi = W \times_1 f_1 \cdots \times_n f_n` with :math:`W` the weights as an ``n``-way tensor
        and :math:`f_k` coordinate ``k``'s factor, so nothing of :math:`\phi`'s size is formed per sample: a sweep
        from the left contracts :math:`W` factor by factor (``A_k``), one from the right forms the trailing products
        (``R_k``), and :math:`\partial_{q_k}` is ``A_{k-1}`` contracted with :math:`f_k'` and ``R_k`` (about
        3.5 :math:`|\phi|` multiply-adds per sample in all, where forming each coordinate's derivative row costs
        :math:`n |\phi|`).
        """
        if self.potential_basis == "chain":
            return self._chain(q, with_gradient)
        batch = q.shape[:-1]
        q = q.reshape(-1, self.n_dof)
        factors, slopes = self._factors(q, with_gradient)
        value, grad = self._sweep(factors, slopes, self.potential_weights.to(q.dtype) * self._basis_factor)
        value = value.reshape(batch)
        return (value, None) if grad is None else (value, grad.reshape(*batch, self.n_dof))

    @staticmethod
    def _sweep(factors: list, slopes: list, w: torch.Tensor):
        r""":math:`w^\top \phi` ``[N]`` and, where ``slopes`` are given, its gradient ``[N, n]`` (else ``None``), for
        weights ``w`` shared (``[K]``) or per sample (``[N, K]``); the sweeps of :meth:`_basis`, which explains them."""
        sizes = [f.shape[-1] for f in factors]
        shared = w.dim() == 1
        # A_0 = W, its first axis apart; then A_k: [N, rest], rest = the axes after k
        lefts = [w.view(sizes[0], -1) if shared else w.view(w.shape[0], sizes[0], -1)]
        contracted = factors[0] @ lefts[0] if shared else (factors[0].unsqueeze(-1) * lefts[0]).sum(1)
        lefts.append(contracted)
        for k in range(1, len(factors)):
            contracted = (factors[k].unsqueeze(-1) * contracted.view(-1, sizes[k], contracted.shape[-1] // sizes[k])).sum(1)
            lefts.append(contracted)
        value = contracted.squeeze(-1)
        if not slopes:
            return value, None
        rights = [factors[0].new_ones(factors[0].shape[0], 1)]  # R_n = 1, then R_{k} = f_{k+1} (x) R_{k+1}
        for k in range(len(factors) - 1, 0, -1):
            rights.append((factors[k].unsqueeze(-1) * rights[-1].unsqueeze(-2)).flatten(-2))
        rights.reverse()  # rights[k] = R_{k+1}: the product of the factors after coordinate k
        grads = []
        for k in range(len(factors)):
            if k == 0 and shared:  # W has no batch axis yet: one matmul
                grads.append((slopes[0] * (rights[0] @ lefts[0].T)).sum(-1))
                continue
            A = lefts[k].view(-1, sizes[k], rights[k].shape[-1])  # W contracted with the factors before k
            grads.append((slopes[k] * (A * rights[k].unsqueeze(-2)).sum(-1)).sum(-1))
        return value, torch.stack(grads, -1)

    def _chain(self, q: torch.Tensor, with_gradient: bool):
        r"""The chain basis: :math:`u^\top M_1(q_1) \cdots M_n(q_n) v` with :math:`M_k = A_k + B_k \cos q_k + C_k
        \sin q_k` (:math:`A_k + B_k q_k` on a linear coordinate), ``r x r`` cores and ends learned, and its gradient.

        A serial chain's gravity potential is :math:`g\, e_z^\top \sum_i m_i T_1 \cdots T_i \tilde c_i`, each
        homogeneous transform :math:`T_k` affine in :math:`(\cos q_k, \sin q_k)`; with the running sum carried as a
        fifth coordinate it is exactly such a product at ``r = 5``, whatever the masses and geometry: the multilinear
        basis's span restricted to what a chain can produce, in :math:`3 n r^2` weights where that basis needs
        :math:`3^n`. Left and right sweeps give every :math:`\partial_{q_k}` from one pass each.
        """
        batch, n = q.shape[:-1], self.n_dof
        q = q.reshape(-1, n)
        u, v = self.chain_ends.to(q.dtype)
        v = v * self._basis_factor  # the factor on the product, through its right end
        M, dM = self._core_maps(q, self.chain_cores, with_gradient)  # [n, N, r, r]
        lefts = [u.expand(q.shape[0], -1)]  # lefts[k] = u^T M_1 ... M_k
        for k in range(n):
            lefts.append((lefts[-1].unsqueeze(-2) @ M[k]).squeeze(-2))
        value = (lefts[-1] @ v).reshape(batch)
        if not with_gradient:
            return value, None
        rights = [v.expand(q.shape[0], -1)]  # then M_k ... M_n v, from the right
        for k in range(n - 1, 0, -1):
            rights.append((M[k] @ rights[-1].unsqueeze(-1)).squeeze(-1))
        rights.reverse()  # rights[k] = M_{k+1} ... M_n v (0-based k)
        grad = torch.einsum("kbi,kbij,kbj->bk", torch.stack(lefts[:n]), dM, torch.stack(rights))
        return value, grad.reshape(*batch, n)

    # ------------------------------------------------------------- networks
    def _features(self, q: torch.Tensor, with_jacobian: bool):
        """Network inputs ``x = (sin q_a, cos q_a, q_l)`` and, optionally, ``dx/dq`` laid out as ``[n, *B, F]``.

        The derivative index leads in every Jacobian here, so the per-layer products with the activation's slope
        broadcast over the leading dimension (contiguous rows): about twice as fast as broadcasting over a middle one.
        """
        qa, ql = q.index_select(-1, self._angular_idx), q.index_select(-1, self._linear_idx)
        sa, ca = torch.sin(qa), torch.cos(qa)
        x = torch.cat([sa, ca, ql], -1)
        if not with_jacobian:
            return x, None
        lead = (self.n_dof, *([1] * (q.dim() - 1)))
        sel_a = self._select_angular.to(q.dtype).view(*lead, self._select_angular.shape[1])
        sel_l = self._select_linear.to(q.dtype).view(*lead, self._select_linear.shape[1])
        jac = torch.cat([sel_a * ca, -(sel_a * sa), sel_l.expand(self.n_dof, *q.shape[:-1], -1)], -1)
        return x, jac

    @staticmethod
    def _pullback(layers: nn.ModuleList, slopes: list[torch.Tensor], g_out: torch.Tensor) -> torch.Tensor:
        """Reverse mode by hand: the gradient in the network's input of ``<g_out, net(x)>``, per sample.

        Plain matmuls, so autograd differentiates it again for the parameter gradient (no nested ``autograd.grad``).
        """
        g = g_out @ layers[-1].weight
        for layer, slope in zip(reversed(layers[:-1]), reversed(slopes)):
            g = (g * slope) @ layer.weight
        return g

    def _run(self, layers: nn.ModuleList, x: torch.Tensor, jac: torch.Tensor | None, value: bool = True,
             slopes: list | None = None):
        """Forward an MLP; with ``jac = dx/dq`` (``[m, *B, F]``, ``m`` directions) also return ``d out`` along them
        (forward mode).

        Values and Jacobian rows stay separate tensors: slicing one stacked tensor would cost a zero-filled buffer
        per slice in the backward pass, more than the extra matmul. ``value=False`` skips the output layer's value
        (``None``), which the dynamics never need from the potential (only its gradient ``G``). A ``slopes`` list
        receives each hidden layer's activation slope, for :meth:`_pullback`.
        """
        act, dact = _ACTIVATIONS[self.activation]
        if jac is None and slopes is None:
            for layer in layers[:-1]:
                x = act(layer(x))
            return layers[-1](x), None
        for layer in layers[:-1]:
            z = F.linear(x, layer.weight, layer.bias)
            x = act(z)
            slope = dact(z, x)
            if slopes is not None:
                slopes.append(slope)
            if jac is not None:
                jac = (jac @ layer.weight.T) * slope
        last = layers[-1]
        out = F.linear(x, last.weight, last.bias) if value else None
        return out, None if jac is None else jac @ last.weight.T

    def _factor(self, x: torch.Tensor, jx: torch.Tensor | None, slopes: list | None = None):
        """Lower-triangular ``R``, and with ``jx`` (``[m, *B, F]``) its derivatives ``[m, *B, n, n]`` along those
        directions and the diagonal's softplus slope (``None, None`` without); ``slopes`` as in :meth:`_run`."""
        n = self.n_dof
        raw, jraw = self._run(self.mass_net, x, jx, slopes=slopes)
        # a constant, so jraw is unchanged; added even when it is zero (no prior): a Python flag to skip it would not
        # reach a collector's workers, which receive only the model's tensors
        raw = raw + self._raw_prior.to(raw.dtype)
        diag = raw[..., :n] + self.diagonal_shift
        packed = torch.cat([F.softplus(diag) + self.diagonal_min, raw[..., n:]], -1)
        R = (packed @ self._scatter).unflatten(-1, (n, n))
        if jraw is None:
            return R, None, None
        sig = torch.sigmoid(diag)
        jpacked = torch.cat([jraw[..., :n] * sig, jraw[..., n:]], -1)
        return R, (jpacked @ self._scatter).unflatten(-1, (n, n)), sig

    # --------------------------------------------------------- public terms
    @property
    def energy_scale(self) -> float:
        """The energy unit :math:`s_0` (kg m^2 for an arm); assigning it (the identification does) updates it in place."""
        return float(self._energy_scale)

    @energy_scale.setter
    def energy_scale(self, value: float) -> None:
        if not float(value) > 0:
            raise ValueError(f"DeLaN: energy_scale must be > 0, got {value}.")
        self._energy_scale.fill_(float(value))
        self._refresh_ratio()

    @property
    def potential_scale(self) -> float | None:
        """The potential's own unit :math:`s_P` (N m per rad for an arm), ``None`` where it is the energy unit."""
        value = float(self._potential_scale)
        return value if value > 0 else None

    @potential_scale.setter
    def potential_scale(self, value: float | None) -> None:
        if value is not None and not float(value) > 0:
            raise ValueError(f"DeLaN: potential_scale must be > 0 or None, got {value}.")
        self._potential_scale.fill_(0.0 if value is None else float(value))
        self._refresh_ratio()

    @property
    def inertia_prior(self) -> list[list[float]] | None:
        r"""The constant mass matrix :math:`\hat D` starts from (``None``: none); see the class docstring."""
        return self._prior.tolist() if bool(self._prior.any()) else None

    @inertia_prior.setter
    def inertia_prior(self, M) -> None:
        if M is None:
            self._prior.zero_()
            self._raw_prior.zero_()
            return
        M = torch.as_tensor(M, dtype=torch.float64, device=self._prior.device)  # a model moved to a GPU keeps working
        n = self.n_dof
        if M.shape != (n, n) or not torch.isfinite(M).all() or not torch.allclose(M, M.T):
            raise ValueError(f"DeLaN: inertia_prior must be a finite symmetric [{n}, {n}] matrix, got shape "
                             f"{tuple(M.shape)}.")
        eye = torch.eye(n, dtype=torch.float64, device=M.device)
        target = M / float(self.scale()) - self.epsilon * eye  # R R^T at zero network outputs
        L, info = torch.linalg.cholesky_ex(target)
        if int(info) or bool((L.diagonal() <= self.diagonal_min).any()):
            raise ValueError(f"DeLaN: inertia_prior must be positive definite with every Cholesky diagonal entry "
                             f"above diagonal_min ({self.diagonal_min}) in the energy unit; got eigenvalues "
                             f"{torch.linalg.eigvalsh(M).tolist()} at unit {float(self.scale()):.4g}.")
        # softplus(raw + shift) + diagonal_min = L_ii: the inverse softplus, log(expm1(y)), of L_ii - diagonal_min
        diag = torch.log(torch.expm1(L.diagonal() - self.diagonal_min)) - self.diagonal_shift
        packed = L.reshape(-1) @ self._scatter.double().T  # the packed outputs at L's lower triangle
        self._raw_prior.copy_(torch.cat([diag, packed[n:]]))
        self._prior.copy_(M)

    def _refresh_ratio(self) -> None:
        """``_ratio`` = :math:`s_P / s_0`, the potential network's output in the energy unit (1 without a unit of its
        own)."""
        own = float(self._potential_scale)
        self._ratio.fill_(own / float(self._energy_scale) if own > 0 else 1.0)

    def scale(self) -> torch.Tensor:
        """The energy unit in use: ``energy_scale``, times the learned factor with ``learn_energy_scale`` (a 0-dim
        tensor; float64 without the factor, which multiplies float32 tensors exactly as the Python float did)."""
        if self.learn_energy_scale:
            gain = self.log_energy_gain.exp()
            return self._energy_scale.to(gain.dtype) * gain
        return self._energy_scale

    def mass_matrix(self, q: torch.Tensor) -> torch.Tensor:
        r""":math:`\hat D(q) = \hat R \hat R^\top + \epsilon I` (eq. 13; plus :math:`F^\top F` with an inertia
        basis), ``[*B, n, n]``."""
        R, _, _ = self._factor(self._features(q, False)[0], None)
        eye = torch.eye(self.n_dof, dtype=q.dtype, device=q.device)
        D = R @ R.transpose(-1, -2) + self.epsilon * eye
        if self.inertia_basis is not None:
            F = self._inertia(q, False)[0]
            D = D + (F.transpose(-1, -2) @ F).reshape(D.shape)
        return self.scale() * D

    def potential(self, q: torch.Tensor) -> torch.Tensor:
        r"""Potential energy :math:`\hat P_\xi(q)`, ``[*B]``."""
        out = (self._run(self.potential_net, self._features(q, False)[0], None)[0].squeeze(-1)
               if self.potential_network_used else torch.zeros(q.shape[:-1], dtype=q.dtype, device=q.device))
        if self.potential_basis is not None:
            out = out + self._basis(q, False)[0]
        return self.scale() * self._ratio * out

    def lagrangian(self, q: torch.Tensor, qdot: torch.Tensor) -> torch.Tensor:
        r""":math:`\hat L = \tfrac12 \dot q^\top \hat D(q) \dot q - \hat P(q)` (eq. 9), ``[*B]``.

        Evaluated as :math:`s\,(\tfrac12 (\lVert \hat R^\top \dot q \rVert^2 + \epsilon \lVert \dot q \rVert^2)
        - \hat P_{net})` on features computed once: the Hessian path differentiates this function twice, so every
        op saved here is saved three times in a training step.
        """
        x, _ = self._features(q, False)
        R, _, _ = self._factor(x, None)
        v = (qdot.unsqueeze(-2) @ R).squeeze(-2)  # (R^T qdot)^T
        potential = self._run(self.potential_net, x, None)[0].squeeze(-1) if self.potential_network_used else 0.0
        if self.potential_basis is not None:
            potential = potential + self._basis(q, False)[0]
        kinetic = 0.5 * (v.square().sum(-1) + self.epsilon * qdot.square().sum(-1))
        if self.inertia_basis is not None:
            F = self._inertia(q, False)[0]
            kinetic = kinetic + 0.5 * (F @ qdot.reshape(-1, self.n_dof, 1)).square().sum((-1, -2)).reshape(kinetic.shape)
        return self.scale() * (kinetic - self._ratio * potential)

    def terms(self, q: torch.Tensor, qdot: torch.Tensor):
        r"""Structured path: ``(D, C, G)`` of eq. (4) from the networks' forward-mode Jacobians.

        :math:`C_{ij} = \sum_k \tfrac12 (\partial_{q_k} D_{ij} + \partial_{q_j} D_{ik} - \partial_{q_i} D_{jk})
        \dot q_k`, which is eq. (14) since :math:`\partial^3 \hat L / \partial q_k \partial \dot q_i \partial \dot q_j
        = \partial_{q_k} \hat D_{ij}`; :math:`G = \partial \hat P / \partial q` (eq. 15).
        """
        n = self.n_dof
        x, jx = self._features(q, True)
        R, dR, _ = self._factor(x, jx)
        scale = self.scale()
        Rt = R.transpose(-1, -2)
        D = scale * (R @ Rt + self.epsilon * torch.eye(n, dtype=q.dtype, device=q.device))
        dR_Rt = scale * (dR @ Rt)
        dD = dR_Rt + dR_Rt.transpose(-1, -2)  # dD[k, ..., i, j] = d D_ij / d q_k
        if self.inertia_basis is not None:  # plus F^T F and its derivatives, then one Christoffel step for both
            FtF, dFtF = self._inertia_gram(q)
            D = D + scale * FtF.reshape(D.shape)
            dD = dD + scale * dFtF.reshape(dD.shape)
        qdot_k = qdot.movedim(-1, 0)
        D_dot = (qdot_k[..., None, None] * dD).sum(0)  # sum_k qdot_k dD_k
        M = (dD @ qdot.unsqueeze(-1)).squeeze(-1).movedim(0, -2)  # M[..., a, c] = (dD_a qdot)_c
        C = 0.5 * (D_dot + M.transpose(-1, -2) - M)
        G = (self._run(self.potential_net, x, jx, value=False)[1].squeeze(-1).movedim(0, -1)
             if self.potential_network_used else torch.zeros_like(q))
        if self.potential_basis is not None:
            G = G + self._basis(q, True)[1]
        return D, C, (scale * self._ratio) * G

    def _inertia_gram(self, q):
        r"""The inertia basis's :math:`F^\top F` ``[N, n, n]`` over ``q`` flattened to ``[N, n]``, and its derivatives
        ``[n, N, n, n]`` (index ``k``: :math:`\partial_{q_k}`), in the energy unit, for :meth:`terms`."""
        F, dF = self._inertia(q, True)
        FdF = F.transpose(-1, -2) @ dF  # F^T dF / dq_k
        return F.transpose(-1, -2) @ F, FdF + FdF.transpose(-1, -2)

    def _inertia_force(self, q, qdot, qddot):
        r"""The inertia basis's share of :math:`\hat u` (in the energy unit): with :math:`a = F \dot q`,
        :math:`F^\top F \ddot q + \dot F^\top a + F^\top \dot F \dot q - (\partial_q a)^\top a`, which is
        :math:`\tfrac{d}{dt} \partial_{\dot q} T_F - \partial_q T_F` of :math:`T_F = \tfrac12 \lVert F \dot q
        \rVert^2`. No per-coordinate :math:`\partial_{q_k} \phi` is formed: :math:`\dot F` is the weights on
        :math:`\phi`'s rate along :math:`\dot q` (forward mode through the product of the factors), and
        :math:`(\partial_q a)^\top a = \nabla_q (h^\top \phi)` with :math:`h_f = a^\top W_f \dot q` held fixed, one
        :meth:`_sweep` with per-sample weights."""
        if self.inertia_basis == "chain":
            return self._inertia_chain_force(q, qdot, qddot)
        n, m = self.n_dof, self.inertia_rows
        qd, qdd = qdot.reshape(-1, n, 1), qddot.reshape(-1, n, 1)
        factors, slopes = self._factors(q.reshape(-1, n), True)
        phi, phi_dot = factors[0], slopes[0] * qd[:, 0]
        for k in range(1, n):  # the product rule, factor by factor: (phi (x) f)' = phi' (x) f + phi (x) f' qdot_k
            f, f_dot = factors[k], slopes[k] * qd[:, k]
            phi_dot = (phi_dot.unsqueeze(-1) * f.unsqueeze(-2) + phi.unsqueeze(-1) * f_dot.unsqueeze(-2)).flatten(-2)
            phi = (phi.unsqueeze(-1) * f.unsqueeze(-2)).flatten(-2)
        W = self.inertia_weights.to(q.dtype).flatten(1) * self._inertia_factor
        F, F_dot = (torch.cat([phi, phi_dot]) @ W).unflatten(-1, (m, n)).chunk(2)
        a = F @ qd  # [N, m, 1]
        h = (a @ qd.transpose(-1, -2)).flatten(1) @ W.T  # [N, K]: sum_{m, n} W_fmn a_m qdot_n
        pulled = self._sweep(factors, slopes, h)[1]  # [N, n]: (d a / d q)^T a
        Ft = F.transpose(-1, -2)
        force = (Ft @ (F @ qdd + F_dot @ qd) + F_dot.transpose(-1, -2) @ a).squeeze(-1) - pulled
        return force.reshape(q.shape)

    def inverse_dynamics(self, q, qdot, qddot, method: str = "structured") -> torch.Tensor:
        r"""The generalised force :math:`\hat u` that produces ``qddot`` at ``(q, qdot)`` (eq. 11).

        ``method="structured"`` computes :math:`\hat D \ddot q + \hat C \dot q + \hat G`;
        ``method="hessian"`` evaluates eq. (11) literally with ``torch.func`` derivatives of :math:`\hat L`:
        :math:`\partial^2_{\dot q} \hat L \, \ddot q + \partial_q \partial_{\dot q} \hat L \, \dot q
        - \partial_q \hat L` (see :meth:`_inverse_dynamics_hessian`).
        """
        if method == "structured":
            return self._inverse_dynamics_structured(q, qdot, qddot)
        if method != "hessian":
            raise ValueError(f"inverse_dynamics: unknown method {method!r}, expected 'structured' or 'hessian'.")
        return self._inverse_dynamics_hessian(q, qdot, qddot)

    def _inverse_dynamics_structured(self, q, qdot, qddot):
        r""":math:`\hat D \ddot q + \hat C \dot q + \hat G` from one directional derivative and one pull-back.

        With :math:`\dot R = \sum_k \dot q_k \partial_k \hat R` (forward mode along :math:`\dot q`) and
        :math:`v = \hat R^\top \dot q`, the Coriolis force is :math:`\hat C \dot q = \dot D \dot q - \tfrac12
        \partial_q (\dot q^\top \hat D \dot q) = s\,(\dot R v + \hat R \dot R^\top \dot q - \nabla_q(\dot q^\top
        \hat R v))`, the gradient with :math:`v` held fixed. That gradient and :math:`\hat G = \nabla_q \hat P` are
        one reverse-mode pull-back through both networks, written out (:meth:`_pullback`). Each network thus runs
        about three passes whatever :math:`n`, where :meth:`terms` propagates one Jacobian row per coordinate (the
        perf table's loss rows at ``n = 2, 3, 7``).
        """
        n = self.n_dof
        qa, ql = q.index_select(-1, self._angular_idx), q.index_select(-1, self._linear_idx)
        sa, ca = torch.sin(qa), torch.cos(qa)
        x = torch.cat([sa, ca, ql], -1)
        # the features' derivative along qdot: d sin = cos dq, d cos = -sin dq, the linear coordinates as they are
        da, dl = qdot.index_select(-1, self._angular_idx), qdot.index_select(-1, self._linear_idx)
        slopes, p_slopes = [], []
        R, dR, sig = self._factor(x, torch.cat([da * ca, -(da * sa), dl], -1).unsqueeze(0), slopes)
        R_dot = dR[0]
        Rt = R.transpose(-1, -2)
        qdot_c = qdot.unsqueeze(-1)
        v = Rt @ qdot_c  # [*B, n, 1]
        # the pull-back's seed: d(qdot^T R v)/dR = qdot v^T, through the packing (the softplus on the diagonal)
        g_packed = (qdot_c @ v.transpose(-1, -2)).flatten(-2) @ self._scatter.T
        g_raw = torch.cat([g_packed[..., :n] * sig, g_packed[..., n:]], -1)
        # one pull-back to the features for both networks: grad (qdot^T R v) - grad P_net
        g_x = self._pullback(self.mass_net, slopes, g_raw)
        if self.potential_network_used:
            self._run(self.potential_net, x, None, value=False, slopes=p_slopes)
            g_x = g_x - self._pullback(self.potential_net, p_slopes, self._ratio.to(x).expand(*x.shape[:-1], 1))
        n_a = qa.shape[-1]
        g_a = g_x[..., :n_a] * ca - g_x[..., n_a:2 * n_a] * sa
        grad_q = g_a @ self._select_angular.to(q.dtype).T + g_x[..., 2 * n_a:] @ self._select_linear.to(q.dtype).T
        if self.potential_basis is not None:
            grad_q = grad_q - self._ratio.to(q.dtype) * self._basis(q, True)[1]
        inertial = (R @ (Rt @ qddot.unsqueeze(-1))).squeeze(-1) + self.epsilon * qddot
        coriolis = (R_dot @ v + R @ (R_dot.transpose(-1, -2) @ qdot_c)).squeeze(-1)
        force = inertial + coriolis - grad_q
        if self.inertia_basis is not None:
            force = force + self._inertia_force(q, qdot, qddot)
        return self.scale() * force

    def _inverse_dynamics_hessian(self, q, qdot, qddot):
        r"""Eq. (11) as one Hessian-vector product of :math:`\hat L`, reverse mode over reverse mode, on the whole batch.

        The first two terms of eq. (11) are the :math:`\dot q` rows of the Hessian of :math:`\hat L(q, \dot q)`
        applied to :math:`(\dot q, \ddot q)`; the Hessian is symmetric, so they are the gradient in :math:`\dot q`
        of :math:`\partial_q \hat L \cdot \dot q' + \partial_{\dot q} \hat L \cdot \ddot q` with the direction
        :math:`(\dot q', \ddot q)` held constant — no :math:`n \times n` Hessian, and :math:`\partial_q \hat L` comes
        out of the same inner gradient. Samples are independent, so the gradient of the batch sum is the per-sample
        gradient without ``vmap``. Reverse over reverse rather than ``jacfwd`` over ``grad``: cheaper (docs/performance.md), and
        ``torch.compile`` traces it (``jacfwd`` over ``grad`` in ``vmap`` fails in fake-tensor propagation on
        ``_fw_primal``).
        """
        def energy(q_, qdot_):
            return self.lagrangian(q_, qdot_).sum()

        def directional(q_, qdot_):
            dL_dq, dL_dqdot = grad(energy, argnums=(0, 1))(q_, qdot_)
            return (dL_dq * qdot).sum() + (dL_dqdot * qddot).sum(), dL_dq

        d_dt_dL_dqdot, dL_dq = grad(directional, argnums=1, has_aux=True)(q, qdot)
        return d_dt_dL_dqdot - dL_dq

    def _lagrangian_single(self, q, qdot):
        return self.lagrangian(q.unsqueeze(0), qdot.unsqueeze(0)).squeeze(0)

    def terms_from_lagrangian(self, q: torch.Tensor, qdot: torch.Tensor):
        r"""Proposition 1 literally: ``(D, C, G)`` from ``torch.func`` derivatives of :math:`\hat L` (eqs. 13-15).

        The reference for the structured :meth:`terms`; slower, and used by the tests to prove they agree.
        """
        batch = q.shape[:-1]
        D, C, G = vmap(self._terms_single)(q.reshape(-1, self.n_dof), qdot.reshape(-1, self.n_dof))
        n = self.n_dof
        return D.reshape(*batch, n, n), C.reshape(*batch, n, n), G.reshape(*batch, n)

    def _terms_single(self, q, qdot):
        L = self._lagrangian_single
        hess = jacfwd(grad(L, argnums=1), argnums=1)  # D_ij = d2L / dqdot_i dqdot_j (eq. 13)
        D = hess(q, qdot)
        T = jacfwd(hess, argnums=0)(q, qdot)  # T[i, j, k] = d3L / dqdot_i dqdot_j dq_k
        # eq. (14): C_ij = sum_k 1/2 (T_ijk + T_ikj - T_jki) qdot_k, with T symmetric in its first two indices.
        C = 0.5 * (T @ qdot + T.transpose(1, 2) @ qdot - torch.einsum("jki,k->ij", T, qdot))

        def reduced(q_, qdot_):  # L - 1/2 sum_i qdot_i dL/dqdot_i (eq. 15)
            return L(q_, qdot_) - 0.5 * qdot_ @ grad(L, argnums=1)(q_, qdot_)

        G = -grad(reduced, argnums=0)(q, qdot)
        return D, C, G
