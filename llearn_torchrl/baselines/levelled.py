"""Levelled RL under the split protocol: ``algo=sac|td3 algo.level=true`` and ``algo=residual_sac`` (issue 9).

:func:`build_rl` is the ``algo.build`` target (``train.py``'s ``_built``): it trains TorchRL's SAC or TD3
(:mod:`~llearn_torchrl.baselines.rl`) on the training reference(s), selects the actor on the validation references,
and returns it for the entry point to score on the test references, with every plant step counted. What it levels
(:class:`~llearn_torchrl.baselines.common.LevelledView`): the observation carries the reference, its derivatives and
a short lookahead; the reward is linear in the error; the action range is sized to the force the training reference
needs, estimated from an identification phase (never from the true model). ``residual=True`` adds the action to the
model-free law of eq. (19) with ``D = C = G = 0`` (``u = H s``), its gains from the identified constant inertia as
``algo=modelfree`` chooses them.

The run, top to bottom: identification (Gaussian forces, :func:`~llearn_torchrl.trainers.identification.excite`),
the least-squares feed-forward fit and the action range, the envs, the agent, the collector and replay buffer, the
off-policy loop with ``validations`` evenly spaced validation rollouts (the best actor kept), checkpoints.
"""
from __future__ import annotations

import copy
import time
from pathlib import Path

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector
from torchrl.envs import EnvBase, TransformedEnv
from torchrl.envs.utils import ExplorationType

from llearn_torchrl.baselines.common import LevelledView
from llearn_torchrl.baselines.rl import _AGENTS, train_off_policy
from llearn_torchrl.checkpoint import save_atomic
from llearn_torchrl.envs.task import TrackingTask
from llearn_torchrl.envs.trajectories import TrajectoryStack
from llearn_torchrl.evaluation import evaluate_suite
from llearn_torchrl.models import ModelFree
from llearn_torchrl.modules.gains import lyapunov_gains
from llearn_torchrl.trainers.factories import make_controller, make_replay_buffer
from llearn_torchrl.trainers.identification import (
    ConstantInertia,
    constant_inertia_features,
    estimate_scales,
    excitation_samples,
)

STATE_FILE = "state.pt"


class LevelledPolicy(TensorDictModuleBase):
    """A trained actor with the env view it acts through: ``wrap_env(env)`` puts a fresh :class:`LevelledView` with
    the training run's scales, action range and law around any env of the task (the validation or test suite).

    Examples:
        >>> from llearn_torchrl.baselines.rl import make_td3_actor
        >>> from llearn_torchrl.envs import Arm2DOFEnv
        >>> view = lambda: LevelledView({k: [1.0, 1.0] for k in ("position", "velocity", "acceleration")},
        ...                             center=[0.0, 0.0], half_range=[5.0, 5.0], lookahead=2)
        >>> env = TransformedEnv(Arm2DOFEnv("sine"), view())
        >>> policy = LevelledPolicy(make_td3_actor(env, hidden_sizes=[8]), view)
        >>> policy.wrap_env(Arm2DOFEnv("quintic")).rollout(3, policy)["next", "reward"].shape
        torch.Size([3, 1])
    """

    def __init__(self, actor: torch.nn.Module, make_view) -> None:
        super().__init__()
        self.actor, self.make_view = actor, make_view
        self.in_keys, self.out_keys = actor.in_keys, actor.out_keys

    @torch.no_grad()  # deployment only: the agent trains its own actor, this one is scored
    def forward(self, tensordict):
        return self.actor(tensordict)

    def wrap_env(self, env: EnvBase) -> TransformedEnv:
        return TransformedEnv(env, self.make_view())


def reference_scales(task: TrackingTask, train: str, *, members: int = 16, times: int = 256) -> dict:
    """RMS ``position``, ``velocity`` and ``acceleration`` of the training reference per coordinate (a family
    draws ``members``), floored at 1e-3 of their largest value; and the grid ``(q_d, qdot_d, qddot_d)`` they came from.

    Examples:
        >>> from llearn_torchrl.envs.registry import make_task
        >>> scales = reference_scales(make_task("arm2dof"), "random_sine", members=2, times=8)
        >>> sorted(scales), len(scales["velocity"])
        (['acceleration', 'grid', 'position', 'velocity'], 2)
    """
    ref = task.reference(train, batch_size=(members,))
    batch = (*ref.batch_shape, 1)
    grid = [ref(t.expand(batch).clone()) if ref.batch_shape else ref(t.reshape(1, 1))
            for t in torch.linspace(0, ref.duration, times, dtype=torch.float64)]
    q, qd, qdd = (torch.cat([g[i].reshape(-1, g[i].shape[-1]) for g in grid]) for i in range(3))
    rms = lambda x: x.pow(2).mean(0).sqrt()  # noqa: E731
    floor = lambda x: x.clamp_min(1e-3 * float(x.max().clamp_min(1e-12)))  # noqa: E731
    return {"position": floor(rms(q)).tolist(), "velocity": floor(rms(qd)).tolist(),
            "acceleration": floor(rms(qdd)).tolist(), "grid": (q, qd, qdd)}


