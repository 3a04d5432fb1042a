"""Algorithm 1 of the paper (L-Learning) as a training loop over TorchRL components."""
from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable
from contextlib import contextmanager

import torch
from tensordict import TensorDictBase
from torchrl.data import ReplayBuffer
from torchrl.envs import EnvBase
from tqdm.auto import tqdm

from llearn_torchrl.evaluation import evaluate_tracking
from llearn_torchrl.modules.controller import LyapunovController
from llearn_torchrl.objectives.delan_loss import DeLaNLoss


class Timer:
    """Accumulates wall time per phase: ``with timer("collect"): ...``.

    Examples:
        >>> timer = Timer()
        >>> with timer("collect"):
        ...     pass
        >>> list(timer.totals)
        ['collect']
    """

    def __init__(self) -> None:
        self.totals: dict[str, float] = {}

    @contextmanager
    def __call__(self, name: str):
        start = time.perf_counter()
        try:
            yield
        finally:
            self.totals[name] = self.totals.get(name, 0.0) + time.perf_counter() - start


class LLearningTrainer:
    """Collect with the noisy controller, fit DeLaN on the replay buffer, rebuild and test the controller (Alg. 1).

    Each iteration ``k``: the collector yields ``frames_per_batch`` control steps gathered by the controller
    ``c_{k-1}`` plus the annealed noise (lines 3-6); diverged transitions are dropped and counted, the rest go to the
    replay buffer (line 7); ``updates_per_iteration`` gradient steps on :class:`DeLaNLoss` follow (lines 8-11); the
    controller, which reads the model directly, is ``c_k`` (lines 12-13) and is tested on the deterministic tracking
    task (line 14). The best model so far is kept; training stops early once the tracking RMSE is below ``e_min``
    (line 15).

    Args:
        collector: a TorchRL collector running ``controller`` followed by the exploration noise.
        loss_module: the :class:`DeLaNLoss` of ``controller.model``.
        optimizer: optimiser over the model's parameters.
        replay_buffer: a TensorDict replay buffer with its sampling ``batch_size`` set.
        controller: the :class:`LyapunovController` whose model is being learned.
        eval_env: a batch-1 environment, wrapped for the controller's state, for the tracking test.
        updates_per_iteration: gradient steps after each collection.
        e_min: early-stop threshold on the tracking RMSE (``E_min`` of Algorithm 1); ``0`` never stops early.
        grad_clip: max gradient norm, or ``None``.
        logger: a TorchRL logger (``log_scalar(name, value, step)``) or ``None``.
        progress: show a progress bar.
        on_iteration: called as ``on_iteration(trainer, record)`` after each iteration (checkpointing, custom logs).
        noise: the exploration module inside the collector's policy; its schedule is saved by :meth:`state_dict`.
        lr_scheduler: stepped after every gradient step (e.g. :func:`~llearn_torchrl.trainers.make_lr_scheduler`).

    A run interrupted between iterations continues from :meth:`state_dict`: build the same components with a
    collector for the remaining frames (``total - trainer.frames``), call :meth:`load_state_dict`, then
    :meth:`train`.

    Examples:
        >>> from llearn_torchrl import (DeLaNLoss, RigidBodyTrackingEnv, SineTrajectory, TwoLinkArm, make_collector,
        ...     make_controller, make_model, make_noise, make_optimizer, make_replay_buffer)
        >>> ref = SineTrajectory(amplitude=0.3, frequency=1.0, duration=0.5, n_dof=2)
        >>> make_env = lambda b=(): RigidBodyTrackingEnv(TwoLinkArm(), ref, action_limit=30.0, batch_size=b)
        >>> model = make_model(2, hidden_sizes=(8,))
        >>> controller = make_controller(model, make_env(), Lambda=20.0, H=5.0)
        >>> env = make_env(4)
        >>> noise = make_noise(env, sigma_init=1.0, total_frames=96, frames_per_batch=48)
        >>> trainer = LLearningTrainer(
        ...     collector=make_collector(env, controller, noise, frames_per_batch=48, total_frames=96),
        ...     loss_module=DeLaNLoss(model, control_dt=1 / 48), optimizer=make_optimizer(model, lr=1e-3),
        ...     replay_buffer=make_replay_buffer(96, 32), controller=controller, eval_env=make_env(),
        ...     updates_per_iteration=2, progress=False)
        >>> summary = trainer.train()
        >>> summary["samples"], summary["iterations"]
        (96, 2)
    """

    def __init__(
        self,
        *,
        collector,
        loss_module: DeLaNLoss,
        optimizer: torch.optim.Optimizer,
        replay_buffer: ReplayBuffer,
        controller: LyapunovController,
        eval_env: EnvBase,
        updates_per_iteration: int,
        e_min: float = 0.0,
        grad_clip: float | None = None,
        logger=None,
        progress: bool = True,
        on_iteration: Callable[[LLearningTrainer, dict], None] | None = None,
        noise: torch.nn.Module | None = None,
        lr_scheduler: torch.optim.lr_scheduler.LRScheduler | None = None,
    ) -> None:
        if updates_per_iteration < 0:
            raise ValueError(f"updates_per_iteration: expected >= 0, got {updates_per_iteration}.")
        self.collector, self.loss_module, self.optimizer = collector, loss_module, optimizer
        self.replay_buffer, self.controller, self.eval_env = replay_buffer, controller, eval_env
        self.updates_per_iteration, self.e_min, self.grad_clip = int(updates_per_iteration), float(e_min), grad_clip
        self.logger, self.progress, self.on_iteration, self.noise = logger, progress, on_iteration, noise
        self.lr_scheduler = lr_scheduler
        self.timer = Timer()
        self.iteration = 0
        self.frames = 0
        self.updates = 0
        self.diverged_transitions = 0
        self.best: dict = {"rmse": math.inf, "itae": math.inf, "iteration": 0, "frames": 0}
        self.best_state: dict | None = None
        self.history: list[dict] = []
        self._loss_keys = list(dict.fromkeys(loss_module.in_keys))

    def state_dict(self) -> dict:
        """Everything needed to continue training: model, optimiser, noise schedule, buffer, counters, RNG."""
        return {
            "model": self.controller.model.state_dict(), "optimizer": self.optimizer.state_dict(),
            "noise": None if self.noise is None else self.noise.state_dict(),
            "lr_scheduler": None if self.lr_scheduler is None else self.lr_scheduler.state_dict(),
            "replay_buffer": self.replay_buffer.state_dict(), "iteration": self.iteration, "frames": self.frames,
            "updates": self.updates, "diverged_transitions": self.diverged_transitions, "best": self.best,
            "best_state": self.best_state,
            "history": self.history, "timer": dict(self.timer.totals), "torch_rng": torch.get_rng_state(),
        }

    def load_state_dict(self, state: dict) -> None:
        self.controller.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        if self.noise is not None and state["noise"] is not None:
            self.noise.load_state_dict(state["noise"])
        if self.lr_scheduler is not None and state["lr_scheduler"] is not None:
            self.lr_scheduler.load_state_dict(state["lr_scheduler"])
        self.replay_buffer.load_state_dict(state["replay_buffer"])
        self.iteration, self.frames, self.updates = state["iteration"], state["frames"], state["updates"]
        self.diverged_transitions, self.best = state["diverged_transitions"], state["best"]
        self.best_state, self.history = state["best_state"], state["history"]
        self.timer.totals = dict(state["timer"])
        torch.set_rng_state(state["torch_rng"])

    def _store(self, data: TensorDictBase) -> int:
        data = data.reshape(-1)
        diverged = data["next", "terminated"].reshape(-1)
        if diverged.any():
            data = data[~diverged]
        self.replay_buffer.extend(data.select(*self._loss_keys))
        return int(diverged.sum())

    def _update(self) -> dict[str, float]:
        losses, rmses = [], []
        for _ in range(self.updates_per_iteration):
            batch = self.replay_buffer.sample()
            out = self.loss_module(batch)
            loss = out["loss_delan"]
            if not torch.isfinite(loss):
                raise FloatingPointError(
                    f"DeLaN loss became {float(loss.detach())} at iteration {self.iteration}; training stopped. The best "
                    "model so far is kept; lower the learning rate or enable grad_clip."
                )
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if self.grad_clip is not None:
                torch.nn.utils.clip_grad_norm_(self.loss_module.parameters(), self.grad_clip)
            self.optimizer.step()
            self.updates += 1
            if self.lr_scheduler is not None:
                self.lr_scheduler.step()
            losses.append(loss.detach())
            rmses.append(out["force_rmse"])
        if not losses:
            return {}
        return {"loss": float(torch.stack(losses).mean()), "force_rmse": float(torch.stack(rmses)[-10:].mean())}

    def train(self) -> dict:
        """Run Algorithm 1 until the collector's budget is spent or ``E_min`` is reached; returns the summary."""
        total = getattr(self.collector, "total_frames", None)
        total = None if total is None or total < 0 else total + self.frames
        bar = tqdm(total=total, initial=self.frames, disable=not self.progress, desc="L-Learning", unit="frames")
        iterator = iter(self.collector)
        while True:
            with self.timer("collect"):
                data = next(iterator, None)
            if data is None:
                break
            self.iteration += 1
            self.frames += data.numel()
            if self.noise is not None:  # worker processes share this counter: make it exact at each batch boundary
                self.noise.frames.fill_(self.frames)
            diverged = self._store(data)
            self.diverged_transitions += diverged
            with self.timer("train"):
                train_log = self._update()
                self.collector.update_policy_weights_()
            with self.timer("eval"):
                metrics, _ = evaluate_tracking(self.eval_env, self.controller)
            record = {"iteration": self.iteration, "frames": self.frames, "diverged": diverged, **train_log, **metrics}
            self.history.append(record)
            if metrics["rmse"] < self.best["rmse"]:
                self.best = {**metrics, "iteration": self.iteration, "frames": self.frames}
                self.best_state = copy.deepcopy(self.controller.model.state_dict())
            self._log(record)
            bar.update(data.numel())
            bar.set_postfix(rmse=f"{metrics['rmse']:.4g}", best=f"{self.best['rmse']:.4g}",
                            loss=f"{train_log.get('loss', float('nan')):.3g}")
            if self.on_iteration is not None:
                self.on_iteration(self, record)
            if self.best["rmse"] < self.e_min:
                break
        bar.close()
        self.collector.shutdown()
        return self.summary()

    def summary(self) -> dict:
        """Load the best model into the controller and return the figures of the run so far."""
        if self.best_state is not None:
            self.controller.model.load_state_dict(self.best_state)
        times = self.timer.totals
        return {
            **self.best, "samples": self.frames, "diverged_transitions": self.diverged_transitions,
            "transitions_stored": len(self.replay_buffer), "iterations": self.iteration, "updates": self.updates,
            "train_time_s": times.get("collect", 0.0) + times.get("train", 0.0),
            "time_collect_s": times.get("collect", 0.0), "time_update_s": times.get("train", 0.0),
            "time_eval_s": times.get("eval", 0.0),
        }

    def _log(self, record: dict) -> None:
        if self.logger is None:
            return
        step = record["frames"]
        for name in ("loss", "force_rmse"):
            if name in record:
                self.logger.log_scalar(f"train/{name}", record[name], step=step)
        for name in ("rmse", "itae"):
            if math.isfinite(record[name]):
                self.logger.log_scalar(f"eval/{name}", record[name], step=step)
        self.logger.log_scalar("train/diverged", record["diverged"], step=step)
        for name, value in self.timer.totals.items():
            self.logger.log_scalar(f"time/{name}", value, step=step)
