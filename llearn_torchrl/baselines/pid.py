r"""The PID baseline of Section IV: one PID per generalised coordinate, gains tuned by differential evolution.

With the tracking error :math:`e = q_d - q` and its rate :math:`\dot e = \dot q_d - \dot q` (measured velocities,
so no derivative kick and no finite differences), the control at step :math:`k` is

.. math::

    u_k = \mathrm{clip}\big(K_p e_k + K_i I_k + K_d \dot e_k,\ u_{min},\ u_{max}\big), \qquad
    I_k = I_{k-1} + e_k \Delta t_c, \quad I_{-1} = 0,

with diagonal gains (one :math:`(K_p, K_i, K_d)` per coordinate) and no feed-forward. The integral :math:`I` is
carried in the tensordict (``pid_integral``) like the controller's :math:`\hat d` and resets at every episode start.

The paper "first determines the search range based on experience, and then uses the Differential Evolution (DE)
algorithm to search for a set of control parameters that optimise the tracking performance index". :func:`tune_pid`
does that with :func:`scipy.optimize.differential_evolution` on the tracking **RMSE** (or ITAE) of the same
deterministic rollout that :func:`~llearn_torchrl.evaluation.evaluate_tracking` scores, searching ``log10`` of each
gain inside the documented ranges (``configs/algo/pid.yaml``). The whole DE population is evaluated in one batched
rollout (``vectorized=True``, one PID per batch element with its own gains).
"""
from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Composite, Unbounded
from torchrl.envs import Compose, EnvBase, InitTracker, TensorDictPrimer, TransformedEnv
from tqdm.auto import tqdm

from llearn_torchrl.baselines.common import BaselineRun
from llearn_torchrl.envs.registry import make_env
from llearn_torchrl.evaluation import evaluate_tracking, tracking_metrics

_GAINS = ("Kp", "Ki", "Kd")
_INPUTS = ("q", "qdot", "q_ref", "qdot_ref")


def _as_gain(value, n: int, name: str) -> torch.Tensor:
    g = torch.as_tensor(value, dtype=torch.float32)
    if g.ndim == 0:
        g = g.expand(n)
    if g.shape[-1] != n:
        raise ValueError(f"PID gain {name}: expected a scalar or {n} values per system (last dim), got shape {tuple(g.shape)}.")
    if not torch.isfinite(g).all() or (g < 0).any():
        raise ValueError(f"PID gain {name}: expected finite, non-negative gains, got {g.tolist()}.")
    return g.clone()


