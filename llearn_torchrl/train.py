"""Hydra entry point: ``python -m llearn_torchrl.train +env=arm2dof [algo=llearn|oracle|modelfree|pid|sac|...]``.

Reads top to bottom: seed, the references in their three roles, environments, model and controller, collector,
loss, buffer, optimiser, Algorithm 1, then the scoring on the test references (with the ablations: the same law and
gains on the true model, on no model, on the untrained DeLaN and on a black-box MLP) and the run directory's
outputs (``eval.json``, ``stability.json``, ``checkpoint.pt``, ``tracking.png``). Below this file everything takes
plain arguments.

``protocol=split`` (the default) keeps the references' roles apart: the collector drives ``env.train_trajectory``,
Algorithm 1's test and the model choice run on ``env.validation_trajectory``, and only ``env.test_trajectories``
are scored; the gains come from the learned model (:func:`~llearn_torchrl.modules.lyapunov_gains`), the scales from
an identification phase, and every plant step counts in ``samples``. ``protocol=paper`` reproduces the paper's
setting: one reference (``env.trajectory``) trained, selected and scored, with the gains of ``env.paper``.
"""
from __future__ import annotations

import copy
import json
import sys
import time
from functools import partial
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from llearn_torchrl.baselines import BASELINES
from llearn_torchrl.checkpoint import controller_state, save_atomic
from llearn_torchrl.data import DatasetRecorder, save_dataset
from llearn_torchrl.envs.registry import ENVS, make_task
from llearn_torchrl.envs.task import TrackingTask
from llearn_torchrl.envs.trajectories import TrajectoryStack
from llearn_torchrl.evaluation import evaluate_controllers, evaluate_suite, evaluate_tracking
from llearn_torchrl.models import InverseDynamicsMLP, ModelFree
from llearn_torchrl.modules.controller import LyapunovController
from llearn_torchrl.modules.exploration import inertia_noise_scale
from llearn_torchrl.modules.gains import lyapunov_gains
from llearn_torchrl.objectives.delan_loss import DeLaNLoss
from llearn_torchrl.plotting import plot_suite, plot_tracking
from llearn_torchrl.stability import stability_report
from llearn_torchrl.trainers.factories import (
    compile_loss,
    make_collector,
    make_controller,
    make_logger,
    make_lr_scheduler,
    make_model,
    make_noise,
    make_optimizer,
    make_replay_buffer,
    resolve_device,
)
from llearn_torchrl.trainers.identification import ConstantInertia, estimate_scales, excitation_samples, excite
from llearn_torchrl.trainers.llearn import AFRESH, LLearningTrainer

PROTOCOLS = ("split", "paper")
ABLATIONS = ("oracle", "modelfree", "untrained", "mlp")
NOISE_SHAPES = ("force", "inertia")


def _plain(node):
    return OmegaConf.to_container(node, resolve=True) if isinstance(node, DictConfig) else node


def _task(cfg: DictConfig) -> TrackingTask:
    """The system: ``env.task`` instantiated by Hydra (its ``_target_``: a :class:`TrackingTask` of the package's or
    the user's), or the shipped one named ``env.name`` with ``env.kwargs``."""
    if cfg.env.get("task") is not None:
        from hydra.utils import instantiate

        task = instantiate(cfg.env.task, _convert_="all")
    else:
        task = make_task(cfg.env.name, _plain(cfg.env.get("kwargs")) or {})
    if not isinstance(task, TrackingTask):
        raise ValueError(f"env.task: expected a llearn_torchrl.envs.TrackingTask, got {type(task).__name__}.")
    return task


def _roles(cfg: DictConfig, task: TrackingTask) -> dict:
    """The reference names of each role (the task's defaults where the config names none); under
    ``protocol=paper`` all three are ``env.trajectory``. Every name is checked against the task's references."""
    env = cfg.env
    if cfg.protocol == "paper":
        roles = {"train": env.trajectory, "validation": [env.trajectory], "test": [env.trajectory]}
    else:
        pick = lambda key, default: default if env.get(key) is None else env.get(key)  # noqa: E731
        roles = {"train": pick("train_trajectory", task.protocol.get("train")),
                 "validation": list(_listed(pick("validation_trajectory", task.protocol.get("validation", [])))),
                 "test": list(_listed(pick("test_trajectories", task.protocol.get("test", []))))}
    for name in [roles["train"], *roles["validation"], *roles["test"]]:
        task.check(name)
    if cfg.protocol == "paper":
        return roles
    if not roles["test"]:
        raise ValueError("env.test_trajectories: expected at least one test reference.")
    shared = ({roles["train"]} | set(roles["validation"])) & set(roles["test"])
    if roles["train"] in roles["validation"] or shared:
        raise ValueError(
            f"protocol=split keeps the references' roles apart, but {sorted(shared or {roles['train']})} is given more "
            "than one role (env.train_trajectory / env.validation_trajectory / env.test_trajectories); use "
            "protocol=paper for the paper's same-reference setting."
        )
    return roles


