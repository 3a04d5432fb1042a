"""SAC and TD3 baselines with TorchRL's ``SACLoss`` / ``TD3Loss``, after TorchRL's sota-implementations (sac/, td3/).

Both agents share everything but the actor and the update rule: the RL view of the env (:func:`rl_env`:
``observation`` in, generalised force scaled to ``[-1, 1]`` out, the env's tracking reward), MLP critics on
``(action, observation)``, the same single-process ``Collector`` and uniform ``TensorDictReplayBuffer`` as L-Learning,
the same logger, and one short off-policy loop, :func:`train_off_policy` (CleanRL-like: collect, store, ``utd_ratio``
updates per collected frame once ``init_random_frames`` uniformly random frames are in the buffer).

* SAC: a ``TanhNormal`` actor (``NormalParamExtractor`` on an MLP), two Q nets, learned temperature, one combined
  step of actor, critic and temperature losses per update, soft target update (Haarnoja et al. 2018).
* TD3: a deterministic tanh-bounded actor, Gaussian exploration noise during collection, target policy smoothing,
  the actor and the targets updated every ``policy_delay`` critic updates (Fujimoto et al. 2018).
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import InteractionType, NormalParamExtractor, TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import TensorDictReplayBuffer
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType
from torchrl.modules import MLP, AdditiveGaussianModule, ProbabilisticActor, TanhModule, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss, SoftUpdate, TD3Loss
from tqdm.auto import tqdm

from llearn_torchrl.baselines.common import BaselineRun, rl_env
from llearn_torchrl.envs.registry import make_env
from llearn_torchrl.evaluation import evaluate_tracking
from llearn_torchrl.trainers.factories import load_replay_buffer_state, make_replay_buffer, replay_buffer_state
from llearn_torchrl.trainers.llearn import Timer

_ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU}


def _activation(name: str) -> type[nn.Module]:
    if name not in _ACTIVATIONS:
        raise ValueError(f"activation: expected one of {sorted(_ACTIVATIONS)}, got {name!r}.")
    return _ACTIVATIONS[name]


def _dims(env: EnvBase) -> tuple[int, int]:
    return env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1]


def make_qvalue(env: EnvBase, *, hidden_sizes: Sequence[int] = (256, 256), activation: str = "relu") -> ValueOperator:
    """An MLP critic ``Q(observation, action)`` reading ``action`` and ``observation``, writing ``state_action_value``."""
    obs, act = _dims(env)
    net = MLP(in_features=obs + act, out_features=1, num_cells=list(hidden_sizes), activation_class=_activation(activation))
    return ValueOperator(net, in_keys=["action", "observation"])


def make_sac_actor(env: EnvBase, *, hidden_sizes: Sequence[int] = (256, 256), activation: str = "relu",
                   default_policy_scale: float = 1.0, scale_lb: float = 0.1) -> ProbabilisticActor:
    """A ``TanhNormal`` actor on ``observation`` bounded by ``env``'s (scaled) action spec; the mode when deterministic."""
    obs, act = _dims(env)
    spec = env.action_spec_unbatched
    net = nn.Sequential(
        MLP(in_features=obs, out_features=2 * act, num_cells=list(hidden_sizes), activation_class=_activation(activation)),
        NormalParamExtractor(scale_mapping=f"biased_softplus_{default_policy_scale}", scale_lb=scale_lb),
    )
    return ProbabilisticActor(
        TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"]), in_keys=["loc", "scale"], spec=spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": spec.space.low, "high": spec.space.high, "tanh_loc": False},
        default_interaction_type=InteractionType.RANDOM, return_log_prob=False,
    )


def make_td3_actor(env: EnvBase, *, hidden_sizes: Sequence[int] = (256, 256), activation: str = "relu") -> TensorDictSequential:
    """A deterministic MLP actor on ``observation``, squashed into ``env``'s (scaled) action bounds by a tanh."""
    obs, act = _dims(env)
    net = MLP(in_features=obs, out_features=act, num_cells=list(hidden_sizes), activation_class=_activation(activation))
    return TensorDictSequential(
        TensorDictModule(net, in_keys=["observation"], out_keys=["param"]),
        TanhModule(in_keys=["param"], out_keys=["action"], spec=env.action_spec_unbatched),
    )


