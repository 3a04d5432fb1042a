"""The Stable-Baselines3 SAC and TD3 the paper used, on the Gymnasium registrations of the same tracking envs.

SB3 trains on ``gymnasium.make("llearn_torchrl/Arm2DOF-v0" | "llearn_torchrl/Crazyflie-v0", trajectory=...)``
(observation = the env's ``observation`` vector, action = generalised force scaled to ``[-1, 1]``, reward = the env's
tracking reward); the trained policy is then wrapped as a tensordict policy, :class:`SB3Policy`, and scored by the
same :func:`~llearn_torchrl.evaluation.evaluate_tracking` on the same ``[-1, 1]`` view (:func:`rl_env`) as the
TorchRL agents. No tensorboard: SB3 logs CSV under the run directory when asked to.
"""
from __future__ import annotations

import csv
import os
import time
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

import llearn_torchrl.envs.gym  # noqa: F401  (registers the Gymnasium ids)
from llearn_torchrl.baselines.common import BaselineRun, rl_env
from llearn_torchrl.envs.registry import make_env

GYM_IDS = {"arm2dof": "llearn_torchrl/Arm2DOF-v0", "crazyflie": "llearn_torchrl/Crazyflie-v0"}


class SB3Policy(TensorDictModuleBase):
    """A Stable-Baselines3 model as a tensordict policy: reads ``observation``, writes ``action`` (in ``[-1, 1]``).

    Deterministic (``model.predict(..., deterministic=True)``) and batched; act on :func:`rl_env` views of the
    tracking envs, whose action scaling is the Gymnasium registrations' one.

    Examples:
        >>> import gymnasium as gym
        >>> from stable_baselines3 import TD3
        >>> from llearn_torchrl.envs import Arm2DOFEnv
        >>> model = TD3("MlpPolicy", gym.make("llearn_torchrl/Arm2DOF-v0", trajectory="quintic"),
        ...             policy_kwargs={"net_arch": [8]}, device="cpu")
        >>> env = rl_env(Arm2DOFEnv("quintic"))
        >>> env.rollout(3, SB3Policy(model))["action"].shape
        torch.Size([3, 2])
    """

    def __init__(self, model) -> None:
        super().__init__()
        self.model = model
        self.in_keys, self.out_keys = ["observation"], ["action"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get("observation")
        flat = obs.reshape(-1, obs.shape[-1]).detach().cpu().numpy().astype(np.float32)
        action, _ = self.model.predict(flat, deterministic=True)
        tensordict.set("action", torch.as_tensor(action, dtype=obs.dtype).reshape(*obs.shape[:-1], -1))
        return tensordict


def _algorithm(algo: str):
    from stable_baselines3 import SAC, TD3

    classes = {"sac": SAC, "td3": TD3}
    if algo not in classes:
        raise ValueError(f"train_sb3: expected algo 'sac' or 'td3', got {algo!r}.")
    return classes[algo]


def train_sb3(algo: str, *, env_name: str, trajectory: str, env_kwargs: dict | None = None, seed: int = 0,
              total_frames: int, net_arch: list[int] | None = None, action_noise_sigma: float | None = None,
              log_dir: str | Path | None = None, progress: bool = False, resume_state: dict | None = None,
              checkpoint_every: int = 0, on_checkpoint: Callable[[dict], None] | None = None,
              **sb3_kwargs) -> BaselineRun:
    """Train SB3's ``SAC`` or ``TD3`` (``MlpPolicy``) for ``total_frames`` steps; see ``configs/algo/sb3_*.yaml``.

    Args:
        algo: ``"sac"`` or ``"td3"``.
        env_name, trajectory, env_kwargs: the tracking env, as for :func:`~llearn_torchrl.envs.registry.make_env`.
        seed: SB3's seed (networks, replay sampling, exploration).
        total_frames: the sample budget (control steps).
        net_arch: hidden sizes of actor and critics; ``None`` keeps SB3's default (SAC 256-256, TD3 400-300).
        action_noise_sigma: std of Gaussian exploration noise on the ``[-1, 1]`` action (``NormalActionNoise``);
            ``None`` means none (SB3's default; TD3 then explores only by its random warm-up).
        log_dir: write SB3's CSV log and the model (``<algo>.zip``, loadable with ``SAC.load``) there.
        progress: SB3's progress bar (needs ``tqdm`` and ``rich``).
        resume_state: what ``on_checkpoint`` received in an interrupted run: the model and replay buffer saved in
            ``log_dir`` are loaded and training continues for the remaining steps.
        checkpoint_every: every this many steps (0 = never) save the model and the replay buffer in ``log_dir``
            (``sb3_state.zip``, ``sb3_replay.pkl``, each replaced atomically), then call ``on_checkpoint(state)``.
        **sb3_kwargs: forwarded to the SB3 constructor (``learning_rate``, ``learning_starts``, ``batch_size``, ...).
    """
    cls = _algorithm(algo)
    if env_name not in GYM_IDS:
        raise ValueError(f"train_sb3: no Gymnasium registration for env {env_name!r}: expected one of {sorted(GYM_IDS)}.")
    if (resume_state is not None or checkpoint_every) and log_dir is None:
        raise ValueError("train_sb3: checkpoints and resume need a log_dir to keep the model and the replay buffer in.")
    env_kwargs = env_kwargs or {}
    from stable_baselines3.common.noise import NormalActionNoise

    train_env = gym.make(GYM_IDS[env_name], trajectory=trajectory, **env_kwargs)
    n = train_env.action_space.shape[0]
    noise = None if action_noise_sigma is None else NormalActionNoise(np.zeros(n), action_noise_sigma * np.ones(n))
    elapsed = 0.0
    if resume_state is None:
        model = cls("MlpPolicy", train_env, action_noise=noise, seed=seed, device="cpu", verbose=0,
                    policy_kwargs=None if net_arch is None else {"net_arch": list(net_arch)}, **sb3_kwargs)
    else:
        model = cls.load(Path(log_dir) / _MODEL_FILE, env=train_env, device="cpu")
        model.load_replay_buffer(Path(log_dir) / _REPLAY_FILE)
        elapsed = float(resume_state["train_time_s"])
    if log_dir is not None:
        model.set_logger(_csv_logger(Path(log_dir) / "sb3", None if resume_state is None else int(model.num_timesteps)))
    start = time.perf_counter()
    callback = None
    if checkpoint_every:
        callback = _checkpoint_callback(Path(log_dir), int(checkpoint_every),
                                        lambda: elapsed + time.perf_counter() - start, on_checkpoint)
    remaining = int(total_frames) - int(model.num_timesteps)
    if remaining > 0:
        model.learn(total_timesteps=remaining, progress_bar=progress, callback=callback,
                    reset_num_timesteps=resume_state is None)
    train_time = elapsed + time.perf_counter() - start
    if log_dir is not None:
        model.save(Path(log_dir) / f"{algo}.zip")
    train_env.close()
    eval_env = rl_env(make_env(env_name, trajectory, batch_size=(), **env_kwargs))
    summary = {"samples": int(model.num_timesteps), "train_time_s": train_time}
    state = {"sb3_class": cls.__name__, "sb3_policy": model.policy.state_dict(),
             "sb3_kwargs": {**sb3_kwargs, "net_arch": net_arch, "action_noise_sigma": action_noise_sigma}}
    return BaselineRun(policy=SB3Policy(model), eval_env=eval_env, summary=summary, state=state)


_MODEL_FILE, _REPLAY_FILE = "sb3_state.zip", "sb3_replay.pkl"


def _csv_logger(folder: Path, resumed_at: int | None):
    """SB3's CSV logger on ``folder/progress.csv``, continuing the rows of the run resumed at ``resumed_at`` steps.

    SB3 reopens ``progress.csv`` with ``"w+"``, which would erase the log of the steps before the checkpoint; the rows
    logged after it are dropped instead, since those steps are collected again.
    """
    from stable_baselines3.common.logger import CSVOutputFormat, Logger

    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "progress.csv"
    lines = path.read_text().splitlines(keepends=True) if resumed_at is not None and path.is_file() else []
    keys = next(csv.reader(lines[:1]), [])
    if "time/total_timesteps" in keys:
        col = keys.index("time/total_timesteps")
        lines = lines[:1] + [line for line, row in zip(lines[1:], csv.reader(lines[1:]))
                             if len(row) > col and row[col] and float(row[col]) <= resumed_at]
    fmt = CSVOutputFormat(str(path))
    if keys:
        fmt.keys = keys
        fmt.file.writelines(lines)
        fmt.file.flush()
    return Logger(folder=str(folder), output_formats=[fmt])


def _checkpoint_callback(log_dir: Path, every: int, clock: Callable[[], float], on_checkpoint):
    from stable_baselines3.common.callbacks import BaseCallback

    class Checkpoint(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % every == 0:
                for name, save in ((_MODEL_FILE, self.model.save), (_REPLAY_FILE, self.model.save_replay_buffer)):
                    tmp = log_dir / f".{name}.tmp"  # has a suffix, so SB3 appends none of its own
                    save(tmp)
                    os.replace(tmp, log_dir / name)
                if on_checkpoint is not None:
                    on_checkpoint({"frames": int(self.num_timesteps), "train_time_s": clock()})
            return True

    return Checkpoint()
