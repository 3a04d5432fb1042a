r"""``algo=mppi``: TorchRL's MPPI planner on a world model learned from the run's own plant steps (PETS-style).

``world_model=delan`` plans on the DeLaN (eq. 9, trained with eq. 12), ``world_model=mlp`` on a black-box forward
MLP (:class:`~llearn_torchrl.models.ForwardDynamicsMLP`, the PETS-like peer): the same planner, data, budget and
updates, only the model differs. The loop:

1. identification: open-loop Gaussian forces on the training reference (:func:`~llearn_torchrl.trainers.excite`)
   give the scales (:func:`~llearn_torchrl.trainers.estimate_scales`) and a constant inertia, from which the gain
   rule sizes the planner's feedback prior (eq. 19 with no model, with its integral; never the true model);
2. ``iterations`` times: collect on the training reference with the current policy plus Gaussian noise (the first
   time the prior alone, then the planner on the model so far), fit the model on all the data, score the planner on
   the validation references (those steps count; with ``store_validation`` they join the data, by default they stay
   held out); the model of the best validation RMSE is kept.

Every plant step (identification, collection, validation) counts in ``samples``.
"""
from __future__ import annotations

import copy
import json
import math
import time
from pathlib import Path

import torch
from tensordict import TensorDict, cat

from llearn_torchrl.envs.task import TrackingTask
from llearn_torchrl.envs.tracking import TrackingEnvBase
from llearn_torchrl.envs.trajectories import TrajectoryStack
from llearn_torchrl.evaluation import evaluate_suite
from llearn_torchrl.models import ForwardDynamicsMLP, ModelFree
from llearn_torchrl.modules.gains import lyapunov_gains
from llearn_torchrl.objectives.delan_loss import DeLaNLoss
from llearn_torchrl.planning import LagrangianWorldModel, MPPIPolicy
from llearn_torchrl.trainers.factories import make_controller, make_lr_scheduler, make_model, make_optimizer
from llearn_torchrl.trainers.identification import ConstantInertia, estimate_scales, excite
from llearn_torchrl.trainers.identification import potential_unit as potential_unit_of  # the argument's name is taken

WORLD_MODELS = ("delan", "mlp")
#: what the fits read of a transition (identification, collection and validation steps alike)
_KEYS = ("q", "qdot", "action", ("next", "q"), ("next", "qdot"), ("next", "u_applied"), ("next", "terminated"))
_OBSERVED = ("q", "qdot", "q_ref", "qdot_ref", "qddot_ref")


def _prior_gains(scales: dict, control_dt: float, gain_settings: dict) -> dict:
    """The gain rule on the identified constant inertia (as ``algo=modelfree``)."""
    inertia = ConstantInertia.identified(scales)
    return lyapunov_gains(inertia, torch.zeros(1, inertia.n_dof), control_dt, **gain_settings)