class PIDPolicy(TensorDictModuleBase):
    r"""Batched per-coordinate PID, clipped to the actuator limits; the integral state lives in the tensordict.

    Reads ``q``, ``qdot``, ``q_ref``, ``qdot_ref``, ``pid_integral`` and ``is_init``; writes ``action`` and
    ``("next", "pid_integral")``. Wrap the environment with :meth:`wrap_env` (an ``InitTracker`` plus the primer of
    :meth:`make_tensordict_primer`) so the integral is primed, carried between steps and reset at episode start.

    Args:
        Kp, Ki, Kd: gains, a scalar or one per coordinate (shape ``[n]``); a leading batch shape (``[*B, n]``) gives
            every system of a batched env its own gains (used by :func:`tune_pid`).
        control_dt: the control period in s (integration step of :math:`I`).
        action_low, action_high: actuator limits; the output is clipped to them.
        n_dof: the number of coordinates; inferred from the gains when they are not all scalars.

    Examples:
        >>> from llearn_torchrl.envs import Arm2DOFEnv, arm_trajectory
        >>> env = Arm2DOFEnv(arm_trajectory("quintic", move_time=1.0, duration=2.0))
        >>> pid = PIDPolicy([1000.0, 300.0], [500.0, 500.0], [50.0, 10.0], control_dt=env.control_dt,
        ...                 action_low=env.action_low, action_high=env.action_high)
        >>> rollout = pid.wrap_env(env).rollout(env.horizon, pid)
        >>> bool((rollout["next", "q"][-1] - rollout["next", "q_ref"][-1]).abs().max() < 1e-2)
        True
    """

    def __init__(self, Kp, Ki, Kd, *, control_dt: float, action_low=-math.inf, action_high=math.inf,
                 n_dof: int | None = None) -> None:
        super().__init__()
        if n_dof is None:
            shapes = [torch.as_tensor(g).shape for g in (Kp, Ki, Kd)]
            n_dof = next((s[-1] for s in shapes if len(s)), None)
            if n_dof is None:
                raise ValueError("PIDPolicy: all gains are scalars; pass n_dof= to say how many coordinates to control.")
        if control_dt <= 0:
            raise ValueError(f"PIDPolicy: expected control_dt > 0 seconds, got {control_dt}.")
        self.n_dof, self.control_dt = int(n_dof), float(control_dt)
        for name, value in zip(_GAINS, (Kp, Ki, Kd)):
            self.register_buffer(name, _as_gain(value, self.n_dof, name))
        self.register_buffer("action_low", torch.as_tensor(action_low, dtype=torch.float32).expand(self.n_dof).clone())
        self.register_buffer("action_high", torch.as_tensor(action_high, dtype=torch.float32).expand(self.n_dof).clone())
        self.in_keys = [*_INPUTS, "pid_integral", "is_init"]
        self.out_keys = ["action", ("next", "pid_integral")]

    def gains(self) -> dict[str, list]:
        """The gains as plain lists (what ``eval.json`` and the checkpoint store)."""
        return {name: getattr(self, name).tolist() for name in _GAINS}

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        missing = [k for k in (*_INPUTS, "pid_integral") if k not in tensordict.keys()]
        if missing:
            raise KeyError(
                f"PIDPolicy: missing {missing}; expected keys {[*_INPUTS, 'pid_integral']}. Wrap the environment with "
                "pid.wrap_env(env) so the integral state is primed and carried between steps."
            )
        q, qdot, q_ref, qdot_ref = (tensordict.get(k) for k in _INPUTS)
        integral = tensordict.get("pid_integral")
        is_init = tensordict.get("is_init", None)
        if is_init is not None:
            integral = torch.where(is_init, torch.zeros_like(integral), integral)
        e, e_dot = q_ref - q, qdot_ref - qdot
        integral = integral + self.control_dt * e
        u = self.Kp * e + self.Ki * integral + self.Kd * e_dot
        u = torch.maximum(torch.minimum(u, self.action_high.to(u.dtype)), self.action_low.to(u.dtype))
        tensordict.set("action", u)
        tensordict.set(("next", "pid_integral"), integral)
        return tensordict

    def make_tensordict_primer(self) -> TensorDictPrimer:
        """Primer that registers ``pid_integral`` (zeros at reset) in the environment's specs."""
        return TensorDictPrimer(Composite(pid_integral=Unbounded(shape=(self.n_dof,))), reset_key="_reset",
                                expand_specs=True)

    def wrap_env(self, env: EnvBase) -> TransformedEnv:
        """``env`` with an ``InitTracker`` and the ``pid_integral`` primer."""
        return TransformedEnv(env, Compose(InitTracker(), self.make_tensordict_primer()))


def make_pid(env: EnvBase, *, Kp, Ki, Kd) -> PIDPolicy:
    """A :class:`PIDPolicy` on ``env``'s control period and actuator limits."""
    base = getattr(env, "base_env", env)
    return PIDPolicy(Kp, Ki, Kd, control_dt=base.control_dt, action_low=base.action_low, action_high=base.action_high,
                     n_dof=base.n_dof)


# ----------------------------------------------------------------------------------------------- tuning
@dataclass
class PIDTuning:
    """What :func:`tune_pid` found: the gains, their cost and the search's bookkeeping.

    Examples:
        >>> t = PIDTuning(Kp=[1.0], Ki=[0.0], Kd=[0.1], cost=0.5, metric="rmse", nfev=1, nit=0, steps=10, time_s=0.0,
        ...               ranges={}, message="")
        >>> t.as_dict()["Kp"]
        [1.0]
    """

    Kp: list[float]
    Ki: list[float]
    Kd: list[float]
    cost: float             # the best metric value (RMSE or ITAE of the tuning rollout)
    metric: str
    nfev: int               # PID rollouts simulated
    nit: int                # DE generations
    steps: int              # control steps simulated in all (nfev x horizon)
    time_s: float
    ranges: dict[str, list[list[float]]]
    message: str

    def as_dict(self) -> dict:
        return asdict(self)


def _ranges(value, n: int, name: str) -> list[list[float]]:
    """``(low, high)`` for every coordinate or ``[(low, high)] * n``; both > 0 (the search is in log10)."""
    arr = np.asarray(value, dtype=float)
    if arr.shape == (2,):
        arr = np.tile(arr, (n, 1))
    if arr.shape != (n, 2):
        raise ValueError(f"PID range {name}: expected [low, high] or {n} pairs [[low, high], ...], got {value!r}.")
    if not (np.isfinite(arr).all() and (arr[:, 0] > 0).all() and (arr[:, 1] > arr[:, 0]).all()):
        raise ValueError(f"PID range {name}: expected 0 < low < high (searched in log10), got {arr.tolist()}.")
    return arr.tolist()


