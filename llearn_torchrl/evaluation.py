r"""Deterministic tracking rollouts and the paper's metrics (Section IV).

The tracking error :math:`e_k = \lVert q(t_k) - q_d(t_k) \rVert_2` is sampled after each control step,
:math:`t_k = k\,\Delta t_c`, :math:`k = 1..N`; then :math:`\mathrm{RMSE} = \sqrt{\tfrac1N \sum_k e_k^2}` and
:math:`\mathrm{ITAE} = \sum_k t_k e_k \Delta t_c` (the paper's integrals, sampled at the control rate).
"""
from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type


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
