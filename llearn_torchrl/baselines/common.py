"""Pieces every baseline shares: the result it hands to the entry point and the RL views of a tracking env (the
paper's, :func:`rl_env`, and the levelled one, :class:`LevelledView`)."""
from __future__ import annotations

from dataclasses import dataclass, field

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import ActionScaling, EnvBase, Transform, TransformedEnv


@dataclass
class BaselineRun:
    """What a baseline's ``train_*`` function returns to ``train.py``.

    Attributes:
        policy: a tensordict policy; ``evaluate_tracking(eval_env, policy)`` is its score.
        eval_env: the batch-1 env view the policy acts on (wrapped for its state or its action scaling).
        summary: ``samples`` and ``train_time_s`` plus per-algorithm figures (tuned gains, time per phase, ...),
            merged into ``eval.json``.
        state: what ``checkpoint.pt`` stores besides the evaluation (weights, gains, settings).

    Examples:
        >>> from llearn_torchrl.envs import Arm2DOFEnv
        >>> run = BaselineRun(policy=None, eval_env=Arm2DOFEnv("quintic"), summary={"samples": 0, "train_time_s": 0.0})
        >>> run.state
        {}
    """

    policy: object
    eval_env: EnvBase
    summary: dict
    state: dict = field(default_factory=dict)


def rl_env(env: EnvBase) -> TransformedEnv:
    """The RL view of a tracking env: the action is the generalised force scaled to ``[-1, 1]`` per coordinate.

    ``-1`` and ``1`` are the actuator limits (TorchRL's ``ActionScaling``), as in the Gymnasium registrations, so
    the TorchRL and Stable-Baselines3 agents act in the same space and one set of noise/entropy settings fits every
    system. ``u_applied`` in the rollout stays in physical units.

    Examples:
        >>> from llearn_torchrl.envs import Arm2DOFEnv
        >>> env = rl_env(Arm2DOFEnv("quintic", batch_size=2))
        >>> env.action_spec.space.high
        tensor([[1., 1.],
                [1., 1.]])
        >>> td = env.step(env.reset().set("action", env.action_spec.one()))
        >>> td["next", "u_applied"][0]
        tensor([30., 30.])
    """
    return TransformedEnv(env, ActionScaling())


