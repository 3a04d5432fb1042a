r"""Annealed exploration noise of Algorithm 1: :math:`u' = u + \mathcal N(0, I_k^2)`, :math:`I_k = I_0 (1 - k/K)`.

Beyond the paper, the noise can be drawn in acceleration space and mapped through the learned inertia,
:math:`u' = u + \hat D(q)\,\mathcal N(0, I_k^2)` (``inertia=``), with :math:`I_0` re-derived from the model by
:func:`inertia_noise_scale`: force noise of one size on every joint of a serial chain accelerates its light distal
links hundreds of times faster than its base (a 5-link arm's inertia eigenvalues span 1,350x), and DeLaN cannot fit
the heavy modes from such data.
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, exploration_type


class AnnealedGaussianNoise(TensorDictModuleBase):
    r"""Gaussian noise on the action whose standard deviation falls linearly per collection iteration.

    Algorithm 1, lines 3-5: at iteration :math:`k = 1..K` the noise is :math:`\mathcal N(0, I_k)` with
    :math:`I_k = I_0 (1 - k / K)`. Unlike ``AdditiveGaussianModule`` the schedule needs no ``.step()`` call: the
    module counts the frames it perturbs, and iteration ``k`` is ``1 + frames // frames_per_batch`` (the collector's
    batch), so it cannot be forgotten. Noise is applied only under ``ExplorationType.RANDOM`` (collection); under
    ``DETERMINISTIC`` (evaluation) the action passes through. The noisy action is clipped to the actuator limits, so
    the recorded action is the one applied.

    Args:
        sigma_init: :math:`I_0`, per coordinate or a scalar, in units of the action.
        total_frames: the sample budget; ``K = total_frames // frames_per_batch``.
        frames_per_batch: frames per collection iteration.
        action_low, action_high: actuator limits.
        action_key: the entry to perturb.
        inertia: a model with ``mass_matrix(q)`` (the learned DeLaN): the noise is then
            :math:`\hat D(q)\,\mathcal N(0, I_k^2)`, ``sigma_init`` an acceleration (``q`` is read from the input).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.envs.utils import ExplorationType, set_exploration_type
        >>> noise = AnnealedGaussianNoise(2.0, total_frames=40, frames_per_batch=10, action_low=-30, action_high=30)
        >>> with set_exploration_type(ExplorationType.RANDOM):
        ...     _ = noise(TensorDict(action=torch.zeros(10, 2), batch_size=[10]))
        >>> noise.iteration, round(float(noise.sigma.max()), 3)  # after one batch: k=2 of K=4, I_2 = I_0 (1 - 2/4)
        (2, 1.0)

        Inertia-shaped, with ``I_0`` from the model (here a plant's true model stands in for the learned DeLaN):

        >>> from llearn_torchrl.envs import TwoLinkArm
        >>> arm, q = TwoLinkArm(), torch.zeros(1, 2)
        >>> shaped = AnnealedGaussianNoise(inertia_noise_scale(arm, q, [30.0, 30.0], 0.15), total_frames=40,
        ...                                frames_per_batch=10, action_low=-30, action_high=30, inertia=arm)
        >>> _ = torch.manual_seed(0)
        >>> with set_exploration_type(ExplorationType.RANDOM):
        ...     u = shaped(TensorDict(action=torch.zeros(10_000, 2), q=torch.zeros(10_000, 2), batch_size=[10_000]))
        >>> [round(float(s), 1) for s in u["action"].std(0)]  # 0.75 I_0 |D_j(0)|: 4.5 N m on the heavy joint at k=1
        [3.4, 1.1]
    """

    def __init__(
        self,
        sigma_init: float | Sequence[float],
        *,
        total_frames: int,
        frames_per_batch: int,
        action_low: float | Sequence[float],
        action_high: float | Sequence[float],
        action_key: str = "action",
        inertia: torch.nn.Module | None = None,
    ) -> None:
        super().__init__()
        if frames_per_batch <= 0:
            raise ValueError(f"AnnealedGaussianNoise: frames_per_batch must be positive, got {frames_per_batch}.")
        if total_frames < frames_per_batch:
            raise ValueError(
                f"the sample budget (total_frames={total_frames}) is smaller than one collection batch "
                f"(frames_per_batch={frames_per_batch}); raise the budget or lower frames_per_batch."
            )
        sigma = torch.as_tensor(sigma_init, dtype=torch.float32)
        if (sigma < 0).any() or not torch.isfinite(sigma).all():
            raise ValueError(f"AnnealedGaussianNoise: sigma_init must be finite and >= 0, got {sigma.tolist()}.")
        self.register_buffer("sigma_init", sigma)
        self.register_buffer("frames", torch.zeros((), dtype=torch.long))
        self.register_buffer("action_low", torch.as_tensor(action_low, dtype=torch.float32))
        self.register_buffer("action_high", torch.as_tensor(action_high, dtype=torch.float32))
        self.num_iterations = total_frames // frames_per_batch
        self.frames_per_batch = int(frames_per_batch)
        self.action_key = action_key
        # held by reference, not as a submodule: it is the controller's model, so the noise's state (the schedule)
        # must not save, load or move a second copy of its weights
        self._inertia = (inertia,)
        self.in_keys = [action_key] + (["q"] if inertia is not None else [])
        self.out_keys = [action_key]

    @property
    def inertia(self) -> torch.nn.Module | None:
        """The model that shapes the noise (``sigma_init`` is then an acceleration), or None (a force)."""
        return self._inertia[0]

    @property
    def iteration(self) -> int:
        """The current iteration ``k`` (1-based) of Algorithm 1."""
        return 1 + int(self.frames) // self.frames_per_batch

    @property
    def sigma(self) -> torch.Tensor:
        """:math:`I_k = I_0 (1 - k/K)`, never below zero."""
        return self.sigma_init * max(0.0, 1.0 - self.iteration / self.num_iterations)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if exploration_type() not in (ExplorationType.RANDOM, None):
            return tensordict
        action = tensordict.get(self.action_key)
        sigma = self.sigma.to(action.dtype)
        self.frames += action[..., 0].numel()
        noise = sigma * torch.randn_like(action)
        inertia = self._inertia[0]
        if inertia is not None:
            with torch.no_grad():
                D = inertia.mass_matrix(tensordict.get("q").to(action.dtype))
            noise = (D @ noise.unsqueeze(-1)).squeeze(-1)
        noisy = action + noise
        low, high = self.action_low.to(action.dtype), self.action_high.to(action.dtype)
        tensordict.set(self.action_key, torch.maximum(torch.minimum(noisy, high), low))
        return tensordict


@torch.no_grad()
def inertia_noise_scale(model, q: torch.Tensor, action_high, fraction: float, *, quantile: float = 0.9) -> float:
    r"""The acceleration noise :math:`I_0` for :class:`AnnealedGaussianNoise` with ``inertia=model``.

    Force noise :math:`\hat D(q)\,\epsilon`, :math:`\epsilon \sim \mathcal N(0, I_0^2)`, has standard deviation
    :math:`I_0 \lVert \hat D_j(q) \rVert` on coordinate ``j`` (the row's norm). :math:`I_0` is the largest value for
    which that stays within ``fraction`` of every actuator limit on the ``quantile`` of the states ``q`` (the
    workspace): the most loaded coordinate gets the noise it gets with force noise of ``fraction`` of its limit, and
    the light ones proportionally less.

    Examples:
        >>> import torch
        >>> from llearn_torchrl.envs import TwoLinkArm
        >>> round(inertia_noise_scale(TwoLinkArm(), torch.zeros(1, 2), [30.0, 30.0], 0.15), 3)  # 4.5 N m / |D_1(0)|
        1.611
    """
    if not fraction > 0:
        raise ValueError(f"inertia_noise_scale: expected fraction > 0, got {fraction}.")
    if q.dim() != 2 or q.shape[0] == 0 or q.shape[-1] != model.n_dof:
        raise ValueError(f"inertia_noise_scale: expected states q of shape [N, {model.n_dof}], got {tuple(q.shape)}.")
    rows = model.mass_matrix(q).to(torch.float64).norm(dim=-1)  # [N, n]
    load = rows.amax(0) if quantile >= 1 else torch.quantile(rows, quantile, dim=0)
    limit = torch.as_tensor(action_high, dtype=torch.float64).expand_as(load)
    return float(fraction * (limit / load.clamp_min(1e-12)).min())