@torch.no_grad()
def identify(task: TrackingTask, train: str, env: EnvBase, *, steps: int, systems: int, noise_fraction: float,
             seed: int, env_kwargs: dict | None = None) -> dict:
    """The identification phase: ``steps`` plant steps of Gaussian forces (``noise_fraction`` of the limits) on the
    training reference; the least-squares constant-inertia model of
    :func:`~llearn_torchrl.trainers.identification.estimate_scales` fitted on them (its ``scales`` and the
    coefficients ``coef`` of :func:`_features`, for the feed-forward the reference needs)."""
    samples = excitation_samples(task, train, steps, noise_fraction * env.action_high.double(), systems=systems,
                                 seed=seed, env_kwargs=env_kwargs)
    q, qdot, qddot, u = (x.to(torch.float64) for x in samples)
    angular = torch.as_tensor(task.angular, dtype=torch.bool)
    coef = torch.linalg.lstsq(constant_inertia_features(q, qdot, qddot, angular), u).solution
    return {"scales": estimate_scales(q, qdot, qddot, u, angular), "coef": coef, "angular": angular}


def action_range(ident: dict, grid, env: EnvBase, *, multiple: float, residual: bool) -> tuple[list, list]:
    """``(center, half_range)`` of the action: ``multiple`` times the half spread of the identified model's force
    along the training reference (``grid``), about its midrange (about 0 for a residual on a law), inside the
    actuator limits and at least 1e-3 of their half range."""
    force = constant_inertia_features(*(x.to(torch.float64) for x in grid), ident["angular"]) @ ident["coef"]
    low, high = env.action_low.double(), env.action_high.double()
    mid = 0.5 * (force.amax(0) + force.amin(0))
    half = (multiple * 0.5 * (force.amax(0) - force.amin(0))).clamp_min(1e-3 * 0.5 * (high - low))
    if residual:
        return [0.0] * env.n_dof, torch.minimum(half, 0.5 * (high - low)).tolist()
    lo, hi = torch.maximum(mid - half, low), torch.minimum(mid + half, high)
    return (0.5 * (lo + hi)).tolist(), (0.5 * (hi - lo)).tolist()


def modelfree_law(ident: dict, env: EnvBase, *, gains: dict | None, gain_settings: dict):
    """eq. (19) with ``D = C = G = 0`` and no integral term (``u = H s``; the actor carries no state to add one):
    the gains given, or the gain rule on the identified constant inertia (its eigenvalues floored), as
    ``algo=modelfree``."""
    n = env.n_dof
    if gains is None:
        gains = lyapunov_gains(ConstantInertia.identified(ident["scales"]), torch.zeros(1, n), env.control_dt,
                               **{**gain_settings, "integral_damping": None})
    return make_controller(ModelFree(n), env, Lambda=gains["Lambda"], H=gains["H"], A=None)


