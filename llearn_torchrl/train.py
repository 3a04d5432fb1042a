"""Hydra entry point: ``python -m llearn_torchrl.train +env=arm2dof [algo=llearn|oracle|pid|sac|td3|sb3_sac|sb3_td3]``.

Reads top to bottom: seed, environments, model and controller, collector, loss, buffer, optimiser, Algorithm 1,
then the deterministic evaluation and the run directory's outputs (``eval.json``, ``checkpoint.pt``,
``tracking.png``). Below this file everything takes plain arguments.
"""
from __future__ import annotations

import json
import sys
from functools import partial
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from llearn_torchrl.baselines import BASELINES
from llearn_torchrl.checkpoint import controller_state, save_atomic
from llearn_torchrl.envs.registry import ENVS, angular_coordinates, make_env, true_model
from llearn_torchrl.evaluation import evaluate_tracking
from llearn_torchrl.objectives.delan_loss import DeLaNLoss
from llearn_torchrl.plotting import plot_tracking
from llearn_torchrl.stability import stability_report
from llearn_torchrl.trainers.factories import (
    make_collector,
    make_controller,
    make_logger,
    make_lr_scheduler,
    make_model,
    make_noise,
    make_optimizer,
    make_replay_buffer,
)
from llearn_torchrl.trainers.llearn import LLearningTrainer


def _plain(node):
    return OmegaConf.to_container(node, resolve=True) if isinstance(node, DictConfig) else node