class LevelledView(Transform):
    r"""The levelled RL view of a tracking env: the controller's information, a reward that does not saturate, and an
    action range sized to the task (issue 9, after Kunapuli et al., "Leveling the Playing Field", RSS 2025).

    * ``observation`` (overwritten): :math:`(q/p,\ \dot q/v,\ q_d/p,\ \dot q_d/v,\ \ddot q_d/a,\ e/\sigma,\
      \dot e/(\sigma\omega),\ \ell_1..\ell_k)` with :math:`e = q_d - q`, :math:`p, v, a` the training reference's
      RMS position, velocity and acceleration, :math:`\omega = v/p`, :math:`\sigma` = ``reward_scale``, and the
      lookahead :math:`\ell_j = (q_d(t + jh) - q_d(t)) / (j h v)`, :math:`h` = ``lookahead_stride`` control steps:
      the reference and its derivatives, which eq. (19) uses, plus a short preview of it (equal access).
    * ``reward`` (overwritten): :math:`-\frac1n\sum_i |e_i|/\sigma` (``"abs"``) or
      :math:`-\frac1n\sum_i \log(1 + |e_i|/\sigma)` (``"log"``), plus ``velocity_weight`` times the same of
      :math:`\dot e/(\sigma\omega)`; linear (or logarithmic) in the error, so 0.05 rad is not "almost 0". A
      ``terminated`` step (a diverged or lost system) earns its reward divided by :math:`1 - \gamma`: the value of
      staying there, so that ending an episode never beats tracking badly.
    * ``action`` :math:`a \in [-1, 1]^n`: :math:`u = c + r \odot a` (``center``, ``half_range``), or with a ``law``
      (residual RL) :math:`u = u_{law}(q, \dot q, q_d, \dot q_d, \ddot q_d) + r \odot a`; the env clips ``u`` to its
      actuator limits.

    Args:
        scales: ``{"position", "velocity", "acceleration"}``, one value per coordinate each (:func:`reference_scales`).
        center, half_range: the action's affine map, one value per coordinate.
        lookahead: ``k``, the number of future reference points (0 = none).
        lookahead_stride: control steps between them.
        reward: ``"abs"`` or ``"log"``.
        reward_scale: :math:`\sigma`, the error unit (rad for an angle).
        velocity_weight: weight of the velocity-error term (0 = position only, the scored metric).
        gamma: the agent's discount (for the terminal reward).
        law: an object with ``control(q, qdot, q_ref, qdot_ref, qddot_ref) -> (u, s)`` (a
            :class:`~llearn_torchrl.modules.LyapunovController`), or ``None``.

    Examples:
        >>> import torch
        >>> from torchrl.envs import TransformedEnv
        >>> from llearn_torchrl.envs import Arm2DOFEnv
        >>> ones = [1.0, 1.0]
        >>> view = LevelledView({"position": ones, "velocity": ones, "acceleration": ones}, center=[0.0, 0.0],
        ...                     half_range=[5.0, 5.0], lookahead=3)
        >>> env = TransformedEnv(Arm2DOFEnv("sine"), view)
        >>> env.observation_spec["observation"].shape, env.action_spec.space.high
        (torch.Size([20]), tensor([1., 1.]))
        >>> td = env.rollout(3)
        >>> bool((td["next", "reward"] <= 0).all()), td["next", "u_applied"].abs().max() <= 5.0
        (True, tensor(True))
    """

    REWARDS = ("abs", "log")

    def __init__(self, scales: dict, *, center, half_range, lookahead: int = 5, lookahead_stride: int = 1,
                 reward: str = "log", reward_scale: float = 0.05, velocity_weight: float = 0.0, gamma: float = 0.99,
                 law=None) -> None:
        super().__init__(in_keys=["observation"], out_keys=["observation"], in_keys_inv=["action"],
                         out_keys_inv=["action"])
        if reward not in self.REWARDS:
            raise ValueError(f"reward: expected one of {self.REWARDS}, got {reward!r}.")
        if lookahead < 0 or lookahead_stride < 1:
            raise ValueError(f"lookahead: expected k >= 0 points every stride >= 1 steps, got {lookahead}, {lookahead_stride}.")
        if not reward_scale > 0 or not 0 <= gamma < 1:
            raise ValueError(f"expected reward_scale > 0 and 0 <= gamma < 1, got {reward_scale}, {gamma}.")
        vec = lambda x: torch.as_tensor(x, dtype=torch.float32).flatten()  # noqa: E731
        self.register_buffer("position", vec(scales["position"]))
        self.register_buffer("velocity", vec(scales["velocity"]))
        self.register_buffer("acceleration", vec(scales["acceleration"]))
        self.register_buffer("center", vec(center))
        self.register_buffer("half_range", vec(half_range))
        if not (self.half_range > 0).all():
            raise ValueError(f"half_range: expected positive values, got {self.half_range.tolist()}.")
        self.lookahead, self.lookahead_stride = int(lookahead), int(lookahead_stride)
        self.reward, self.reward_scale = reward, float(reward_scale)
        self.velocity_weight, self.gamma, self.law = float(velocity_weight), float(gamma), law

    @property
    def dim(self) -> int:
        """The observation's size: ``(7 + k) n``."""
        return (7 + self.lookahead) * self.position.numel()

    def _base(self):
        env = self.container
        return getattr(env, "base_env", env)

    def _observation(self, td: TensorDictBase) -> torch.Tensor:
        q, qdot, q_ref, qdot_ref, qddot_ref = (td.get(k) for k in ("q", "qdot", "q_ref", "qdot_ref", "qddot_ref"))
        sigma, omega = self.reward_scale, self.velocity / self.position
        parts = [q / self.position, qdot / self.velocity, q_ref / self.position, qdot_ref / self.velocity,
                 qddot_ref / self.acceleration, (q_ref - q) / sigma, (qdot_ref - qdot) / (sigma * omega)]
        if self.lookahead:
            base, time = self._base(), td.get("time")
            for j in range(1, self.lookahead + 1):  # k (a handful) batched reference calls, no per-sample loop
                horizon = j * self.lookahead_stride * base.control_dt
                ahead = base.trajectory((time + horizon).to(torch.float64))[0].to(q.dtype)
                parts.append((ahead - q_ref) / (horizon * self.velocity))
        return torch.cat(parts, -1)

    def _error_cost(self, error: torch.Tensor, unit: torch.Tensor | float) -> torch.Tensor:
        x = error.abs() / unit
        return (x if self.reward == "abs" else torch.log1p(x)).mean(-1, keepdim=True)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        td = next_tensordict
        td.set("observation", self._observation(td))
        if "reward" in td.keys():
            e, edot = td.get("q_ref") - td.get("q"), td.get("qdot_ref") - td.get("qdot")
            reward = -self._error_cost(e, self.reward_scale)
            if self.velocity_weight:
                reward = reward - self.velocity_weight * self._error_cost(edot, self.reward_scale * self.velocity / self.position)
            terminated = td.get("terminated")
            td.set("reward", torch.where(terminated, reward / (1.0 - self.gamma), reward).to(td.get("reward").dtype))
        return td

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        a = tensordict.get("action", None)
        if a is None:  # a reset's input
            return tensordict
        offset = self.center
        if self.law is not None:
            offset = self.law.control(*(tensordict.get(k) for k in ("q", "qdot", "q_ref", "qdot_ref", "qddot_ref")))[0]
        return tensordict.set("action", (offset + self.half_range * a).to(a.dtype))

    def transform_observation_spec(self, observation_spec):
        spec = observation_spec["observation"]
        observation_spec["observation"] = Unbounded(shape=(*spec.shape[:-1], self.dim), dtype=spec.dtype,
                                                    device=spec.device)
        return observation_spec

    def transform_action_spec(self, action_spec):
        leaf = action_spec["action"] if isinstance(action_spec, Composite) else action_spec
        scaled = Bounded(low=-torch.ones(leaf.shape, dtype=leaf.dtype), high=torch.ones(leaf.shape, dtype=leaf.dtype),
                         shape=leaf.shape, dtype=leaf.dtype, device=leaf.device)
        if isinstance(action_spec, Composite):
            action_spec = action_spec.clone()
            action_spec["action"] = scaled
            return action_spec
        return scaled