def build_rl(*, task: TrackingTask, roles: dict, env: EnvBase, total_frames: int, seed: int, logger=None,
             out_dir: str | Path | None = None, gains: dict | None = None, gain_settings: dict | None = None,
             alpha=None, algo: str = "sac", residual: bool = False, agent: dict | None = None,
             exploration: float | None = None,
             num_envs: int = 8, frames_per_batch: int = 200, init_random_frames: int = 1000, utd_ratio: float = 1.0,
             batch_size: int = 256, buffer_size: int = 1_000_000, validations: int = 5,
             identification_fraction: float = 0.04, noise_fraction: float = 0.15, lookahead: int = 5,
             lookahead_stride: int = 2, reward: str = "log", reward_scale: float = 0.05, velocity_weight: float = 0.0,
             action_multiple: float = 2.0, collection_kwargs: dict | None = None, checkpoint_every: int = 10_000,
             resume: bool = False, progress: bool = False) -> tuple[LevelledPolicy, dict]:
    """Train levelled SAC/TD3 (or residual SAC) on ``roles["train"]``, select on ``roles["validation"]``.

    ``total_frames`` is the whole sample budget: identification (``identification_fraction`` of it), the collected
    frames and ``validations`` rollouts of the validation suite (each after an equal share of the collection, the
    last at its end) all count. ``agent`` goes to :func:`~llearn_torchrl.baselines.rl.make_sac` / ``make_td3``
    (its ``gamma`` also sets the terminal reward); ``exploration``, if given, is SAC's std floor ``scale_lb`` or
    TD3's ``exploration_noise``, in units of the sized half range; ``alpha`` (the integral leakage) is unused: the
    residual's law has no integral term. With ``out_dir`` a ``state.pt`` is written every ``checkpoint_every``
    frames and at the end, and ``resume=True`` continues from it. Returns ``(policy, summary)`` for ``train.py``'s ``_built``.
    """
    if algo not in _AGENTS:
        raise ValueError(f"build_rl: expected algo 'sac' or 'td3', got {algo!r}.")
    if not roles["validation"]:
        raise ValueError("build_rl selects on the validation references: expected at least one (env.validation_trajectory).")
    if validations < 1 or frames_per_batch % num_envs:
        raise ValueError(f"expected validations >= 1 and frames_per_batch ({frames_per_batch}) a multiple of num_envs "
                         f"({num_envs}), got validations={validations}.")
    agent = dict(agent or {})
    if exploration is not None:
        agent["scale_lb" if algo == "sac" else "exploration_noise"] = float(exploration)
    given = locals()
    settings = {k: given[k] for k in _SETTINGS}
    path = None if out_dir is None else Path(out_dir) / STATE_FILE
    state = _load(path, settings) if resume else None
    torch.manual_seed(seed)
    started = time.perf_counter()
    collect_kwargs = dict(collection_kwargs or {})
    validation_env = task.env(TrajectoryStack({r: task.reference(r) for r in roles["validation"]}),
                              batch_size=len(roles["validation"]), max_tracking_error=None)
    validation_steps = int(validation_env.horizons.sum())
    ident_steps = max(int(round(identification_fraction * total_frames / num_envs)) * num_envs, num_envs)
    frames = ((total_frames - ident_steps - validations * validation_steps) // frames_per_batch) * frames_per_batch
    if frames < max(frames_per_batch, validations * frames_per_batch):
        raise ValueError(f"collector.total_frames={total_frames} leaves {frames} frames to collect after {ident_steps} "
                         f"identification steps and {validations} validation rollouts of {validation_steps} steps: "
                         "raise the budget or lower algo.build.validations.")
    if state is None:
        ident = identify(task, roles["train"], env, steps=ident_steps, systems=num_envs, noise_fraction=noise_fraction,
                         seed=seed, env_kwargs=collect_kwargs)
        scales = reference_scales(task, roles["train"])
        center, half = action_range(ident, scales.pop("grid"), env, multiple=action_multiple, residual=residual)
        law_gains = modelfree_law(ident, env, gains=gains, gain_settings=gain_settings or {}).gains() if residual else None
        setup = {"scales": scales, "center": center, "half_range": half, "identification": ident["scales"],
                 "law_gains": law_gains, "identification_time_s": time.perf_counter() - started}
        selection = {"best": float("inf"), "index": 0, "done": 0, "validation_samples": 0, "time_s": 0.0,
                     "actor": None, "metrics": {}}
    else:
        setup, selection = state["setup"], state["selection"]
    law = None
    if residual:
        lg = setup["law_gains"]
        law = make_controller(ModelFree(env.n_dof), env, Lambda=lg["Lambda"], H=lg["H"], A=None)

    def make_view() -> LevelledView:
        return LevelledView(setup["scales"], center=setup["center"], half_range=setup["half_range"],
                            lookahead=lookahead, lookahead_stride=lookahead_stride, reward=reward,
                            reward_scale=reward_scale, velocity_weight=velocity_weight,
                            gamma=float(agent.get("gamma", 0.99)), law=law)

    train_env = TransformedEnv(task.env(roles["train"], batch_size=num_envs, **collect_kwargs), make_view())
    done = 0 if state is None else int(state["trainer"]["frames"])
    train_env.set_seed(seed + done)
    validation = TransformedEnv(validation_env, make_view())
    agent_ = _AGENTS[algo](train_env, **agent)
    policy = LevelledPolicy(agent_.actor, make_view)
    schedule = [round(frames * (i + 1) / validations / frames_per_batch) * frames_per_batch for i in range(validations)]

    def on_batch(collected: int, get_state) -> None:
        if selection["done"] < validations and collected >= schedule[selection["done"]]:
            tic = time.perf_counter()
            validation.set_seed(seed + 1)
            with torch.no_grad():
                result = evaluate_suite(validation, agent_.actor, names=roles["validation"])
            selection["time_s"] += time.perf_counter() - tic
            selection["validation_samples"] += result.plant_steps
            rmse = result.mean("rmse")
            selection["done"] += 1
            if logger is not None:
                logger.log_scalar("eval/validation_rmse", rmse, step=collected)
            if rmse <= selection["best"] or selection["actor"] is None:  # inf <= inf keeps the latest
                selection.update(best=rmse, index=selection["done"], actor=copy.deepcopy(agent_.actor.state_dict()),
                                 metrics={"rmse": rmse, "itae": result.mean("itae")})
        if path is not None and (collected // checkpoint_every > (collected - frames_per_batch) // checkpoint_every
                                 or collected >= frames):
            save_atomic({"settings": settings, "setup": setup, "selection": selection, "trainer": get_state()}, path)

    if done < frames:
        collector = Collector(train_env, agent_.collector_policy, frames_per_batch=frames_per_batch,
                              total_frames=frames - done, init_random_frames=max(init_random_frames - done, 0),
                              exploration_type=ExplorationType.RANDOM, trust_policy=True,
                              auto_register_policy_transforms=False)
        loop = train_off_policy(agent_, collector, make_replay_buffer(buffer_size, batch_size),
                                init_random_frames=init_random_frames, utd_ratio=utd_ratio, logger=logger,
                                progress=progress, state=state["trainer"] if state else None, on_batch=on_batch)
    else:  # interrupted after the last batch and its validation
        t = state["trainer"]
        loop = {"samples": t["frames"], "updates": t["updates"], "time_collect_s": t["timer"].get("collect", 0.0),
                "time_update_s": t["timer"].get("train", 0.0)}
    train_env.close()
    validation_env.close()
    agent_.actor.load_state_dict(selection["actor"])
    summary = {
        "samples": ident_steps + loop["samples"] + selection["validation_samples"],
        "identification_steps": ident_steps, "collected": loop["samples"], "updates": loop["updates"],
        "validation_steps": selection["validation_samples"], "selected_iteration": selection["index"],
        **selection["metrics"],
        "time_identification_s": setup["identification_time_s"], "time_collect_s": loop["time_collect_s"],
        "time_update_s": loop["time_update_s"], "time_validation_s": selection["time_s"],
        "scales": {"identification": setup["identification"], "reference": setup["scales"],
                   "action_center": setup["center"], "action_half_range": setup["half_range"],
                   **({"law_gains": setup["law_gains"]} if residual else {})},
    }
    summary["train_time_s"] = sum(summary[k] for k in ("time_identification_s", "time_collect_s", "time_update_s",
                                                         "time_validation_s"))
    if out_dir is not None:
        save_atomic({"kind": "levelled_rl", "algo": algo, "residual": residual, "actor": agent_.actor.state_dict(),
                     "settings": settings, "setup": setup}, Path(out_dir) / "checkpoint.pt")
    return policy, summary


_SETTINGS = ("algo", "residual", "agent", "exploration", "num_envs", "frames_per_batch", "init_random_frames", "utd_ratio",
             "batch_size", "buffer_size", "validations", "identification_fraction", "noise_fraction", "lookahead",
             "lookahead_stride", "reward", "reward_scale", "velocity_weight", "action_multiple", "collection_kwargs",
             "total_frames", "seed", "gains", "gain_settings")


def _load(path: Path | None, settings: dict) -> dict:
    if path is None or not path.is_file():
        raise FileNotFoundError(f"resume=true but there is no {STATE_FILE} in the run directory ({path}); pass the "
                                "interrupted run's directory as hydra.run.dir=... with the same overrides.")
    state = torch.load(path, map_location="cpu", weights_only=False)
    changed = sorted(k for k in settings if state["settings"].get(k) != settings[k])
    if changed:
        raise ValueError(f"resume: the run in {str(path.parent)!r} was started with other {changed} settings.")
    return state


__all__ = ["LevelledPolicy", "action_range", "build_rl", "identify", "modelfree_law",
           "reference_scales"]