@torch.no_grad()
def collect(env: TrackingEnvBase, policy, steps: int, sigma: torch.Tensor, generator: torch.Generator) -> TensorDict:
    """``steps`` plant steps of ``policy`` (a TensorDict module writing ``action``) plus Gaussian forces of std
    ``sigma``, clipped to the limits; systems restart where their episode ends. Returns the flat transitions with a
    collector's keys (``q``, ``qdot``, ``action``, ``("next", ...)``), diverged ones dropped."""
    base = getattr(env, "base_env", env)
    rows = []
    for _ in range(steps // max(base.batch_size.numel(), 1)):
        obs = base.measure()
        u = policy(TensorDict(dict(obs), batch_size=base.batch_size)).get("action")
        u = u + sigma * torch.randn(u.shape, generator=generator, dtype=u.dtype)
        extra, terminated, truncated = base.advance(u)
        rows.append(TensorDict({**obs, "action": u, "next": {**base.measure(), **extra, "terminated": terminated}},
                               batch_size=base.batch_size))
        done = (terminated | truncated).reshape(base.batch_size)
        if done.any():
            base.reset_systems(done)
    data = torch.stack(rows, -1).reshape(-1).select(*_KEYS)
    return data[~data["next", "terminated"].reshape(-1)]


def _mlp_loss(model: ForwardDynamicsMLP, probe: DeLaNLoss, batch: TensorDict) -> torch.Tensor:
    """Mean squared acceleration error in units of the data's acceleration scale, on eq. (12)'s samples."""
    q, qdot, qddot, u = probe.samples(batch)
    target = qddot / model.acceleration_scale.to(qddot.dtype)
    return (model.normalised_acceleration(q, qdot, u) - target).pow(2).sum(-1).mean()


def build_mppi(*, task: TrackingTask, roles: dict, env: TrackingEnvBase, total_frames: int, gains: dict | None,
               gain_settings: dict, alpha, seed: int, logger=None, out_dir=None, world_model: str = "delan",
               iterations: int = 2, num_envs: int = 8, identification_fraction: float = 0.04,
               noise_fraction: float = 0.05, collection_max_tracking_error: float | None = 1.0,
               model: dict | None = None, optim: dict | None = None, updates_per_iteration: int = 500,
               batch_size: int = 512, planner: dict | None = None, store_validation: bool = False,
               potential_unit: str = "energy"):
    """Learn a world model within ``total_frames`` plant steps and return ``(MPPIPolicy, summary)`` (see the module).

    ``model``: the DeLaN's (:func:`~llearn_torchrl.trainers.make_model`) or the MLP's ``hidden_sizes`` and
    ``activation``; ``optim``: ``lr``, ``warmup_updates``, ``final_lr_fraction`` (the same for both models);
    ``planner``: ``horizon``, ``optim_steps``, ``num_candidates``, ``top_k``, ``temperature``, ``integrator``,
    ``substeps``, ``weights`` and ``action_scale_fraction`` (force per unit action, as a share of the limits);
    ``store_validation``: fit on the validation rollouts too (they are counted either way); ``potential_unit``: the
    DeLaN's potential unit, as ``algo.potential_unit`` of L-Learning
    (:func:`~llearn_torchrl.trainers.identification.potential_unit`).
    """
    if world_model not in WORLD_MODELS:
        raise ValueError(f"algo.build.world_model: expected one of {list(WORLD_MODELS)}, got {world_model!r}.")
    if iterations < 1:
        raise ValueError(f"algo.build.iterations: expected >= 1, got {iterations}.")
    model, optim, planner = dict(model or {}), dict(optim or {}), dict(planner or {})
    started = time.perf_counter()
    torch.manual_seed(seed)
    generator = torch.Generator().manual_seed(seed + 3)
    n, dt, limit = env.n_dof, env.control_dt, env.action_high.double()
    collect_kwargs = {"max_tracking_error": collection_max_tracking_error}
    # 1. identification: scales, and the prior's gains from a constant inertia (no true model)
    train_env = task.env(roles["train"], batch_size=num_envs, **collect_kwargs)
    train_env.set_seed(seed + 2)
    identification = max(int(round(identification_fraction * total_frames / num_envs)) * num_envs, num_envs)
    data = excite(train_env, identification, (0.15 * limit).tolist(), generator=generator).reshape(-1).select(*_KEYS)
    data = data[~data["next", "terminated"].reshape(-1)]
    probe = DeLaNLoss(ModelFree(n), control_dt=dt)
    probe.set_keys(action=("next", "u_applied"))
    scales = estimate_scales(*probe.samples(data), task.angular)
    gains = gains or _prior_gains(scales, dt, gain_settings)
    prior = make_controller(ModelFree(n), env, **gains, alpha=alpha)
    # 2. the model and its loss
    if world_model == "delan":
        net = make_model(n, angular=task.angular, energy_scale=scales["inertia_scale"],
                         potential_scale=potential_unit_of(scales, potential_unit), **model)
        loss = DeLaNLoss(net, control_dt=dt, force_scale=torch.tensor(scales["force_scale"]))
        loss.set_keys(action=("next", "u_applied"))
        objective = lambda batch: loss(batch)["loss_delan"]  # noqa: E731
    else:
        net = ForwardDynamicsMLP(n, angular=task.angular, **model)
        net.set_scales(velocity=scales["velocity_scale"], acceleration=scales["acceleration_scale"],
                       force=scales["force_scale"])
        objective = lambda batch: _mlp_loss(net, probe, batch)  # noqa: E731
    optimizer = make_optimizer(net, lr=optim.get("lr", 3e-3))
    schedule = make_lr_scheduler(optimizer, total_updates=iterations * updates_per_iteration,
                                 warmup_updates=optim.get("warmup_updates", 300),
                                 final_fraction=optim.get("final_lr_fraction", 0.01))
    scale = planner.pop("action_scale_fraction", 0.1) * limit
    settings = {k: planner.pop(k) for k in ("optim_steps", "num_candidates", "top_k", "temperature") if k in planner}
    world = LagrangianWorldModel(net, control_dt=dt, action_low=env.action_low, action_high=env.action_high,
                                 prior=prior, action_scale=scale.float(), **planner)
    # 3. the budget: identification, then per iteration one collection and one validation suite
    validation_env = task.env(TrajectoryStack({r: task.reference(r) for r in roles["validation"]}),
                              batch_size=len(roles["validation"]), max_tracking_error=None)
    validation = int(validation_env.horizons.sum())
    per_batch = (total_frames - identification - iterations * validation) // (iterations * num_envs) * num_envs
    if per_batch < num_envs:
        raise ValueError(f"collector.total_frames={total_frames} leaves no frames to collect after {identification} "
                         f"identification steps and {iterations} validation rollouts of {validation} steps; raise it "
                         "or lower algo.build.iterations.")
    sigma = (noise_fraction * limit).to(env.dtype)
    samples, updates, best, history = data.numel(), 0, (math.inf, None, -1), []
    def behaviour(td):  # the first collection: the prior's feedback alone
        return td.set("action", prior.control(*(td.get(key) for key in _OBSERVED))[0])

    for k in range(iterations):
        train_env.reset_systems()
        data = cat([data, collect(train_env, behaviour, per_batch, sigma, generator)])
        samples += per_batch
        net.train()
        for _ in range(updates_per_iteration):
            batch = data[torch.randint(data.numel(), (min(batch_size, data.numel()),), generator=generator)]
            value = objective(batch)
            if not torch.isfinite(value):
                raise FloatingPointError(f"algo=mppi: the {world_model} world model's loss became {float(value)}.")
            optimizer.zero_grad(set_to_none=True)
            value.backward()
            optimizer.step()
            schedule.step()
            updates += 1
        net.eval()
        behaviour = MPPIPolicy(world, **settings)
        result = evaluate_suite(validation_env, behaviour, names=roles["validation"])
        samples += result.plant_steps
        if store_validation:
            valid = result.transitions().select(*_KEYS)
            data = cat([data, valid[~valid["next", "terminated"].reshape(-1)]])
        rmse = result.mean("rmse")
        history.append({"iteration": k + 1, "validation_rmse": rmse, "loss": float(value.detach()), "samples": samples})
        if logger is not None:
            logger.log_scalar("train/validation_rmse", rmse, step=samples)
        if rmse < best[0] or best[1] is None:
            best = (rmse, copy.deepcopy(net.state_dict()), k + 1)
    net.load_state_dict(best[1])
    train_env.close()
    validation_env.close()
    summary = {"samples": samples, "identification_steps": identification, "collected": iterations * per_batch,
               "validation_steps": iterations * validation, "iterations": iterations, "updates": updates,
               "selected_iteration": best[2], "train_time_s": time.perf_counter() - started, "scales": scales,
               "validation_fitted": bool(store_validation), "world_model": world_model,
               "world_model_parameters": sum(p.numel() for p in net.parameters()),
               "prior_gains": gains, "history": history}
    if out_dir is not None:  # the learning history (validation RMSE per iteration) beside eval.json
        (Path(out_dir) / "mppi.json").write_text(json.dumps({k: summary[k] for k in (
            "world_model", "world_model_parameters", "selected_iteration", "history", "prior_gains")}, indent=2))
    return MPPIPolicy(world, **settings), summary


__all__ = ["WORLD_MODELS", "build_mppi", "collect"]