@dataclass
class OffPolicyAgent:
    """An actor-critic agent: the deployed ``actor``, the ``collector_policy`` (actor plus exploration), the loss and
    its ``update(batch, step) -> dict`` rule (one gradient step; ``step`` counts updates from 1).

    Examples:
        >>> from llearn_torchrl.envs import Arm2DOFEnv
        >>> agent = make_td3(rl_env(Arm2DOFEnv("quintic")), hidden_sizes=[8])
        >>> isinstance(agent, OffPolicyAgent), agent.exploration is not None
        (True, True)
    """

    actor: nn.Module
    collector_policy: nn.Module
    loss_module: nn.Module
    update: Callable[[TensorDictBase, int], dict]
    exploration: nn.Module | None = None
    optimizers: tuple[torch.optim.Optimizer, ...] = ()


def _adam(params, lr: float) -> torch.optim.Adam:
    return torch.optim.Adam(list(params), lr=lr)


def make_sac(env: EnvBase, *, hidden_sizes: Sequence[int] = (256, 256), activation: str = "relu", lr: float = 3e-4,
             gamma: float = 0.99, tau: float = 0.005, alpha_init: float = 1.0, loss_function: str = "l2",
             default_policy_scale: float = 1.0, scale_lb: float = 0.1, grad_clip: float | None = None) -> OffPolicyAgent:
    """SAC (TorchRL's sota ``sac/`` defaults) on ``env``, the :func:`rl_env` view of a tracking env.

    Examples:
        >>> from llearn_torchrl.envs import Arm2DOFEnv
        >>> env = rl_env(Arm2DOFEnv("quintic"))
        >>> agent = make_sac(env, hidden_sizes=[8])
        >>> batch = env.rollout(4).select(*agent.loss_module.in_keys)  # random actions
        >>> sorted(agent.update(batch, 1))
        ['alpha', 'entropy', 'loss_actor', 'loss_alpha', 'loss_qvalue']
    """
    actor = make_sac_actor(env, hidden_sizes=hidden_sizes, activation=activation,
                           default_policy_scale=default_policy_scale, scale_lb=scale_lb)
    qvalue = make_qvalue(env, hidden_sizes=hidden_sizes, activation=activation)
    loss = SACLoss(actor, qvalue, num_qvalue_nets=2, loss_function=loss_function, alpha_init=alpha_init,
                   delay_actor=False, delay_qvalue=True, action_spec=env.action_spec_unbatched)
    loss.make_value_estimator(gamma=gamma)
    target = SoftUpdate(loss, tau=tau)
    optimizers = (_adam(loss.actor_network_params.flatten_keys().values(), lr),
                  _adam(loss.qvalue_network_params.flatten_keys().values(), lr), _adam([loss.log_alpha], lr))

    def update(batch: TensorDictBase, step: int) -> dict:
        out = loss(batch)
        total = out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]
        _step(optimizers, total, loss, grad_clip)
        target.step()
        return {k: float(out[k].detach()) for k in ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy")}

    return OffPolicyAgent(actor=actor, collector_policy=actor, loss_module=loss, update=update, optimizers=optimizers)


def make_td3(env: EnvBase, *, hidden_sizes: Sequence[int] = (256, 256), activation: str = "relu", lr: float = 3e-4,
             gamma: float = 0.99, tau: float = 0.005, policy_noise: float = 0.2, noise_clip: float = 0.5,
             policy_delay: int = 2, exploration_noise: float = 0.1, loss_function: str = "l2",
             grad_clip: float | None = None) -> OffPolicyAgent:
    """TD3 (TorchRL's sota ``td3/`` defaults) on ``env``, the :func:`rl_env` view of a tracking env.

    Noise levels are fractions of the half range of the action (the action is scaled to ``[-1, 1]``).

    Examples:
        >>> from llearn_torchrl.envs import Arm2DOFEnv
        >>> env = rl_env(Arm2DOFEnv("quintic"))
        >>> agent = make_td3(env, hidden_sizes=[8])
        >>> batch = env.rollout(4).select(*agent.loss_module.in_keys)  # random actions
        >>> sorted(agent.update(batch, 1)), sorted(agent.update(batch, 2))
        (['loss_qvalue'], ['loss_actor', 'loss_qvalue'])
    """
    if policy_delay < 1:
        raise ValueError(f"policy_delay: expected >= 1 critic updates per actor update, got {policy_delay}.")
    actor = make_td3_actor(env, hidden_sizes=hidden_sizes, activation=activation)
    qvalue = make_qvalue(env, hidden_sizes=hidden_sizes, activation=activation)
    loss = TD3Loss(actor, qvalue, action_spec=env.action_spec_unbatched, num_qvalue_nets=2, policy_noise=policy_noise,
                   noise_clip=noise_clip, loss_function=loss_function, delay_actor=True, delay_qvalue=True)
    loss.make_value_estimator(gamma=gamma)
    target = SoftUpdate(loss, tau=tau)
    actor_opt = _adam(loss.actor_network_params.flatten_keys().values(), lr)
    critic_opt = _adam(loss.qvalue_network_params.flatten_keys().values(), lr)
    # constant noise (sigma_init == sigma_end): nothing to anneal, so no .step() to forget
    noise = AdditiveGaussianModule(env.action_spec_unbatched, sigma_init=1.0, sigma_end=1.0, mean=0.0,
                                   std=exploration_noise)

    def update(batch: TensorDictBase, step: int) -> dict:
        q_loss, _ = loss.value_loss(batch)
        _step((critic_opt,), q_loss, loss, grad_clip)
        log = {"loss_qvalue": float(q_loss.detach())}
        if step % policy_delay == 0:
            actor_loss, _ = loss.actor_loss(batch)
            _step((actor_opt,), actor_loss, loss, grad_clip)
            target.step()
            log["loss_actor"] = float(actor_loss.detach())
        return log

    return OffPolicyAgent(actor=actor, collector_policy=TensorDictSequential(actor, noise), loss_module=loss,
                          update=update, exploration=noise, optimizers=(actor_opt, critic_opt))


def _step(optimizers, loss_value: torch.Tensor, module: nn.Module, grad_clip: float | None) -> None:
    if not torch.isfinite(loss_value):
        raise FloatingPointError(f"RL loss became {float(loss_value)}; lower the learning rate or set grad_clip.")
    for opt in optimizers:
        opt.zero_grad(set_to_none=True)
    loss_value.backward()
    if grad_clip is not None:
        torch.nn.utils.clip_grad_norm_([p for opt in optimizers for g in opt.param_groups for p in g["params"]], grad_clip)
    for opt in optimizers:
        opt.step()


def train_off_policy(agent: OffPolicyAgent, collector: Collector, replay_buffer: TensorDictReplayBuffer, *,
                     init_random_frames: int, utd_ratio: float = 1.0, eval_env: EnvBase | None = None,
                     eval_interval: int = 0, logger=None, progress: bool = True, state: dict | None = None,
                     on_batch: Callable[[int, Callable[[], dict]], None] | None = None) -> dict:
    """The shared off-policy loop: collect a batch, store it, then ``utd_ratio`` updates per collected frame.

    Updates start once ``init_random_frames`` frames (collected with uniform random actions by the collector) are
    stored. Every ``eval_interval`` frames (0 = never) the deterministic tracking test runs on ``eval_env`` and is
    logged under ``eval/``; it is not counted in ``train_time_s``. Returns ``samples``, ``updates`` and the times.

    ``state`` (from a previous run's ``on_batch``) restores the networks, optimisers, replay buffer, counters, times
    and RNG; the ``collector`` then covers only the frames still to collect. ``on_batch(frames, get_state)`` is
    called after every batch with the frames collected so far (a resumed run's included), ``get_state()`` returning
    that resumable state.
    """
    if utd_ratio <= 0:
        raise ValueError(f"utd_ratio: expected > 0 updates per collected frame, got {utd_ratio}.")
    timer, frames, updates = Timer(), 0, 0
    if state is not None:
        agent.loss_module.load_state_dict(state["loss_module"])
        for opt, saved in zip(agent.optimizers, state["optimizers"], strict=True):
            opt.load_state_dict(saved)
        load_replay_buffer_state(replay_buffer, state["replay_buffer"])
        frames, updates, timer.totals = state["frames"], state["updates"], dict(state["timer"])
        torch.set_rng_state(state["torch_rng"])
    next_eval = (frames // eval_interval + 1) * eval_interval if eval_interval > 0 else 0
    keys = list(dict.fromkeys(agent.loss_module.in_keys))

    def get_state() -> dict:
        return {"loss_module": agent.loss_module.state_dict(), "optimizers": [o.state_dict() for o in agent.optimizers],
                "replay_buffer": replay_buffer_state(replay_buffer), "frames": frames, "updates": updates,
                "timer": dict(timer.totals), "torch_rng": torch.get_rng_state()}

    bar = tqdm(total=frames + collector.total_frames, initial=frames, disable=not progress, desc="RL", unit="frames")
    iterator = iter(collector)
    while True:
        with timer("collect"):
            data = next(iterator, None)
        if data is None:
            break
        frames += data.numel()
        replay_buffer.extend(data.reshape(-1).select(*keys))
        record = {"train/reward": float(data["next", "reward"].mean())}
        if frames >= init_random_frames:
            with timer("train"):
                logs = []
                for _ in range(max(1, round(data.numel() * utd_ratio))):
                    updates += 1
                    logs.append(agent.update(replay_buffer.sample(), updates))
            names = dict.fromkeys(k for d in logs for k in d)  # TD3's actor loss is absent from critic-only steps
            record.update({f"train/{k}": sum(d[k] for d in logs if k in d) / sum(k in d for d in logs) for k in names})
        if eval_env is not None and eval_interval > 0 and frames >= next_eval:
            with timer("eval"):
                metrics, _ = evaluate_tracking(eval_env, agent.actor)
            record.update({f"eval/{k}": v for k, v in metrics.items() if math.isfinite(v)})
            next_eval += eval_interval
        if logger is not None:
            for name, value in {**record, **{f"time/{k}": v for k, v in timer.totals.items()}}.items():
                logger.log_scalar(name, value, step=frames)
        if on_batch is not None:
            on_batch(frames, get_state)
        bar.update(data.numel())
        bar.set_postfix(reward=f"{record['train/reward']:.3f}", **({"rmse": f"{record['eval/rmse']:.4g}"}
                                                                   if "eval/rmse" in record else {}))
    bar.close()
    collector.shutdown()
    return _summary(frames, updates, timer.totals)


def _summary(frames: int, updates: int, totals: dict) -> dict:
    collect, train = totals.get("collect", 0.0), totals.get("train", 0.0)
    return {"samples": frames, "updates": updates, "train_time_s": collect + train, "time_collect_s": collect,
            "time_update_s": train, "time_eval_s": totals.get("eval", 0.0)}


_AGENTS = {"sac": make_sac, "td3": make_td3}


def train_rl(algo: str, *, env_name: str, trajectory: str, env_kwargs: dict | None = None, seed: int = 0, num_envs: int = 1,
             total_frames: int, frames_per_batch: int, init_random_frames: int, utd_ratio: float = 1.0,
             batch_size: int = 256, buffer_size: int = 1_000_000, eval_interval: int = 0, logger=None,
             progress: bool = True, resume_state: dict | None = None,
             on_batch: Callable[[int, Callable[[], dict]], None] | None = None, **agent_kwargs) -> BaselineRun:
    """Build and train a TorchRL ``sac`` or ``td3`` agent on ``env_name``/``trajectory``; see ``configs/algo/``.

    ``agent_kwargs`` go to :func:`make_sac` / :func:`make_td3`. The sample budget ``total_frames`` counts control steps
    over all ``num_envs`` systems, the random warm-up included. ``seed`` seeds torch (networks, warm-up actions,
    exploration, replay sampling) and the envs. ``resume_state`` (what ``on_batch``'s ``get_state()`` returned in an
    interrupted run) continues that run: only the remaining frames are collected, the random warm-up only if it was
    not finished, and episodes restart from the trajectory's start.
    """
    if algo not in _AGENTS:
        raise ValueError(f"train_rl: expected algo 'sac' or 'td3', got {algo!r}.")
    if frames_per_batch % num_envs:
        raise ValueError(f"frames_per_batch ({frames_per_batch}) must be a multiple of num_envs ({num_envs}).")
    if total_frames < frames_per_batch:
        raise ValueError(f"total_frames ({total_frames}) is smaller than one collection batch ({frames_per_batch}).")
    env_kwargs = env_kwargs or {}
    torch.manual_seed(seed)
    train_env = rl_env(make_env(env_name, trajectory, batch_size=num_envs, **env_kwargs))
    eval_env = rl_env(make_env(env_name, trajectory, batch_size=(), **env_kwargs))
    done = 0 if resume_state is None else int(resume_state["frames"])
    train_env.set_seed(seed + done)  # a resumed run starts new episodes with new noise, not a replay of the first
    eval_env.set_seed(seed)
    agent = _AGENTS[algo](train_env, **agent_kwargs)
    replay_buffer = make_replay_buffer(buffer_size, batch_size)
    if done < total_frames:
        collector = Collector(train_env, agent.collector_policy, frames_per_batch=frames_per_batch,
                              total_frames=total_frames - done, init_random_frames=max(init_random_frames - done, 0),
                              exploration_type=ExplorationType.RANDOM, trust_policy=True,
                              auto_register_policy_transforms=False)
        summary = train_off_policy(agent, collector, replay_buffer, init_random_frames=init_random_frames,
                                   utd_ratio=utd_ratio, eval_env=eval_env, eval_interval=eval_interval, logger=logger,
                                   progress=progress, state=resume_state, on_batch=on_batch)
    else:  # interrupted after the last batch: nothing left to collect
        agent.loss_module.load_state_dict(resume_state["loss_module"])
        summary = _summary(done, resume_state["updates"], resume_state["timer"])
    train_env.close()
    return BaselineRun(policy=agent.actor, eval_env=eval_env, summary=summary,
                       state={"loss_module": agent.loss_module.state_dict(), "agent_kwargs": agent_kwargs})
