"""Pieces every baseline shares: the result it hands to the entry point and the RL view of a tracking env."""
from __future__ import annotations

from dataclasses import dataclass, field

from torchrl.envs import ActionScaling, EnvBase, TransformedEnv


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
