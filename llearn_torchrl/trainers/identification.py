r"""The identification phase: open-loop excitation before any model exists, and the scales read off it.

Before iteration 1 the controller has no model and no gains, and DeLaN needs its energy unit (an arm's inertia is
~1 kg m^2, a Crazyflie's ~1e-5). :func:`excite` drives the plant with Gaussian forces alone (no feedback; episodes
end at the environment's tracking-error bound and restart), and :func:`estimate_scales` reads the typical inertia
and force off those transitions by least squares. Those plant steps count as samples and stay in the replay buffer.
"""
from __future__ import annotations

import torch
from tensordict import TensorDict

from llearn_torchrl.envs.tracking import TrackingEnvBase


@torch.no_grad()
def excite(env: TrackingEnvBase, steps: int, sigma, *, generator: torch.Generator | None = None,
           episode_steps: int = 12, min_kept: float = 0.5, settle_kept: float = 0.9,
           back_off: float = 0.25) -> TensorDict:
    r"""``steps`` plant steps of zero-mean Gaussian forces of std ``sigma`` (per coordinate), clipped to the limits.

    Each system restarts every ``episode_steps`` steps (at rest at a new start of its reference, so a family spreads
    the starts over its workspace): short bursts keep the plant near where it started, where a constant-inertia
    fit (:func:`estimate_scales`) describes it, and away from tumbling.

    **Backing off.** ``sigma`` sized from the actuator limits alone can be far too strong for a light joint (the
    iiwa's wrist: 15 % of its 300 N m limit turns it past a 1 rad bound within one step, so nothing is kept). After
    each round of bursts (``episode_steps`` steps of every system), if fewer than ``min_kept`` of the round's
    transitions stayed inside the env's tracking-error bound, the coordinates that accelerated most are excited
    less: with :math:`r_j` coordinate j's RMS acceleration over the round (measured, finite differences of
    ``qdot``), every std is scaled by :math:`\min(1, b\, \max_i r_i / r_j)` (``b = back_off``), so the largest
    response falls by ``b`` and the coordinates already below ``b`` of it keep their std: the heavy joints stay
    excited at the limits' share while a light wrist is brought down to the accelerations the rest reach. Once it
    has backed off, it goes on after every round that keeps fewer than ``settle_kept`` (a plant the limits misjudge
    is excited until nine transitions in ten stay in bounds, not until half do). On a plant the limits
    suit, no round triggers it and the forces are exactly those of a fixed ``sigma``. The
    std each transition was drawn with is returned under ``"excitation_sigma"``, so the caller can size later
    noise from where the back-off ended (:class:`~llearn_torchrl.trainers.LLearningTrainer` does).

    Returns the transitions as a ``[systems, steps / systems]`` TensorDict with the keys of a collector's batch
    (``q``, ``qdot``, ``time``, ``action`` and ``("next", ...)``: ``q``, ``qdot``, ``u_applied``, ``terminated``,
    ``done`` (set where a burst or an episode ended), ...) and ``excitation_sigma``. ``steps`` must be a multiple of
    the env's number of systems.

    Examples:
        >>> from llearn_torchrl.envs import Arm2DOFEnv
        >>> data = excite(Arm2DOFEnv("sine", batch_size=4), 96, sigma=4.5)
        >>> data.shape, bool(data["action"].abs().max() <= 30)
        (torch.Size([4, 24]), True)

        Forces far beyond what the arm can take inside a 0.01 rad bound: the std backs off after the first round.

        >>> tight = Arm2DOFEnv("sine", batch_size=4, max_tracking_error=0.01)
        >>> data = excite(tight, 96, sigma=30.0, generator=torch.Generator().manual_seed(0))
        >>> data["excitation_sigma"][0, 0].tolist(), bool((data["excitation_sigma"][0, -1] < 30).all())
        ([30.0, 30.0], True)
    """
    base = getattr(env, "base_env", env)
    systems = max(base.batch_size.numel(), 1)
    if steps <= 0 or steps % systems:
        raise ValueError(f"excite: steps ({steps}) must be a positive multiple of the env's {systems} systems.")
    if episode_steps < 1:
        raise ValueError(f"excite: episode_steps must be >= 1, got {episode_steps}.")
    if not 0.0 <= min_kept <= settle_kept <= 1.0 or not 0.0 < back_off < 1.0:
        raise ValueError(f"excite: expected 0 <= min_kept <= settle_kept <= 1 and 0 < back_off < 1, got min_kept="
                         f"{min_kept}, settle_kept={settle_kept}, back_off={back_off}.")
    sigma = torch.as_tensor(sigma, dtype=base.dtype).expand(base.n_dof).clone()
    base.reset_systems()
    rows, nexts = [], []
    response, ended, target = [], 0, min_kept
    for k in range(steps // systems):
        obs = base.measure()
        u = sigma * torch.randn(obs["q"].shape, generator=generator, dtype=base.dtype)
        u = torch.maximum(torch.minimum(u, base.action_high), base.action_low)
        extra, terminated, truncated = base.advance(u)
        done = terminated | truncated
        if (k + 1) % episode_steps == 0:
            done = torch.ones_like(done)
        nxt = base.measure()
        rows.append({**obs, "action": u, "excitation_sigma": sigma.expand_as(u).clone()})
        nexts.append({**nxt, **extra, "terminated": terminated, "truncated": truncated, "done": done})
        ended += int(terminated.sum())
        response.append((nxt["qdot"] - obs["qdot"]).reshape(-1, base.n_dof).cpu() / base.control_dt)
        if (k + 1) % episode_steps == 0:  # the round of bursts is over: back off if too much of it left the bound
            if ended > (1.0 - target) * systems * episode_steps:
                acc = torch.cat(response)
                acc = acc[torch.isfinite(acc).all(-1)]
                r = acc.pow(2).mean(0).sqrt() if acc.numel() else torch.ones(base.n_dof, dtype=acc.dtype)
                if not (r > 0).any():
                    r = torch.ones_like(r)
                scale = (back_off * r.max() / r.clamp_min(1e-30)).clamp(max=1.0)
                sigma = sigma * scale.to(sigma)
                target = settle_kept
            response, ended = [], 0
        if done.any():
            base.reset_systems(done.reshape(base.batch_size))
    stack = lambda items: {k: torch.stack([r[k] for r in items], -2) for k in items[0]}  # noqa: E731
    data = TensorDict({**stack(rows), "next": stack(nexts)}, batch_size=(*base.batch_size, steps // systems))
    return data.reshape(systems, steps // systems)


INERTIA_FITS = ("forward", "inverse")


@torch.no_grad()
def estimate_scales(q: torch.Tensor, qdot: torch.Tensor, qddot: torch.Tensor, u: torch.Tensor,
                    angular: torch.Tensor | None = None, inertia_fit: str = "forward") -> dict:
    r"""Typical inertia, force, velocity and acceleration of a plant, from samples ``(q, qdot, qddot, u)``.

    One least-squares fit of :math:`u \approx M \ddot q + b + K \dot q + P \phi(q)`, with
    :math:`\phi = (\sin q_a, \cos q_a, q_l)` (a gravity-like term), gives a constant inertia :math:`M` (its
    symmetric part is ``inertia_matrix``, its diagonal ``diagonal_inertia``) and the geometric mean of its positive
    eigenvalues the inertia scale (the DeLaN's ``energy_scale``). A joint fit matters: a per-coordinate one would
    leave the coupling :math:`M_{ij} \ddot q_j` out and bias every :math:`M_{ii}`. If no eigenvalue is positive it falls back to
    :math:`\mathrm{rms}(u) / \mathrm{rms}(\ddot q)`. The other scales are per-coordinate RMS values (floored).
    ``potential_share`` (per coordinate, from the forward fit whatever ``inertia_fit``): the RMS of the fitted
    gravity-like part :math:`P \phi(q)` about its mean, over the RMS of :math:`u` (``benchmarks/potential_share.py``
    measures it on every shipped plant's excitation).

    ``inertia_fit="inverse"`` (beyond the paper) fits the other way round, :math:`\ddot q \approx A u + \dots` on the
    same state features, and takes :math:`M = \mathrm{sym}(A)^{-1}`. Under open-loop excitation the force is drawn
    independently of the state, so :math:`A` estimates the mean :math:`D^{-1}` without bias, whereas the forward fit
    regresses on :math:`\ddot q`, whose gravity- and Coriolis-driven part the features do not explain: that part
    attenuates :math:`M` (errors in the regressor). Where :math:`\mathrm{sym}(A)` is not positive definite (a
    direction the forces barely move), :math:`M` keeps its eigenvectors and inverts the positive eigenvalues only,
    and the scale is their geometric mean; ``inertia_fit`` in the result says which fit was used.

    Examples:
        >>> import torch
        >>> gen = torch.Generator().manual_seed(0)
        >>> q, qdot, qddot = (torch.randn(500, 2, generator=gen) for _ in range(3))
        >>> u = qddot @ torch.tensor([[2.0, 0.3], [0.3, 0.5]]) + 3.0 * torch.sin(q)  # coupled inertia and a gravity
        >>> scales = estimate_scales(q, qdot, qddot, u)
        >>> [round(m, 3) for m in scales["diagonal_inertia"]]
        [2.0, 0.5]
        >>> [round(s, 2) for s in scales["potential_share"]]  # the gravity's share of each force; 0 with none
        [0.69, 0.97]

        A chain's gravity, ``sin(q1 + q2)``, is not among the features: the forward fit's inertia shrinks, the
        inverse fit's does not (the forces are drawn independently of the state, as the excitation's are).

        >>> q, qdot, u = (torch.randn(2000, 2, generator=gen) for _ in range(3))
        >>> D = torch.tensor([[2.0, 0.3], [0.3, 0.5]])
        >>> qddot = torch.linalg.solve(D, (u - 3.0 * torch.sin(q.sum(-1, keepdim=True))).T).T
        >>> [[round(m, 1) for m in estimate_scales(q, qdot, qddot, u, inertia_fit=fit)["diagonal_inertia"]]
        ...  for fit in ("forward", "inverse")]
        [[1.1, 0.2], [2.1, 0.5]]
    """
    if inertia_fit not in INERTIA_FITS:
        raise ValueError(f"inertia_fit: expected one of {INERTIA_FITS}, got {inertia_fit!r}.")
    q, qdot, qddot, u = (x.reshape(-1, x.shape[-1]).to(torch.float64) for x in (q, qdot, qddot, u))
    n = q.shape[-1]
    features = constant_inertia_features(q, qdot, qddot, angular)  # [samples, features], qddot first
    forward = torch.linalg.lstsq(features, u).solution  # u = M qddot + b + K qdot + P phi(q)
    gravity = features[:, 2 * n + 1:] @ forward[2 * n + 1:]
    if inertia_fit == "forward":
        M = forward[:n].T
        M = 0.5 * (M + M.T)
        eig = torch.linalg.eigvalsh(M)
    else:
        A = torch.linalg.lstsq(torch.cat([u, features[:, n:]], -1), qddot).solution[:n].T  # qddot = A u + ...
        inv_eig, vec = torch.linalg.eigh(0.5 * (A + A.T))
        eig = torch.where(inv_eig > 0, 1.0 / inv_eig, inv_eig)  # a direction with no positive response: left < 0
        M = vec @ torch.diag(eig) @ vec.T
    positive = eig[eig > 0]
    rms = lambda x: x.pow(2).mean(0).sqrt()  # noqa: E731
    if positive.numel() and torch.isfinite(positive).all():
        inertia = float(positive.log().mean().exp())
    else:
        inertia = float(rms(u).mean() / rms(qddot).mean().clamp_min(1e-12))
    floor = lambda x: x.clamp_min(1e-6 * float(x.max().clamp_min(1e-30)))  # noqa: E731
    return {
        "inertia_scale": inertia, "inertia_matrix": M.tolist(), "diagonal_inertia": torch.diagonal(M).tolist(),
        "inertia_fit": inertia_fit,
        "force_scale": floor(rms(u)).tolist(),
        "velocity_scale": floor(rms(qdot)).tolist(), "acceleration_scale": floor(rms(qddot)).tolist(),
        "potential_share": (rms(gravity - gravity.mean(0)) / rms(u).clamp_min(1e-30)).tolist(),
    }


POTENTIAL_UNITS = ("energy", "force")


def potential_unit(scales: dict, unit: str) -> float | None:
    r"""The DeLaN's potential unit (``DeLaN.potential_scale``) from :func:`estimate_scales`' ``scales``.

    ``"energy"``: ``None``, the paper's single unit for both energies (eq. 9). ``"force"``: the geometric mean of
    ``force_scale``, the typical applied force, which the gravity torques a potential must produce are of the order of
    (at rest the force is the gravity); the potential network's outputs then stay of order one whatever the plant's
    :math:`g / l`.

    Examples:
        >>> potential_unit({"force_scale": [4.0, 1.0]}, "force"), potential_unit({"force_scale": [4.0]}, "energy")
        (2.0, None)
    """
    if unit not in POTENTIAL_UNITS:
        raise ValueError(f"potential unit: expected one of {POTENTIAL_UNITS}, got {unit!r}.")
    if unit == "energy":
        return None
    force = torch.as_tensor(scales["force_scale"], dtype=torch.float64)
    return float(force.log().mean().exp())


def constant_inertia_features(q: torch.Tensor, qdot: torch.Tensor, qddot: torch.Tensor,
                              angular: torch.Tensor | None = None) -> torch.Tensor:
    r"""The regressors of :func:`estimate_scales`' least-squares fit of a constant-inertia model,
    :math:`(\ddot q, 1, \dot q, \sin q_a, \cos q_a, q_l)` (``q_a`` the angular coordinates, ``q_l`` the others)."""
    n = q.shape[-1]
    angular = torch.ones(n, dtype=torch.bool) if angular is None else torch.as_tensor(angular, dtype=torch.bool)
    return torch.cat([qddot, torch.ones_like(q[..., :1]), qdot, torch.sin(q[..., angular]), torch.cos(q[..., angular]),
                      q[..., ~angular]], -1)


class ConstantInertia(torch.nn.Module):
    """A plant's identified constant mass matrix, for the gain rule only (:func:`~llearn_torchrl.modules.lyapunov_gains`
    reads ``mass_matrix``): what the model-free law and the peers that start from no model know of the plant.

    :meth:`identified` builds it from :func:`estimate_scales`' ``inertia_matrix`` with the eigenvalues floored at
    1e-3 of the inertia scale (a fit's noise can leave one near zero or negative).

    Examples:
        >>> import torch
        >>> scales = {"inertia_matrix": [[2.0, 0.1], [0.1, -0.01]], "inertia_scale": 1.0}
        >>> ConstantInertia.identified(scales).mass_matrix(torch.zeros(3, 2)).shape
        torch.Size([3, 2, 2])
    """

    def __init__(self, inertia: torch.Tensor) -> None:
        super().__init__()
        self.n_dof, self.inertia = inertia.shape[-1], inertia

    @classmethod
    def identified(cls, scales: dict) -> ConstantInertia:
        M = torch.tensor(scales["inertia_matrix"], dtype=torch.float64)
        eig, vec = torch.linalg.eigh(0.5 * (M + M.T))
        return cls(vec @ torch.diag(eig.clamp_min(1e-3 * scales["inertia_scale"])) @ vec.T)

    def mass_matrix(self, q):
        return self.inertia.to(q.dtype).expand(*q.shape[:-1], self.n_dof, self.n_dof)


@torch.no_grad()
def excitation_samples(task, reference: str, steps: int, sigma, *, systems: int, seed: int,
                       env_kwargs: dict | None = None) -> tuple[torch.Tensor, ...]:
    """``(q, qdot, qddot, u)`` of ``steps`` plant steps of :func:`excite` on ``systems`` copies of ``task`` tracking
    ``reference`` (env seed ``seed + 2``, forces seed ``seed + 3``): midpoint states, finite-difference
    accelerations and the force applied after saturation, as DeLaN trains on them; diverged transitions dropped."""
    from llearn_torchrl.models.ablations import ModelFree
    from llearn_torchrl.objectives.delan_loss import DeLaNLoss

    env = task.env(reference, batch_size=systems, **(env_kwargs or {}))
    env.set_seed(seed + 2)
    data = excite(env, steps, sigma, generator=torch.Generator().manual_seed(seed + 3)).reshape(-1)
    env.close()
    probe = DeLaNLoss(ModelFree(env.n_dof), control_dt=env.control_dt)
    probe.set_keys(action=("next", "u_applied"))
    return probe.samples(data[~data["next", "terminated"].reshape(-1)])


__all__ = ["INERTIA_FITS", "POTENTIAL_UNITS", "ConstantInertia", "constant_inertia_features", "estimate_scales",
           "excitation_samples", "excite", "potential_unit"]