def _listed(value) -> list:
    value = _plain(value)
    return [value] if isinstance(value, str) else list(value)


def _suite(task: TrackingTask, refs: list[str]) -> TrajectoryStack:
    return TrajectoryStack({r: task.reference(r) for r in refs})


# The scoring envs have no tracking-error bound: a system that loses track is scored on what it does.
SCORING = {"max_tracking_error": None}


def _budget(cfg: DictConfig, systems: int, identification: int, validation: int) -> tuple[int, int]:
    """``(iterations K, frames_per_batch)``: K collections plus K validation rollouts after the identification (and
    one more for ``algo.final_fit``'s model, which the budget holds too)."""
    total = int(cfg.collector.total_frames)
    iterations = int(cfg.env.paper.iterations if cfg.protocol == "paper" else cfg.collector.iterations)
    if iterations < 1:
        raise ValueError(f"collector.iterations: expected >= 1, got {iterations}.")
    final = 0
    if cfg.protocol == "paper":  # the paper's budget counts the collected frames; its E_k test is counted apart
        available = total
    else:
        final = 1 if _final_fit_updates(cfg) else 0
        available = total - identification - (iterations + final) * validation
    per_batch = (available // (iterations * systems)) * systems
    if per_batch < systems:
        final_note = " (one of them the final fit's: algo.final_fit.chunks=0 turns it off)" if final else ""
        raise ValueError(
            f"collector.total_frames={total} leaves no frames to collect: {identification} identification steps and "
            f"{iterations + final} validation rollouts of {validation} steps{final_note} take it all; raise the "
            "budget or lower collector.iterations (the sample budget is smaller than one collection batch)."
        )
    return iterations, per_batch


def _final_fit_updates(cfg: DictConfig) -> int:
    """The final fit's updates where it applies (L-Learning under ``protocol=split``), else 0: ``algo.final_fit.updates``
    where set, else ``algo.final_fit.chunks`` rounds' worth (``algo.updates_per_iteration`` each), so that it scales
    with a run's own update count as ``max_update_chunks`` does."""
    if cfg.protocol == "paper" or cfg.algo.name != "llearn":
        return 0
    final_fit = cfg.algo.get("final_fit") or {}
    if final_fit.get("updates") is not None:
        updates = int(final_fit["updates"])
    else:
        updates = int(final_fit.get("chunks", 0) or 0) * int(cfg.algo.updates_per_iteration)
    if updates < 0:
        raise ValueError(f"algo.final_fit: expected updates or chunks >= 0, got {updates} updates.")
    return updates


def run(cfg: DictConfig, out_dir: Path) -> dict:
    started = time.perf_counter()
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    if cfg.protocol not in PROTOCOLS:
        raise ValueError(f"protocol: expected one of {PROTOCOLS}, got {cfg.protocol!r}.")
    if cfg.algo.get("noise_shape", "force") not in NOISE_SHAPES:
        raise ValueError(f"algo.noise_shape: expected one of {NOISE_SHAPES}, got {cfg.algo.noise_shape!r}.")
    resolve_device(cfg.get("device", "cpu"))  # a cuda request on a machine without one fails here, before any work
    env_name = cfg.env.name
    env_kwargs = _plain(cfg.env.get("kwargs")) or {}
    logger = make_logger(cfg.logger.type, out_dir, f"{env_name}-{cfg.algo.name}",
                         **{k: v for k, v in _plain(cfg.logger).items() if k != "type"})
    if cfg.algo.name in BASELINES and not cfg.algo.get("level", False):  # level=true: the split run of algo.build
        if cfg.env.name not in ENVS or cfg.env.name in ("planar", "iiwa"):
            raise ValueError(f"algo={cfg.algo.name}: the paper-protocol baselines run on the paper's systems (arm2dof, "
                             f"crazyflie) only, not on env {cfg.env.name!r}; algo.level=true (sac, td3) or "
                             "algo=residual_sac runs the levelled RL on any task under protocol=split.")
        return _run_baseline(cfg, out_dir, logger, started)
    task = _task(cfg)
    roles = _roles(cfg, task)
    paper = cfg.protocol == "paper"
    # one system on the first test reference: the plant's limits, control period and coordinates for the factories
    test_env = task.env(roles["test"][0], **SCORING)
    gain_settings = _plain(cfg.algo.gains) if "gains" in cfg.algo else {}
    manual = _manual_gains(cfg)
    model_kwargs, summary, trainer = None, {"samples": 0, "train_time_s": 0.0}, None
    ablations: dict = {}
    if cfg.algo.name == "oracle":
        plant = task.true_model()
        gains = manual or lyapunov_gains(plant, _workspace(task, roles["train"]), test_env.control_dt,
                                         **gain_settings)
        controller = make_controller(plant, test_env, **gains, alpha=_alpha(cfg))
    elif cfg.algo.name == "modelfree":
        controller, summary = _modelfree(cfg, task, roles, test_env, manual, gain_settings)
    elif cfg.algo.name == "llearn":
        trainer, model_kwargs, opened, recorder = _llearn(cfg, out_dir, task, roles, test_env, logger, manual,
                                                          gain_settings, paper)
        untrained = copy.deepcopy(trainer.controller.model.state_dict())
        summary = trainer.train()
        # the scoring, the ablations and the reports run on the CPU whatever device trained (the same code scores
        # every run); the model moves back with the controller and the loss that hold it
        trainer.controller.cpu(), trainer.loss_module.cpu()
        for env in opened:  # the validation and identification envs (PyBullet clients on the drone)
            env.close()
        if recorder is not None:
            save_dataset(recorder.dataset(), out_dir / "dataset.npz")
        controller = trainer.controller
        model_kwargs["energy_scale"] = controller.model.energy_scale
        model_kwargs["potential_scale"] = controller.model.potential_scale
        model_kwargs["inertia_prior"] = controller.model.inertia_prior
        model_kwargs["potential_basis"] = controller.model.potential_basis  # auto's outcome (the identification's)
        model_kwargs["basis_scale"] = controller.model.basis_scale  # and the scale it was built at
        model_kwargs["inertia_basis"] = controller.model.inertia_basis  # auto's outcome
        model_kwargs["potential_network"] = controller.model.potential_network  # False -> auto where the basis went
        ablations = _ablations(cfg, task, controller, trainer, untrained, test_env)
    elif cfg.algo.get("build") is not None:
        controller, summary = _built(cfg, task, roles, test_env, logger, manual, gain_settings, out_dir)
    else:
        raise ValueError(f"Unknown algo {cfg.algo.name!r}: expected llearn, oracle, modelfree, one of "
                         f"{sorted(BASELINES)}, or an algo config with a build._target_ (docs/api.md).")
    scales = summary.get("scales")
    rows = {cfg.algo.name: controller, **{label: ablation.pop("controller") for label, ablation in ablations.items()}}
    results = _score_rows(task, roles["test"], rows, cfg.seed)
    test = results[cfg.algo.name]
    scored = {name: _scores(m) for name, m in test.metrics.items()}
    for label, ablation in ablations.items():
        ablation["test"] = {name: _scores(m) for name, m in results[label].metrics.items()}
    first = scored[roles["test"][0]]
    result = {
        "env": env_name, "protocol": cfg.protocol, "algo": cfg.algo.name, "seed": int(cfg.seed),
        "trajectory": roles["test"][0] if not paper else cfg.env.trajectory,
        "train_trajectory": roles["train"], "validation_trajectory": roles["validation"],
        "test_trajectories": roles["test"],
        "samples": int(summary["samples"]), "rmse": first["rmse"], "itae": first["itae"],
        "test": scored, "test_steps": test.plant_steps,
        **({"validation": {"rmse": summary["rmse"], "itae": summary["itae"]}} if "rmse" in summary else {}),
        "ablations": {label: a["test"] for label, a in ablations.items()},
        "gains": controller.gains() if hasattr(controller, "gains") else {},
        "train_time_s": float(summary["train_time_s"]),
        **({"scales": scales} if scales else {}),
        **{k: v for k, v in summary.items() if k.startswith("time_") or k in _SUMMARY_KEYS},
    }
    if "mlp" in ablations:
        result["mlp_parameters"] = ablations["mlp"]["parameters"]
    if trainer is not None:  # what the run's own rules ended with: the selected model's energy unit, the noise's I_0
        result["energy_unit"] = float(trainer.controller.model.scale().detach())
        result["noise_sigma_init"] = trainer.noise.sigma_init.tolist()
    _save_rollout(test, roles["test"], out_dir)
    if cfg.get("save_dataset", False) and cfg.algo.name != "llearn":  # an oracle or model-free run: its test rollouts
        log = DatasetRecorder(test_env.control_dt, system=task.true_model(), coordinate_names=test_env.coordinate_names,
                              angular=task.angular, metadata={"env": task.name, "algo": cfg.algo.name, "seed": int(cfg.seed)})
        for i, steps in enumerate(m["steps"] for m in test.metrics.values()):
            log.add(test.rollout[i : i + 1, :steps])
        save_dataset(log.dataset(), out_dir / "dataset.npz")
    if isinstance(controller, LyapunovController):  # the report and the checkpoint are of eq. (19)'s controller
        report = stability_report(controller, test.rollout, valid=test.valid, true_model=task.true_model(),
                                  observation_noise=tuple(env_kwargs.get("observation_noise", (0.0, 0.0))))
        (out_dir / "stability.json").write_text(json.dumps(report, indent=2))
        save_atomic(controller_state(controller, env=env_name, trajectory=result["trajectory"], algo=cfg.algo.name,
                                     model_kwargs=model_kwargs, controller_kwargs=controller.gains(),
                                     extra={"eval": result, "config": OmegaConf.to_container(cfg, resolve=True)}),
                    out_dir / "checkpoint.pt")
    if cfg.plot:
        _plot(cfg, test, roles, out_dir, test_env.coordinate_names, scored)
    if logger is not None:
        for k in ("rmse", "itae"):
            logger.log_scalar(f"final/{k}", first[k], step=result["samples"])
    test_env.close()
    result["wall_s"] = time.perf_counter() - started
    (out_dir / "eval.json").write_text(json.dumps(result, indent=2))
    return result


def _built(cfg, task, roles, test_env, logger, manual, gain_settings, out_dir):
    """An algorithm registered by its config alone: ``algo.build`` is a Hydra ``_target_`` (with its own settings)
    called with the run's plain arguments; it returns ``(controller, summary)``, ``summary`` holding at least
    ``samples`` (every plant step it took) and ``train_time_s``."""
    from hydra.utils import instantiate

    build = instantiate(cfg.algo.build, _partial_=True, _convert_="all")
    controller, summary = build(task=task, roles=roles, env=test_env, total_frames=int(cfg.collector.total_frames),
                                gains=manual, gain_settings=gain_settings, alpha=_alpha(cfg), seed=int(cfg.seed),
                                logger=logger, out_dir=out_dir)
    if "samples" not in summary or "train_time_s" not in summary:
        raise ValueError(f"algo.build ({cfg.algo.build._target_}) returned a summary without samples/train_time_s.")
    return controller, summary


def _score_rows(task: TrackingTask, test: list[str], rows: dict, seed: int) -> dict:
    """Every row on the test references. The controllers the plain-tensor loop drives
    (:class:`~llearn_torchrl.modules.LyapunovController` and those with its ``control`` protocol) share one batched
    env, copies of the suite side by side; any other policy (a planner) rolls out on a suite env of its own."""
    references = [task.reference(name) for name in test]
    looped = {k: c for k, c in rows.items() if hasattr(c, "control")}
    results = {}
    if looped:
        env = task.env(TrajectoryStack(references * len(looped)), batch_size=len(references) * len(looped), **SCORING)
        env.set_seed(seed)
        results.update(evaluate_controllers(env, looped, test))
        env.close()
    for label, policy in rows.items():
        if label not in looped:
            env = task.env(TrajectoryStack(references), batch_size=len(references), **SCORING)
            env.set_seed(seed)
            # a policy that acts through a view of the env of its own (levelled RL) brings it as wrap_env
            results[label] = evaluate_suite(policy.wrap_env(env) if hasattr(policy, "wrap_env") else env, policy,
                                            names=test)
            env.close()
    return results


def _scores(metrics: dict) -> dict:
    return {"rmse": metrics["rmse"], "itae": metrics["itae"], "diverged": metrics["diverged"]}


def _manual_gains(cfg: DictConfig) -> dict | None:
    """Gains given in the config (``controller.Lambda/H/A``, or ``env.paper.controller`` under the paper protocol)."""
    if cfg.protocol == "paper":
        paper = _plain(cfg.env.paper.controller)
        return {k: paper[k] for k in ("Lambda", "H", "A")}
    given = {k: _plain(cfg.controller[k]) for k in ("Lambda", "H", "A")}
    if given["Lambda"] is None and given["H"] is None:
        return None
    if given["Lambda"] is None or given["H"] is None:
        raise ValueError("controller: set both Lambda and H (manual gains) or neither (the gain rule).")
    return given


def _alpha(cfg: DictConfig):
    return _plain(cfg.env.paper.controller.alpha) if cfg.protocol == "paper" else _plain(cfg.controller.alpha)


def _workspace(task: TrackingTask, train: str, members: int = 16, times: int = 32) -> torch.Tensor:
    """Configurations of the training reference (a family draws ``members``): the states a rule may average over."""
    ref = task.reference(train, batch_size=(members,))
    t = torch.linspace(0, ref.duration, times, dtype=torch.float64)
    shape = (*ref.batch_shape, 1)
    q = torch.stack([ref(ti.expand(shape).clone())[0] for ti in t], -2) if ref.batch_shape else ref(t.unsqueeze(-1))[0]
    return q.reshape(-1, q.shape[-1]).float()


def _noise_sigma(cfg: DictConfig, env) -> list[float]:
    """``I_0`` of Algorithm 1: ``noise.sigma_init`` if given, else ``algo.noise_fraction`` of the actuator limits."""
    if cfg.protocol == "paper":
        return _plain(cfg.env.paper.sigma_init)
    if cfg.noise.sigma_init is not None:
        return _plain(cfg.noise.sigma_init)
    return (float(cfg.algo.noise_fraction) * env.action_high.double()).tolist()


def _identification_steps(cfg: DictConfig, systems: int) -> int:
    if cfg.protocol == "paper":
        return 0
    steps = int(round(float(cfg.algo.identification_fraction) * int(cfg.collector.total_frames) / systems)) * systems
    return max(steps, systems) if float(cfg.algo.identification_fraction) > 0 else 0


def _llearn(cfg, out_dir, task, roles, test_env, logger, manual, gain_settings, paper):
    algo = cfg.algo
    auto_inertia = not paper and cfg.env.get("inertia_scale") is None
    inertia = cfg.env.paper.inertia_scale if paper else (1.0 if auto_inertia else cfg.env.inertia_scale)
    force = cfg.env.paper.force_scale if paper else cfg.env.get("force_scale")
    model_kwargs = {**_plain(algo.model), "angular": list(task.angular), "energy_scale": float(inertia)}
    device = resolve_device(cfg.get("device", "cpu"))
    # the torch plants step on the device; a PyBullet one stays on the CPU and hands its observations over (the
    # CPU path passes no device at all, so its envs are the ones it always built)
    on_device = {} if device.type == "cpu" else {"device": device}
    model = make_model(test_env.n_dof, **model_kwargs).to(device)
    workers, systems = int(cfg.env.get("num_workers", 1)), int(cfg.env.get("num_envs", 8))
    if workers < 1 or systems % workers:
        raise ValueError(f"env.num_envs ({systems}) must be a positive multiple of env.num_workers ({workers}).")
    collect_kwargs = {}
    if not paper and cfg.env.get("collection_max_tracking_error") is not None:
        collect_kwargs["max_tracking_error"] = float(cfg.env.collection_max_tracking_error)
    validation_env = task.env(_suite(task, roles["validation"]), batch_size=len(roles["validation"]), **SCORING,
                              **on_device)
    validation_env.set_seed(cfg.seed + 1)
    identification = _identification_steps(cfg, systems) if auto_inertia or force is None else 0
    iterations, per_batch = _budget(cfg, systems, identification, int(validation_env.horizons.sum()))
    frames = iterations * per_batch
    # the rule sizes the gains at the configurations the training references visit (the workspace the controller is
    # asked to track in), with the learned inertia there
    recorder = None
    if cfg.get("save_dataset", False):  # every plant step of the run, in the dataset format of docs/data.md
        recorder = DatasetRecorder(test_env.control_dt, system=task.true_model(),
                                   coordinate_names=test_env.coordinate_names, angular=task.angular,
                                   metadata={"env": task.name, "algo": cfg.algo.name, "seed": int(cfg.seed)})
    workspace = _workspace(task, roles["train"]).to(device)
    rule = None if manual else partial(lyapunov_gains, q=workspace, control_dt=test_env.control_dt, **gain_settings)
    initial = manual or rule(model)
    controller = make_controller(model, test_env, **initial, alpha=_alpha(cfg)).to(device)
    build = partial(_wrapped_env, controller, task, roles["train"], systems // workers, {**collect_kwargs, **on_device})
    shape = "force" if paper else str(algo.get("noise_shape", "force"))
    sigma, noise_rule = _noise_sigma(cfg, test_env), None
    if shape == "inertia" and cfg.noise.sigma_init is None:  # a given sigma_init is then an acceleration, kept
        noise_rule = partial(inertia_noise_scale, q=workspace, action_high=test_env.action_high.to(device),
                             fraction=float(algo.noise_fraction))
        sigma = [noise_rule(model)] * test_env.n_dof
    noise = make_noise(test_env, sigma_init=sigma, total_frames=frames, frames_per_batch=per_batch,
                       inertia=model if shape == "inertia" else None).to(device)
    state = _resume_state(cfg, out_dir)
    done = 0 if state is None else state["collected"]
    collector = None
    if done < frames:  # a resumed run collects only what is left: no sample twice
        collector = make_collector(build() if workers == 1 else build, controller, noise, frames_per_batch=per_batch,
                                   total_frames=frames - done, num_workers=workers)
        collector.set_seed(cfg.seed)
    optimizer = make_optimizer(model, lr=algo.optim.lr, weight_decay=algo.optim.weight_decay)
    excitation = None
    if identification:
        excite_env = task.env(roles["train"], batch_size=systems, **collect_kwargs)
        excite_env.set_seed(cfg.seed + 2)
        generator = torch.Generator().manual_seed(int(cfg.seed) + 3)
        excitation = partial(excite, excite_env, identification, _noise_sigma(cfg, test_env), generator=generator)
    per_round = int(cfg.env.paper.updates_per_iteration if paper else algo.updates_per_iteration)
    refit = "continue" if paper else str(algo.get("refit", "continue"))
    chunks = 1 if paper else int(algo.get("max_update_chunks", 1))
    loss_settings = _plain(algo.loss)
    planned = (iterations + (1 if identification else 0)) * per_round
    final_fit, final_updates = algo.get("final_fit") or {}, _final_fit_updates(cfg)
    loss_settings["compile"] = compile_loss(loss_settings.get("compile", False), planned + final_updates)
    loss = DeLaNLoss(model, control_dt=test_env.control_dt, force_scale=1.0 if force is None else force,
                     **loss_settings).to(device)
    # train on the force actually applied (after actuator saturation), which every shipped env reports
    loss.set_keys(action=("next", "u_applied"))
    schedule = partial(make_lr_scheduler, warmup_updates=algo.optim.warmup_updates,
                       final_fraction=algo.optim.final_lr_fraction)
    # one schedule over the run's rounds, or (a round that starts its fit afresh) over one round's most updates, as
    # refit=fallback's refits from the initial weights have too
    round_updates = chunks * per_round
    updates = round_updates if refit in AFRESH else planned
    trainer = LLearningTrainer(
        collector=collector, loss_module=loss,
        replay_buffer=make_replay_buffer(algo.buffer_size, algo.batch_size, device=device),
        optimizer=optimizer, lr_scheduler=schedule(optimizer, total_updates=updates),
        controller=controller, validation_env=controller.wrap_env(validation_env),
        updates_per_iteration=per_round, e_min=algo.e_min, grad_clip=algo.optim.grad_clip,
        logger=logger, progress=cfg.progress, noise=noise, on_iteration=_checkpointer(cfg, out_dir),
        select_by=algo.select_by, store_validation=not paper and bool(algo.get("store_validation", False)),
        gain_rule=rule, identification=excitation,
        calibrate=bool(identification) and auto_inertia, potential_unit=str(algo.get("potential_unit", "energy")),
        inertia_fit=str(algo.get("inertia_fit", "forward")), inertia_prior=algo.get("inertia_prior"),
        inertia_prior_ratio=float(algo.get("inertia_prior_ratio", 3.5)),
        basis_min_share=None if algo.get("basis_min_share") is None else float(algo.basis_min_share),
        transition_sink=None if recorder is None else lambda data: recorder.add(data.cpu()), noise_rule=noise_rule,
        fit_tolerance=None if paper else algo.get("fit_tolerance"),
        max_update_chunks=chunks, refit=refit,
        fresh_lr_scheduler=partial(schedule, total_updates=round_updates) if refit == "fallback" else None,
        keep_identification=bool(algo.get("keep_identification", True)),
        final_fit_updates=final_updates, final_lr_scheduler=partial(schedule, total_updates=max(final_updates, 1)),
        final_lr=None if final_fit.get("lr") is None else float(final_fit["lr"]),
    )
    if state is not None:
        trainer.load_state_dict(state)
    return trainer, model_kwargs, [validation_env] + ([excite_env] if identification else []), recorder


def _modelfree(cfg, task, roles, test_env, manual, gain_settings):
    """``algo=modelfree``: the same law with no model; its gains from an identified constant diagonal inertia."""
    n = test_env.n_dof
    summary = {"samples": 0, "train_time_s": 0.0}
    if manual is None:
        systems = int(cfg.env.get("num_envs", 8))
        steps = max(_identification_steps(cfg, systems), systems)
        started = time.perf_counter()
        samples = excitation_samples(task, roles["train"], steps, _noise_sigma(cfg, test_env), systems=systems,
                                     seed=int(cfg.seed))
        scales = estimate_scales(*samples, task.angular)
        manual = lyapunov_gains(ConstantInertia.identified(scales), torch.zeros(1, n), test_env.control_dt,
                                **gain_settings)
        summary = {"samples": steps, "identification_steps": steps, "train_time_s": time.perf_counter() - started,
                   "scales": scales}
    return make_controller(ModelFree(n), test_env, **manual, alpha=_alpha(cfg)), summary


def _ablations(cfg, task, controller, trainer, untrained_state, test_env) -> dict:
    """The ablation rows, each the same law and gains as ``controller`` with another model (``algo.ablations``)."""
    wanted = list(_plain(cfg.algo.get("ablations", [])) or [])
    unknown = sorted(set(wanted) - set(ABLATIONS))
    if unknown:
        raise ValueError(f"algo.ablations: unknown {unknown}, expected some of {list(ABLATIONS)}.")
    gains = {k: v for k, v in controller.gains().items() if k not in ("action_low", "action_high", "control_dt")}
    out = {}
    for label in wanted:
        if label == "oracle":
            model = task.true_model()
        elif label == "modelfree":
            model = ModelFree(controller.n_dof)
        elif label == "untrained":
            model = copy.deepcopy(controller.model)
            kept = model.state_dict()  # a basis the identification dropped is not in the model any more
            model.load_state_dict({k: v for k, v in untrained_state.items() if k in kept})
        else:
            model, parameters = _fit_mlp(cfg, controller.model, trainer)
            out[label] = {"parameters": parameters}
        out.setdefault(label, {})["controller"] = make_controller(model, test_env, **gains)
    return out


def _fit_mlp(cfg, delan, trainer: LLearningTrainer):
    """The black-box ablation: an MLP of the DeLaN's size on the same replay buffer, loss, updates and schedule."""
    mlp = InverseDynamicsMLP.matching(delan, activation=cfg.algo.model.activation)
    scales = trainer.scales or {}
    if scales:
        mlp.set_scales(velocity=scales["velocity_scale"], acceleration=scales["acceleration_scale"],
                       force=scales["force_scale"])
    algo = cfg.algo
    loss = DeLaNLoss(mlp, control_dt=trainer.loss_module.control_dt, force_scale=trainer.loss_module.force_scale.clone(),
                     loss_function=algo.loss.loss_function, acceleration=algo.loss.acceleration)
    loss.set_keys(**{k: getattr(trainer.loss_module.tensor_keys, k) for k in ("action", "qddot")})
    optimizer = make_optimizer(mlp, lr=algo.optim.lr, weight_decay=algo.optim.weight_decay)
    schedule = make_lr_scheduler(optimizer, total_updates=max(trainer.updates, 1), warmup_updates=algo.optim.warmup_updates,
                                 final_fraction=algo.optim.final_lr_fraction)
    for _ in range(trainer.updates):
        out = loss(trainer.replay_buffer.sample().cpu())
        optimizer.zero_grad(set_to_none=True)
        out["loss_delan"].backward()
        optimizer.step()
        schedule.step()
    return mlp, sum(p.numel() for p in mlp.parameters())


def _plot(cfg, test, roles, out_dir: Path, names, scored) -> None:
    first = test.rollout[0][test.valid[0]]
    label = cfg.algo.name
    plot_tracking({label: first}, out_dir / "tracking.png", names=names,
                  title=f"{cfg.env.name} / {roles['test'][0]}: RMSE {scored[roles['test'][0]]['rmse']:.4g}, "
                        f"ITAE {scored[roles['test'][0]]['itae']:.4g}")
    if len(roles["test"]) > 1:
        plot_suite({label: test}, out_dir / "tracking_test.png", title=f"{cfg.env.name}: tracking error on the test references")


def _run_baseline(cfg: DictConfig, out_dir: Path, logger, started: float) -> dict:
    """``algo=pid|sac|td3|sb3_sac|sb3_td3``: train through ``llearn_torchrl.baselines``, then the same outputs."""
    algo = _plain(cfg.algo)
    name, checkpoint_every = algo.pop("name"), algo.pop("checkpoint_every", 0)
    algo.pop("level", None), algo.pop("build", None)  # the levelled run's settings (algo.level=true), not this one's
    common = {"env_name": cfg.env.name, "trajectory": cfg.env.trajectory, "env_kwargs": _plain(cfg.env.kwargs) or {},
              "seed": int(cfg.seed), "progress": cfg.progress}
    budget = {"total_frames": int(cfg.collector.total_frames)}  # one sample budget knob for every learner
    if name == "pid":  # a DE run takes minutes and keeps no partial state worth saving: resume=true reruns it
        extra = {"logger": logger}
    else:
        config, path, resume = OmegaConf.to_container(cfg, resolve=True), out_dir / STATE_FILE, _resume_state(cfg, out_dir)
        every = int(checkpoint_every) if int(cfg.checkpoint_interval) > 0 else 0
        if name.startswith("sb3_"):
            extra = {**budget, "log_dir": out_dir, "resume_state": resume, "checkpoint_every": every,
                     "on_checkpoint": lambda state: save_atomic({"config": config, "trainer": state}, path)}
        else:
            # in frames, not batches: a state holds the whole preallocated replay buffer (~130 MB at 1e6
            # transitions), and saving it after every 200-frame batch cost about a tenth of a Crazyflie run's time
            saved = {"frames": resume["frames"] if resume else 0}

            def on_batch(frames, get_state):
                if every > 0 and (frames // every > saved["frames"] // every or frames >= budget["total_frames"]):
                    save_atomic({"config": config, "trainer": get_state()}, path)
                    saved["frames"] = frames

            extra = {**budget, "num_envs": int(cfg.env.num_envs), "logger": logger, "resume_state": resume,
                     "on_batch": on_batch}
    run_ = BASELINES[name](**common, **extra, **algo)
    metrics, rollout = evaluate_tracking(run_.eval_env, run_.policy)
    torch.save(rollout.select(("next", "q"), ("next", "q_ref"), ("next", "time")).to_dict(), out_dir / "rollout.pt")
    result = {"env": cfg.env.name, "trajectory": cfg.env.trajectory, "algo": name, "seed": int(cfg.seed),
              "protocol": "paper", "samples": int(run_.summary["samples"]), "rmse": metrics["rmse"],
              "itae": metrics["itae"], "train_time_s": float(run_.summary["train_time_s"]), **run_.summary}
    save_atomic({"kind": "baseline", "env": cfg.env.name, "trajectory": cfg.env.trajectory, "algo": name,
                 "baseline": run_.state, "eval": result, "config": OmegaConf.to_container(cfg, resolve=True)},
                out_dir / "checkpoint.pt")
    if cfg.plot:
        names = getattr(run_.eval_env, "base_env", run_.eval_env).coordinate_names
        plot_tracking({name: rollout}, out_dir / "tracking.png", names=names,
                      title=f"{cfg.env.name} / {cfg.env.trajectory}: RMSE {metrics['rmse']:.4g}, ITAE {metrics['itae']:.4g}")
    if logger is not None:
        for k in ("rmse", "itae"):
            logger.log_scalar(f"final/{k}", metrics[k], step=result["samples"])
    run_.eval_env.close()
    result["wall_s"] = time.perf_counter() - started
    (out_dir / "eval.json").write_text(json.dumps(result, indent=2))
    return result


def _wrapped_env(controller, task: TrackingTask, trajectory: str, systems: int, env_kwargs: dict):
    return controller.wrap_env(task.env(trajectory, batch_size=systems, **env_kwargs))


STATE_FILE = "state.pt"


def _save_rollout(result, names, out_dir: Path) -> None:
    """The first test reference's rollout (``rollout.pt``: ``next`` q, q_ref, time) and every test reference's, named
    (``rollouts.pt``), so several runs can be overlaid in one plot later."""
    keys = [("next", "q"), ("next", "q_ref"), ("next", "time")]
    first = result.rollout[0][result.valid[0]]
    torch.save(first.select(*keys).to_dict(), out_dir / "rollout.pt")
    torch.save({name: result.rollout[i][result.valid[i]].select(*keys).to_dict() for i, name in enumerate(names)},
               out_dir / "rollouts.pt")


_SUMMARY_KEYS = ("diverged_transitions", "transitions_stored", "validation_fitted", "iterations", "iteration",
                 "updates", "refit", "collected",
                 "validation_steps", "identification_steps", "selected_iteration", "excitation_sigma",
                 "extra_update_chunks", "fallback_refits", "fallback_kept", "validation_history", "loss_compile",
                 "identification_rows_dropped", "final_fit_updates", "final_fit_kept",
                 # algo=sysid / adaptive (llearn_torchrl/baselines): the fit and the adaptation rate chosen
                 "parameters", "least_squares_physical", "fit_relative_residual", "fit_rank", "adaptation_rate",
                 "validation_rates",
                 # algo=mppi: which world model the planner ran on
                 "world_model", "world_model_parameters")


def _settings(group: dict) -> dict:
    """A config group less how often the run saves (a resumed run may save at another cadence) and less the
    ``algo.build`` node a paper-protocol baseline does not use (its ``resume`` follows the command's; a levelled run
    checks its own settings)."""
    return {k: v for k, v in group.items() if k not in ("checkpoint_every", "build")}


def _resume_state(cfg: DictConfig, out_dir: Path) -> dict | None:
    if not cfg.resume:
        return None
    path = out_dir / STATE_FILE
    if not path.is_file():
        raise FileNotFoundError(
            f"resume=true but there is no {STATE_FILE} in {str(out_dir)!r}: pass the interrupted run's directory as "
            "hydra.run.dir=... (and the same overrides)."
        )
    state = torch.load(path, map_location="cpu", weights_only=False)
    saved = state["config"]
    for key in ("env", "collector", "algo", "protocol", "controller"):
        if key not in saved:
            continue
        now = cfg[key] if not isinstance(cfg[key], DictConfig) else OmegaConf.to_container(cfg[key], resolve=True)
        before = saved[key]
        if isinstance(before, dict):
            before, now = _settings(before), _settings(now)
        if before != now:
            raise ValueError(f"resume: the run in {str(out_dir)!r} was started with a different {key!r} configuration.")
    return state["trainer"]


def _checkpointer(cfg: DictConfig, out_dir: Path):
    interval = int(cfg.checkpoint_interval)
    config = OmegaConf.to_container(cfg, resolve=True)

    def save(trainer: LLearningTrainer, record: dict) -> None:
        if interval > 0 and trainer.iteration % interval == 0:
            save_atomic({"config": config, "trainer": trainer.state_dict()}, out_dir / STATE_FILE)

    return save


def execute(cfg: DictConfig, out_dir: Path) -> dict:
    """:func:`run` with the command's error handling: a bad configuration, a diverged model or an interruption ends
    with one message (``SystemExit``) that says what to change, never a traceback."""
    if "env" not in cfg:
        sys.exit(
            "No environment selected. Choose one with +env=NAME, e.g. `python -m llearn_torchrl.train +env=arm2dof`. "
            f"Available envs: {', '.join(sorted(ENVS))}."
        )
    try:
        return run(cfg, out_dir)
    except FloatingPointError as err:  # a NaN loss or a diverged model: stop, keep the last good state
        last = out_dir / STATE_FILE
        kept = f" The last good state is {last} (resume=true continues from it)." if last.exists() else ""
        sys.exit(f"Training stopped: {err}{kept}")
    except (ValueError, FileNotFoundError) as err:
        sys.exit(f"Invalid configuration: {err}")
    except KeyboardInterrupt:
        sys.exit(f"Interrupted. Continue with the same overrides plus: resume=true hydra.run.dir={out_dir}")


@hydra.main(config_path="configs", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> dict | float:
    result = execute(cfg, Path(HydraConfig.get().runtime.output_dir))
    print(json.dumps({k: v for k, v in result.items() if not isinstance(v, dict)}))
    if cfg.get("objective") is not None:  # a sweep's score (configs/sweep/): one float of eval.json, e.g. validation.rmse
        value = OmegaConf.select(OmegaConf.create(result), cfg.objective)
        if value is None:
            raise ValueError(f"objective: eval.json has no {cfg.objective!r} (e.g. validation.rmse), expected a number.")
        return float(value)
    return result


if __name__ == "__main__":
    main()
