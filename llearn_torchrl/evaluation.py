r"""Deterministic tracking rollouts and the paper's metrics (Section IV).

The tracking error :math:`e_k = \lVert q(t_k) - q_d(t_k) \rVert_2` is sampled after each control step,
:math:`t_k = k\,\Delta t_c`, :math:`k = 1..N`; then :math:`\mathrm{RMSE} = \sqrt{\tfrac1N \sum_k e_k^2}` and
:math:`\mathrm{ITAE} = \sum_k t_k e_k \Delta t_c` (the paper's integrals, sampled at the control rate).

:func:`evaluate_suite` scores several references at once: one batched environment, system ``i`` tracking reference
``i`` (a :class:`~llearn_torchrl.envs.TrajectoryStack`), each scored over its own duration. Its transitions are
plant steps like any other: :class:`~llearn_torchrl.trainers.LLearningTrainer` counts the validation suite's and
stores them in the replay buffer.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from llearn_torchrl.envs.tracking import TrackingEnvBase


def tracking_metrics(rollout: TensorDictBase, horizon: int | None = None) -> dict[str, float]:
    """RMSE and ITAE of a rollout with ``("next", "q")``, ``("next", "q_ref")`` and ``("next", "time")``.

    A rollout that ended before ``horizon`` steps (a diverged simulation) scores ``inf`` on both.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"next": {"q": torch.full((48, 2), 0.03), "q_ref": torch.zeros(48, 2),
        ...                           "time": torch.arange(1, 49.0).unsqueeze(-1) / 48}}, batch_size=[48])
        >>> {k: round(v, 4) for k, v in tracking_metrics(td).items()}
        {'rmse': 0.0424, 'itae': 0.0217}
    """
    e = (rollout["next", "q"] - rollout["next", "q_ref"]).norm(dim=-1)
    t = rollout["next", "time"].squeeze(-1)
    steps = e.shape[-1]
    if (horizon is not None and steps < horizon) or not torch.isfinite(e).all():
        return {"rmse": math.inf, "itae": math.inf}
    dt = float(t[..., 0].mean()) if steps else 0.0
    return {"rmse": float(e.pow(2).mean().sqrt()), "itae": float((t * e).sum(-1).mean() * dt)}


@torch.no_grad()
def tracking_rollout(env: EnvBase, policy, max_steps: int | None = None) -> TensorDictBase:
    """Run ``policy`` on ``env`` for the whole reference (or ``max_steps``), exploration off."""
    steps = max_steps if max_steps is not None else env.horizon
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        return env.rollout(steps, policy, break_when_any_done=True)


def evaluate_tracking(env: EnvBase, policy) -> tuple[dict[str, float], TensorDictBase]:
    """``tracking_metrics`` of a deterministic ``tracking_rollout``; returns ``(metrics, rollout)``."""
    rollout = tracking_rollout(env, policy)
    return tracking_metrics(rollout, horizon=env.horizon), rollout


@dataclass
class SuiteResult:
    """What :func:`evaluate_suite` returns.

    Attributes:
        metrics: reference name -> ``{"rmse", "itae", "steps", "diverged"}`` (``inf`` scores for a system that
            diverged or lost tracking before the end of its reference).
        plant_steps: control steps taken on the plant, summed over the references (each up to its own end, or up to
            the step on which it diverged).
        rollout: ``[R, T]`` record of every system (``q``, ``qdot``, the references, ``time``, ``action``,
            ``d_hat`` for the Lyapunov controller, and the ``("next", ...)`` entries), ``T`` the longest horizon.
        valid: ``[R, T]`` mask of the steps that happened on the plant (before each reference's end and divergence).
    """

    metrics: dict[str, dict[str, float]]
    plant_steps: int
    rollout: TensorDictBase
    valid: torch.Tensor

    def transitions(self) -> TensorDictBase:
        """The plant steps as a flat ``[N]`` TensorDict of transitions, ready for a replay buffer."""
        return self.rollout[self.valid]

    def mean(self, metric: str) -> float:
        """The metric averaged over the references (``inf`` if any diverged)."""
        return float(sum(m[metric] for m in self.metrics.values()) / len(self.metrics))


def _names(base: TrackingEnvBase, names: Sequence[str] | None) -> list[str]:
    if names is not None:
        return list(names)
    stacked = getattr(base.trajectory, "names", None)
    if stacked is not None:
        return list(stacked)
    return [getattr(base, "trajectory_name", "reference")]


def _lyapunov_rollout(base: TrackingEnvBase, controllers: Sequence) -> TensorDictBase:
    """Controllers' closed loops on plain tensors: no TensorDict per step, no policy-module dispatch.

    The env's systems are split into ``len(controllers)`` equal consecutive blocks, block ``p`` driven by
    ``controllers[p]``: several controllers share one batched env (and its one step per control period). A controller
    with a state of its own (an adaptive law's estimates) provides ``initial_state(systems)`` and
    ``step(q, qdot, q_ref, qdot_ref, qddot_ref, state, time) -> (u, next_state)`` (the protocol of
    :class:`~llearn_torchrl.modules.ControllerStep`) and is stepped through them instead of ``d_hat``.
    """
    base.reset_systems()
    obs = base.measure()
    systems = obs["q"].reshape(-1, base.n_dof).shape[0]
    if systems % len(controllers):
        raise ValueError(f"{len(controllers)} controllers cannot share {systems} systems equally.")
    size = systems // len(controllers)
    blocks = [slice(i * size, (i + 1) * size) for i in range(len(controllers))]
    flat = lambda x: x.reshape(systems, x.shape[-1])  # noqa: E731
    stateful = [hasattr(c, "initial_state") for c in controllers]
    zeros = lambda: torch.zeros(size, base.n_dof, dtype=base.dtype, device=obs["q"].device)  # noqa: E731
    d_hats = [c.initial_state(size) if own else zeros() if c.use_integral else None
              for c, own in zip(controllers, stateful)]
    rows, nexts = [], []
    for _ in range(base.horizon):
        x = {k: flat(v) for k, v in obs.items()}
        forces, row_d_hat = [], []
        for i, (ctrl, block) in enumerate(zip(controllers, blocks)):
            if stateful[i]:
                u, d_hats[i] = ctrl.step(*(x[k][block] for k in ("q", "qdot", "q_ref", "qdot_ref", "qddot_ref")),
                                         d_hats[i], x["time"][block])
                forces.append(u)
                row_d_hat.append(torch.zeros_like(u))
                continue
            u, sliding = ctrl.control(x["q"][block], x["qdot"][block], x["q_ref"][block], x["qdot_ref"][block],
                                      x["qddot_ref"][block], d_hat=d_hats[i])
            forces.append(u)
            if d_hats[i] is None:
                row_d_hat.append(torch.zeros_like(u))
            else:
                row_d_hat.append(d_hats[i])
                d_hats[i] = ctrl.integral_update(d_hats[i], sliding, x["time"][block])
        u = torch.cat(forces).reshape(obs["q"].shape)
        row = {**obs, "action": u, "d_hat": torch.cat(row_d_hat).reshape(obs["q"].shape)}
        extra, terminated, truncated = base.advance(u)
        obs = base.measure()
        rows.append(row)
        nexts.append({**obs, **extra, "terminated": terminated, "truncated": truncated})
    stack = lambda items: {k: torch.stack([r[k] for r in items], -2) for k in items[0]}  # noqa: E731
    return TensorDict({**stack(rows), "next": stack(nexts)}, batch_size=(*base.batch_size, base.horizon))


def _score(rollout: TensorDictBase, horizons: torch.Tensor, labels: list[str], dt: float) -> SuiteResult:
    """Per-reference metrics of an ``[R, T]`` rollout, each reference over its own horizon."""
    horizons = horizons.to(rollout["next", "q"].device)  # a host simulator counts its steps on the CPU
    steps = torch.arange(rollout.shape[-1], device=horizons.device)
    within = steps < horizons.unsqueeze(-1)
    failed = (rollout["next", "terminated"].squeeze(-1) & within).to(torch.long)
    # steps up to and including the first failure happened on the plant; after it the system is out of the test
    before_failure = (failed.cumsum(-1) - failed) == 0
    valid = within & before_failure
    e = (rollout["next", "q"] - rollout["next", "q_ref"]).norm(dim=-1)
    t = rollout["next", "time"].squeeze(-1)
    metrics = {}
    for i, name in enumerate(labels):
        h = int(horizons[i])
        diverged = bool(failed[i].any()) or not bool(torch.isfinite(e[i, :h]).all())
        if diverged:
            scores = {"rmse": math.inf, "itae": math.inf}
        else:
            scores = {"rmse": float(e[i, :h].pow(2).mean().sqrt()), "itae": float((t[i, :h] * e[i, :h]).sum() * dt)}
        metrics[name] = {**scores, "steps": int(valid[i].sum()), "diverged": diverged}
    return SuiteResult(metrics=metrics, plant_steps=int(valid.sum()), rollout=rollout, valid=valid)


@torch.no_grad()
def evaluate_suite(env: EnvBase, policy, *, names: Sequence[str] | None = None) -> SuiteResult:
    """Score ``policy`` deterministically on every reference of ``env`` at once.

    ``env`` is a tracking environment whose batch element ``i`` follows reference ``i`` (a
    :class:`~llearn_torchrl.envs.TrajectoryStack`, whose names label the metrics) or a batch-1 environment on one
    reference; for a policy with state (the controller's ``d_hat``, a PID's integral) pass it wrapped as the
    policy needs (``controller.wrap_env(env)``). A :class:`~llearn_torchrl.modules.LyapunovController` runs on a
    plain-tensor loop (the same figures as its TensorDict rollout, faster); any other policy through
    ``env.rollout``.

    Examples:
        >>> from llearn_torchrl.envs import Arm2DOFEnv, SineTrajectory, TrajectoryStack, TwoLinkArm
        >>> from llearn_torchrl.modules import LyapunovController
        >>> slow, fast = SineTrajectory(0.2, 1.0, 1.0, n_dof=2), SineTrajectory(0.2, 3.0, 0.5, n_dof=2)
        >>> refs = TrajectoryStack({"slow": slow, "fast": fast})
        >>> env = Arm2DOFEnv(refs, batch_size=2)
        >>> result = evaluate_suite(env, LyapunovController(TwoLinkArm(), 20.0, 5.0, action_low=-30, action_high=30))
        >>> sorted(result.metrics), result.plant_steps  # 48 + 24 steps
        (['fast', 'slow'], 72)
    """
    from llearn_torchrl.modules.controller import LyapunovController

    base = getattr(env, "base_env", env)
    if not isinstance(base, TrackingEnvBase):
        raise TypeError(f"evaluate_suite: expected a TrackingEnvBase (or one wrapped), got {type(base).__name__}.")
    if isinstance(policy, LyapunovController):
        rollout = _lyapunov_rollout(base, [policy])
    else:
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            rollout = env.rollout(base.horizon, policy, break_when_any_done=False)
    if not base.batch_size:
        rollout = rollout.unsqueeze(0)
    rollout = rollout.reshape(-1, rollout.shape[-1])
    labels = _names(base, names)
    if len(labels) != rollout.shape[0]:
        raise ValueError(f"evaluate_suite: {len(labels)} names for {rollout.shape[0]} references.")
    return _score(rollout, base.horizons.reshape(-1), labels, base.control_dt)


@torch.no_grad()
def evaluate_controllers(env: TrackingEnvBase, controllers: dict, names: Sequence[str]) -> dict[str, SuiteResult]:
    """Score several :class:`~llearn_torchrl.modules.LyapunovController` on the same references in one batched env.

    ``env``'s systems are ``len(controllers)`` consecutive copies of the suite ``names`` (build it on
    ``TrajectoryStack`` of the references repeated, controller-major): the controllers share its steps, so an
    ablation table costs one rollout, not one per row. Returns label -> :class:`SuiteResult`, the same figures as
    one :func:`evaluate_suite` per controller up to batched float rounding.

    Examples:
        >>> from llearn_torchrl.envs import Arm2DOFEnv, SineTrajectory, TrajectoryStack, TwoLinkArm
        >>> from llearn_torchrl.models import ModelFree
        >>> from llearn_torchrl.modules import LyapunovController
        >>> ref = SineTrajectory(0.2, 1.0, 1.0, n_dof=2)
        >>> env = Arm2DOFEnv(TrajectoryStack([ref, ref]), batch_size=2)  # 2 controllers x 1 reference
        >>> make = lambda model: LyapunovController(model, 20.0, 5.0, action_low=-30, action_high=30)
        >>> out = evaluate_controllers(env, {"oracle": make(TwoLinkArm()), "none": make(ModelFree(2))}, ["sine"])
        >>> out["oracle"].metrics["sine"]["rmse"] < out["none"].metrics["sine"]["rmse"]
        True
    """
    base = getattr(env, "base_env", env)
    labels, ctrls = list(controllers), list(controllers.values())
    rollout = _lyapunov_rollout(base, ctrls)
    rollout = rollout.reshape(-1, rollout.shape[-1])
    horizons = base.horizons.reshape(-1)
    size = len(names)
    if rollout.shape[0] != size * len(ctrls):
        raise ValueError(f"evaluate_controllers: the env has {rollout.shape[0]} systems, expected {len(ctrls)} "
                         f"controllers x {size} references.")
    return {label: _score(rollout[i * size:(i + 1) * size], horizons[i * size:(i + 1) * size], list(names),
                          base.control_dt) for i, label in enumerate(labels)}
