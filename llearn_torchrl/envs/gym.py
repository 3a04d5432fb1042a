"""Gymnasium view of the tracking environments (for Stable-Baselines3 and other Gymnasium users).

Registered ids: ``llearn_torchrl/Arm2DOF-v0`` (``gymnasium.make("llearn_torchrl/Arm2DOF-v0", trajectory="quintic")``)
and ``llearn_torchrl/Crazyflie-v0`` (``trajectory="step" | "sine"``).
"""
from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from torchrl.envs.utils import step_mdp

from llearn_torchrl.envs.tracking import TrackingEnvBase


class TrackingGymEnv(gym.Env):
    """One tracking system as a ``gymnasium.Env``.

    Observation: the env's ``observation`` vector (q, qdot, tracking errors, normalised time). Action: the
    generalised force scaled to ``[-1, 1]`` per coordinate (``-1`` / ``1`` are the actuator limits). Reward: the env's
    tracking reward. ``info`` carries ``q`` and ``q_ref`` after the step.

    Examples:
        >>> import gymnasium as gym
        >>> env = gym.make("llearn_torchrl/Arm2DOF-v0", trajectory="quintic")
        >>> obs, info = env.reset(seed=0)
        >>> obs.shape, env.action_space.shape
        ((9,), (2,))
    """

    metadata = {"render_modes": []}

    def __init__(self, env: TrackingEnvBase) -> None:
        if env.batch_size.numel() != 1 or len(env.batch_size) > 1:
            raise ValueError(f"TrackingGymEnv wraps one system: expected batch_size () or (1,), got {tuple(env.batch_size)}.")
        self.env = env
        dim = env.observation_spec["observation"].shape[-1]
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(dim,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(env.n_dof,), dtype=np.float32)
        self._low, self._high = env.action_low.double(), env.action_high.double()
        self._td = None

    def reset(self, *, seed: int | None = None, options=None):
        super().reset(seed=seed)
        if seed is not None:
            self.env.set_seed(seed)
        self._td = self.env.reset()
        return self._obs(self._td), {}

    def step(self, action):
        a = torch.as_tensor(np.asarray(action, dtype=np.float64)).clamp(-1.0, 1.0).reshape(self.env.action_spec.shape)
        u = self._low + (a + 1.0) * 0.5 * (self._high - self._low)
        td = self.env.step(self._td.set("action", u.to(self.env.dtype)))
        nxt = td["next"]
        info = {"q": nxt["q"].reshape(-1).numpy(), "q_ref": nxt["q_ref"].reshape(-1).numpy()}
        out = (self._obs(nxt), float(nxt["reward"].reshape(-1)[0]), bool(nxt["terminated"].any()),
               bool(nxt["truncated"].any()), info)
        self._td = step_mdp(td)
        return out

    @staticmethod
    def _obs(td) -> np.ndarray:
        return td["observation"].reshape(-1).numpy().astype(np.float32)


def _make_arm(trajectory: str = "sine", **kwargs) -> TrackingGymEnv:
    from llearn_torchrl.envs.arm2dof import Arm2DOFEnv

    return TrackingGymEnv(Arm2DOFEnv(trajectory, **kwargs))


def _make_crazyflie(trajectory: str = "step", **kwargs) -> TrackingGymEnv:
    from llearn_torchrl.envs.crazyflie import CrazyflieEnv

    return TrackingGymEnv(CrazyflieEnv(trajectory, **kwargs))


def register_envs() -> None:
    """Register the package's environments with Gymnasium (idempotent)."""
    for env_id, entry_point in (("llearn_torchrl/Arm2DOF-v0", _make_arm), ("llearn_torchrl/Crazyflie-v0", _make_crazyflie)):
        if env_id not in gym.registry:
            gym.register(env_id, entry_point=entry_point)


register_envs()
