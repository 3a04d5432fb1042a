"""Rebuilding a trained baseline from the ``checkpoint.pt`` its run wrote, to evaluate or deploy it again."""
from __future__ import annotations

import os
from pathlib import Path

import torch
from torchrl.envs import EnvBase

from llearn_torchrl.baselines.common import rl_env
from llearn_torchrl.baselines.pid import make_pid
from llearn_torchrl.envs.registry import make_env


def load_baseline(path: str | os.PathLike) -> tuple[torch.nn.Module, EnvBase, dict]:
    """``(policy, eval_env, checkpoint)`` of a baseline run (``algo=pid|sac|td3|sb3_sac|sb3_td3``).

    ``eval_env`` is the batch-1 view of the env the policy acts on (the ``[-1, 1]`` action scaling of the RL agents,
    the PID's integral state), so ``evaluate_tracking(eval_env, policy)`` reproduces the run's ``eval.json``.
    L-Learning and oracle checkpoints load with :func:`llearn_torchrl.load_controller` instead.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"No checkpoint at {str(path)!r}: expected the checkpoint.pt written by a baseline run.")
    state = torch.load(path, map_location="cpu", weights_only=False)
    if not isinstance(state, dict) or state.get("kind") != "baseline":
        raise ValueError(f"{str(path)!r} is not a baseline checkpoint (L-Learning ones load with load_controller).")
    algo, saved = state["algo"], state["baseline"]
    env_kwargs = state["config"]["env"].get("kwargs") or {}
    env = make_env(state["env"], state["trajectory"], batch_size=(), **env_kwargs)
    if algo == "pid":
        pid = make_pid(env, **saved["gains"])
        return pid, pid.wrap_env(env), state
    view = rl_env(env)
    if algo in ("sac", "td3"):
        from llearn_torchrl.baselines.rl import make_sac, make_td3

        agent = (make_sac if algo == "sac" else make_td3)(view, **saved["agent_kwargs"])
        agent.loss_module.load_state_dict(saved["loss_module"])
        return agent.actor, view, state
    if algo in ("sb3_sac", "sb3_td3"):
        import gymnasium as gym
        from stable_baselines3 import SAC, TD3

        from llearn_torchrl.baselines.sb3 import GYM_IDS, SB3Policy

        cls = {"SAC": SAC, "TD3": TD3}[saved["sb3_class"]]
        net_arch = saved["sb3_kwargs"].get("net_arch")
        model = cls("MlpPolicy", gym.make(GYM_IDS[state["env"]], trajectory=state["trajectory"], **env_kwargs),
                    buffer_size=1, device="cpu", policy_kwargs=None if net_arch is None else {"net_arch": list(net_arch)})
        model.policy.load_state_dict(saved["sb3_policy"])
        return SB3Policy(model), view, state
    raise ValueError(f"{str(path)!r}: unknown baseline algo {algo!r}.")