def pid_costs(env: EnvBase, Kp, Ki, Kd, *, metric: str = "rmse", penalty: float = 1e6) -> np.ndarray:
    """The tracking metric of one deterministic rollout per system of the batched ``env``, each with its own gains.

    Each row of the gains (``[B, n]``) drives one system; a system whose simulation diverged scores ``penalty``.
    """
    pid = make_pid(env, Kp=Kp, Ki=Ki, Kd=Kd)
    base = getattr(env, "base_env", env)
    wrapped = pid.wrap_env(env)
    with torch.no_grad():
        rollout = wrapped.rollout(base.horizon, pid, break_when_any_done=False)
    rows = rollout if env.batch_size else rollout.unsqueeze(0)  # [B, T]
    diverged = rows["next", "terminated"].reshape(rows.shape[0], -1).any(-1)
    costs = np.array([tracking_metrics(rows[i], horizon=base.horizon)[metric] for i in range(rows.shape[0])])
    costs[diverged.numpy() | ~np.isfinite(costs)] = penalty
    return costs


def tune_pid(
    env_fn: Callable[[int], EnvBase],
    n_dof: int,
    *,
    kp_range: Sequence,
    ki_range: Sequence,
    kd_range: Sequence,
    metric: str = "rmse",
    popsize: int = 10,
    maxiter: int = 30,
    tol: float = 1e-3,
    mutation: tuple[float, float] = (0.5, 1.0),
    recombination: float = 0.7,
    seed: int = 0,
    threads: int | None = 1,
    callback: Callable[[int, float], None] | None = None,
) -> PIDTuning:
    r"""Gains minimising the tracking ``metric`` on ``env_fn``'s trajectory, by differential evolution.

    The search variables are :math:`\log_{10}` of the ``3 n`` gains inside the given ranges; every generation's
    population (``popsize * 3 n`` members) runs as one batched rollout, ``env_fn(population_size)``, built once and
    reused. No polishing step (its one-at-a-time evaluations would cost more than the search).

    Args:
        env_fn: builds the tracking env with a given batch size (``lambda b: make_env("arm2dof", "sine", b)``).
        n_dof: number of controlled coordinates.
        kp_range, ki_range, kd_range: ``[low, high]`` for all coordinates or one pair per coordinate, ``low > 0``.
        metric: ``"rmse"`` (the paper's tables' first index, the default) or ``"itae"``.
        popsize, maxiter, tol, mutation, recombination: :func:`scipy.optimize.differential_evolution` settings.
        seed: the DE seed (the rollouts themselves are deterministic).
        threads: torch's intra-op threads during the search, restored afterwards; the batched rollouts are many
            tiny ops, which extra threads only slow down on a busy machine (25x measured on a shared 2-core box).
            ``None`` leaves the setting alone.
        callback: called as ``callback(generation, best_cost)`` after every generation (progress, logging).

    Returns:
        A :class:`PIDTuning` with the gains and the cost of the best member.

    Examples:
        >>> from llearn_torchrl.envs import Arm2DOFEnv, arm_trajectory
        >>> reference = arm_trajectory("quintic", move_time=0.5, duration=0.5)
        >>> tuning = tune_pid(lambda b: Arm2DOFEnv(reference, batch_size=b), 2, kp_range=[10, 1000],
        ...                   ki_range=[1, 500], kd_range=[1, 50], popsize=2, maxiter=1)
        >>> len(tuning.Kp), tuning.metric, tuning.nfev, tuning.cost < 1.0
        (2, 'rmse', 24, True)
    """
    if metric not in ("rmse", "itae"):
        raise ValueError(f"tune_pid: expected metric 'rmse' or 'itae', got {metric!r}.")
    if popsize < 1 or maxiter < 0:
        raise ValueError(f"tune_pid: expected popsize >= 1 and maxiter >= 0, got popsize={popsize}, maxiter={maxiter}.")
    ranges = {"Kp": _ranges(kp_range, n_dof, "kp_range"), "Ki": _ranges(ki_range, n_dof, "ki_range"),
              "Kd": _ranges(kd_range, n_dof, "kd_range")}
    bounds = [(math.log10(lo), math.log10(hi)) for name in _GAINS for lo, hi in ranges[name]]
    envs: dict[int, EnvBase] = {}
    counts = {"nfev": 0, "steps": 0, "generation": 0}

    def objective(x: np.ndarray) -> np.ndarray:  # x: [3 n, S] (vectorized=True)
        members = x.shape[1]
        if members not in envs:
            envs[members] = env_fn(members)
        gains = torch.as_tensor(10.0 ** x.T, dtype=torch.float32).reshape(members, 3, n_dof)
        costs = pid_costs(envs[members], gains[:, 0], gains[:, 1], gains[:, 2], metric=metric)
        counts["nfev"] += members
        counts["steps"] += members * envs[members].horizon
        return costs

    def on_generation(intermediate_result) -> None:
        counts["generation"] += 1
        if callback is not None:
            callback(counts["generation"], float(intermediate_result.fun))

    # imported here: scipy.optimize costs every command 0.5 s of start-up, and only this tuning uses it
    from scipy.optimize import differential_evolution

    previous = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    start = time.perf_counter()
    try:
        result = differential_evolution(
            objective, bounds, popsize=popsize, maxiter=maxiter, tol=tol, mutation=mutation,
            recombination=recombination, rng=np.random.default_rng(seed), polish=False, vectorized=True,
            updating="deferred", init="latinhypercube", callback=on_generation,
        )
    finally:
        torch.set_num_threads(previous)
        for env in envs.values():
            env.close()
    gains = (10.0 ** result.x).reshape(3, n_dof)
    return PIDTuning(
        Kp=gains[0].tolist(), Ki=gains[1].tolist(), Kd=gains[2].tolist(), cost=float(result.fun), metric=metric,
        nfev=counts["nfev"], nit=int(result.nit), steps=counts["steps"], time_s=time.perf_counter() - start,
        ranges=ranges, message=str(result.message),
    )


