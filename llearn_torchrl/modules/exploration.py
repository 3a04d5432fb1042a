r"""Annealed exploration noise of Algorithm 1: :math:`u' = u + \mathcal N(0, I_k^2)`, :math:`I_k = I_0 (1 - k/K)`."""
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

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.envs.utils import ExplorationType, set_exploration_type
        >>> noise = AnnealedGaussianNoise(2.0, total_frames=40, frames_per_batch=10, action_low=-30, action_high=30)
        >>> with set_exploration_type(ExplorationType.RANDOM):
        ...     _ = noise(TensorDict(action=torch.zeros(10, 2), batch_size=[10]))
        >>> noise.iteration, round(float(noise.sigma.max()), 3)  # after one batch: k=2 of K=4, I_2 = I_0 (1 - 2/4)
        (2, 1.0)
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
        self.in_keys = [action_key]
        self.out_keys = [action_key]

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
        noisy = action + sigma * torch.randn_like(action)
        low, high = self.action_low.to(action.dtype), self.action_high.to(action.dtype)
        tensordict.set(self.action_key, torch.maximum(torch.minimum(noisy, high), low))
        return tensordict