def run(cfg: DictConfig, out_dir: Path) -> dict:
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    env_name, trajectory = cfg.env.name, cfg.env.trajectory
    env_kwargs = _plain(cfg.env.kwargs) or {}
    controller_kwargs = _plain(cfg.controller)
    eval_env = make_env(env_name, trajectory, batch_size=(), **env_kwargs)
    eval_env.set_seed(cfg.seed)
    logger = make_logger(cfg.logger.type, out_dir, f"{env_name}-{trajectory}-{cfg.algo.name}",
                         **{k: v for k, v in _plain(cfg.logger).items() if k != "type"})
    if cfg.algo.name in BASELINES:
        return _run_baseline(cfg, out_dir, logger)
    model_kwargs = None
    if cfg.algo.name == "oracle":
        controller = make_controller(true_model(env_name, **env_kwargs), eval_env, **controller_kwargs)
        summary = {"samples": 0, "train_time_s": 0.0}
    else:
        algo = cfg.algo
        model_kwargs = {**_plain(algo.model), "angular": list(angular_coordinates(env_name)),
                         "energy_scale": cfg.env.inertia_scale}
        model = make_model(eval_env.n_dof, **model_kwargs)
        controller = make_controller(model, eval_env, **controller_kwargs)
        train_env, workers = _train_env(cfg, controller, env_kwargs)
        frames, per_batch = cfg.collector.total_frames, cfg.collector.frames_per_batch
        noise = make_noise(eval_env, sigma_init=_plain(cfg.noise.sigma_init), total_frames=frames,
                           frames_per_batch=per_batch)
        state = _resume_state(cfg, out_dir)
        done = 0 if state is None else state["frames"]
        collector = None
        if done < frames:  # a resumed run collects only what is left: no sample twice
            collector = make_collector(train_env, controller, noise, frames_per_batch=per_batch,
                                       total_frames=frames - done, num_workers=workers)
            collector.set_seed(cfg.seed)
        optimizer = make_optimizer(model, lr=algo.optim.lr, weight_decay=algo.optim.weight_decay)
        loss = DeLaNLoss(model, control_dt=eval_env.control_dt, force_scale=cfg.env.force_scale, **_plain(algo.loss))
        # train on the force actually applied (after actuator saturation), which every shipped env reports
        loss.set_keys(action=("next", "u_applied"))
        trainer = LLearningTrainer(
            collector=collector, loss_module=loss, replay_buffer=make_replay_buffer(algo.buffer_size, algo.batch_size),
            optimizer=optimizer, lr_scheduler=make_lr_scheduler(
                optimizer, total_updates=(frames // per_batch) * algo.updates_per_iteration,
                warmup_updates=algo.optim.warmup_updates, final_fraction=algo.optim.final_lr_fraction),
            controller=controller, eval_env=controller.wrap_env(eval_env),
            updates_per_iteration=algo.updates_per_iteration, e_min=algo.e_min, grad_clip=algo.optim.grad_clip,
            logger=logger, progress=cfg.progress, noise=noise, on_iteration=_checkpointer(cfg, out_dir),
        )
        if state is not None:
            trainer.load_state_dict(state)
        summary = trainer.train() if collector is not None else trainer.summary()
    metrics, rollout = evaluate_tracking(controller.wrap_env(eval_env), controller)
    _save_rollout(rollout, out_dir)
    result = {
        "env": env_name, "trajectory": trajectory, "algo": cfg.algo.name, "seed": int(cfg.seed),
        "samples": int(summary["samples"]), "rmse": metrics["rmse"], "itae": metrics["itae"],
        "train_time_s": float(summary["train_time_s"]),
        **{k: v for k, v in summary.items() if k.startswith("time_") or k in _SUMMARY_KEYS},
    }
    (out_dir / "eval.json").write_text(json.dumps(result, indent=2))
    (out_dir / "stability.json").write_text(json.dumps(stability_report(controller, rollout), indent=2))
    save_atomic(controller_state(controller, env=env_name, trajectory=trajectory, algo=cfg.algo.name,
                                 model_kwargs=model_kwargs, controller_kwargs=_controller_kwargs(controller),
                                 extra={"eval": result, "config": OmegaConf.to_container(cfg, resolve=True)}),
                out_dir / "checkpoint.pt")
    if cfg.plot:
        plot_tracking({cfg.algo.name: rollout}, out_dir / "tracking.png", names=eval_env.coordinate_names,
                      title=f"{env_name} / {trajectory}: RMSE {metrics['rmse']:.4g}, ITAE {metrics['itae']:.4g}")
    if logger is not None:
        for k in ("rmse", "itae"):
            logger.log_scalar(f"final/{k}", metrics[k], step=result["samples"])
    return result


def _run_baseline(cfg: DictConfig, out_dir: Path, logger) -> dict:
    """``algo=pid|sac|td3|sb3_sac|sb3_td3``: train through ``llearn_torchrl.baselines``, then the same outputs."""
    algo = _plain(cfg.algo)
    name, checkpoint_every = algo.pop("name"), algo.pop("checkpoint_every", 0)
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
    _save_rollout(rollout, out_dir)
    result = {"env": cfg.env.name, "trajectory": cfg.env.trajectory, "algo": name, "seed": int(cfg.seed),
              "samples": int(run_.summary["samples"]), "rmse": metrics["rmse"], "itae": metrics["itae"],
              "train_time_s": float(run_.summary["train_time_s"]), **run_.summary}
    (out_dir / "eval.json").write_text(json.dumps(result, indent=2))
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
    return result


def _train_env(cfg: DictConfig, controller, env_kwargs: dict):
    """The collection env: ``env.num_envs`` systems, batched in this process or split over ``env.num_workers``."""
    workers, systems = int(cfg.env.get("num_workers", 1)), int(cfg.env.num_envs)
    if workers < 1 or systems % workers:
        raise ValueError(f"env.num_envs ({systems}) must be a positive multiple of env.num_workers ({workers}).")
    build = partial(_wrapped_env, controller, cfg.env.name, cfg.env.trajectory, systems // workers, env_kwargs)
    return (build() if workers == 1 else build), workers


def _wrapped_env(controller, name: str, trajectory: str, systems: int, env_kwargs: dict):
    return controller.wrap_env(make_env(name, trajectory, batch_size=systems, **env_kwargs))


STATE_FILE = "state.pt"


def _save_rollout(rollout, out_dir: Path) -> None:
    """The evaluation's trajectory (``rollout.pt``), so several runs can be overlaid in one plot later."""
    keys = [("next", "q"), ("next", "q_ref"), ("next", "time")]
    torch.save(rollout.select(*keys).to_dict(), out_dir / "rollout.pt")
_SUMMARY_KEYS = ("diverged_transitions", "transitions_stored", "iterations", "iteration", "updates")


def _settings(group: dict) -> dict:
    """A config group less how often the run saves: a resumed run may save at another cadence."""
    return {k: v for k, v in group.items() if k != "checkpoint_every"}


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
    for key in ("env", "collector", "algo"):
        if _settings(saved[key]) != _settings(OmegaConf.to_container(cfg[key], resolve=True)):
            raise ValueError(f"resume: the run in {str(out_dir)!r} was started with a different {key!r} configuration.")
    return state["trainer"]


def _checkpointer(cfg: DictConfig, out_dir: Path):
    interval = int(cfg.checkpoint_interval)
    config = OmegaConf.to_container(cfg, resolve=True)

    def save(trainer: LLearningTrainer, record: dict) -> None:
        if interval > 0 and trainer.iteration % interval == 0:
            save_atomic({"config": config, "trainer": trainer.state_dict()}, out_dir / STATE_FILE)

    return save


def _controller_kwargs(controller) -> dict:
    return {
        "Lambda": controller.Lambda.tolist(), "H": controller.H.tolist(),
        "A": torch.linalg.inv(controller.A_inv).tolist() if controller.use_integral else None,
        "alpha": list(controller.alpha), "control_dt": controller.control_dt,
        "action_low": controller.action_low.tolist(), "action_high": controller.action_high.tolist(),
    }


@hydra.main(config_path="configs", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    if "env" not in cfg:
        sys.exit(
            "No environment selected. Choose one with +env=NAME, e.g. `python -m llearn_torchrl.train +env=arm2dof`. "
            f"Available envs: {', '.join(sorted(ENVS))}."
        )
    out_dir = Path(HydraConfig.get().runtime.output_dir)
    try:
        result = run(cfg, out_dir)
    except FloatingPointError as err:  # a NaN loss or a diverged model: stop, keep the last good state
        last = out_dir / STATE_FILE
        kept = f" The last good state is {last} (resume=true continues from it)." if last.exists() else ""
        sys.exit(f"Training stopped: {err}{kept}")
    except (ValueError, FileNotFoundError) as err:
        sys.exit(f"Invalid configuration: {err}")
    except KeyboardInterrupt:
        sys.exit(f"Interrupted. Continue with the same overrides plus: resume=true hydra.run.dir={out_dir}")
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