def evaluate_pid(env: EnvBase, Kp, Ki, Kd):
    """``evaluate_tracking`` of the PID with these gains on the batch-1 ``env``: ``(metrics, rollout, policy)``."""
    pid = make_pid(env, Kp=Kp, Ki=Ki, Kd=Kd)
    metrics, rollout = evaluate_tracking(pid.wrap_env(env), pid)
    return metrics, rollout, pid


def train_pid(*, env_name: str, trajectory: str, env_kwargs: dict | None = None, seed: int = 0,
              search_ranges: dict, metric: str = "rmse", popsize: int = 10, maxiter: int = 30, tol: float = 1e-3,
              mutation: tuple[float, float] = (0.5, 1.0), recombination: float = 0.7, threads: int | None = 1,
              logger=None, progress: bool = True) -> BaselineRun:
    """Tune the PID on ``env_name``/``trajectory`` with :func:`tune_pid`; the entry point's ``algo=pid``.

    ``search_ranges`` maps env names to ``{"kp": [lo, hi], "ki": ..., "kd": ...}`` (``configs/algo/pid.yaml``); the
    other settings are :func:`tune_pid`'s. The summary's ``samples`` are the control steps the search simulated (the
    paper's tables print "-" for PID), ``gains`` the tuned gains and ``de`` the search's bookkeeping.
    """
    if env_name not in search_ranges:
        raise ValueError(
            f"pid: no DE search ranges for env {env_name!r}: expected algo.search_ranges.{env_name} with kp, ki, kd "
            f"(ranges are given for {sorted(search_ranges)})."
        )
    ranges = search_ranges[env_name]
    missing = {"kp", "ki", "kd"} - set(ranges)
    if missing:
        raise ValueError(f"pid: algo.search_ranges.{env_name} lacks {sorted(missing)}: expected kp, ki and kd ranges.")
    env_kwargs = env_kwargs or {}
    eval_env = make_env(env_name, trajectory, batch_size=(), **env_kwargs)
    bar = tqdm(total=maxiter, disable=not progress, desc="PID / DE", unit="gen")

    def on_generation(generation: int, cost: float) -> None:
        bar.update(1)
        bar.set_postfix({metric: f"{cost:.4g}"})
        if logger is not None:
            logger.log_scalar(f"train/de_best_{metric}", cost, step=generation)

    try:
        tuning = tune_pid(
            lambda b: make_env(env_name, trajectory, batch_size=b, **env_kwargs), eval_env.n_dof,
            kp_range=ranges["kp"], ki_range=ranges["ki"], kd_range=ranges["kd"], metric=metric, popsize=popsize,
            maxiter=maxiter, tol=tol, mutation=tuple(mutation), recombination=recombination, seed=seed,
            threads=threads, callback=on_generation,
        )
    finally:
        bar.close()
    pid = make_pid(eval_env, Kp=tuning.Kp, Ki=tuning.Ki, Kd=tuning.Kd)
    summary = {"samples": tuning.steps, "train_time_s": tuning.time_s, "gains": pid.gains(),
               "de": {k: v for k, v in tuning.as_dict().items() if k not in _GAINS}}
    return BaselineRun(policy=pid, eval_env=pid.wrap_env(eval_env), summary=summary,
                       state={"gains": pid.gains(), "tuning": tuning.as_dict()})


__all__ = ["PIDPolicy", "PIDTuning", "evaluate_pid", "make_pid", "pid_costs", "train_pid", "tune_pid"]
