"""Algorithm 1 of the paper (L-Learning) as a training loop over TorchRL components."""
from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable
from contextlib import contextmanager
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.data import ReplayBuffer
from torchrl.envs import EnvBase
from tqdm.auto import tqdm

from llearn_torchrl.evaluation import SuiteResult, evaluate_suite
from llearn_torchrl.modules.controller import LyapunovController
from llearn_torchrl.objectives.delan_loss import DeLaNLoss
from llearn_torchrl.trainers.factories import load_replay_buffer_state, replay_buffer_state
from llearn_torchrl.trainers.identification import INERTIA_FITS, POTENTIAL_UNITS, estimate_scales, potential_unit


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


SELECT_BY = ("rmse", "itae", "last")
#: how each round's fit starts (``refit``): from the last round's weights on one learning-rate schedule over the run
#: (``continue``, Algorithm 1), from them with the schedule started again (``restart``), or from the initial weights
#: with a fresh optimiser and schedule (``reset``: every round fits all the data so far from scratch)
REFIT = ("continue", "restart", "reset", "fallback")
#: the refits whose every round runs a schedule of its own (built over a round's most updates); the others run one
#: schedule over the run
AFRESH = ("restart", "reset")


class LLearningTrainer:
    """Collect with the noisy controller, fit DeLaN on the replay buffer, rebuild and test the controller (Alg. 1).

    Optionally first an identification phase (``identification``): open-loop excitation transitions (counted,
    stored) from which the DeLaN's energy unit and the loss's force scale are set (``calibrate``), followed by one
    round of updates. Then each iteration ``k``: the collector yields ``frames_per_batch`` control steps gathered by
    the controller ``c_{k-1}`` plus the annealed noise (lines 3-6); diverged transitions, and those of episodes ended
    at the env's tracking-error bound, are dropped and counted, the rest go to the replay buffer (line 7);
    ``updates_per_iteration`` gradient steps on :class:`DeLaNLoss` follow (lines 8-11); ``gain_rule`` re-derives the
    gains from the updated model; the controller, which reads the model directly, is
    ``c_k`` (lines 12-13) and is tested on the validation references (line 14: the ``E_k`` test). The best
    (model, gains) so far by ``select_by`` is kept; training stops early once the validation RMSE is below
    ``e_min`` (line 15).

    The validation rollouts are plant steps: they count in ``samples``. By default their transitions stay out of the
    replay buffer (Algorithm 1 does not add the ``E_k`` test's rollout to ``M``), so the model is chosen on
    references it was not fitted on; ``store_validation=True`` fits on them too. Whatever is passed as
    ``validation_env`` is used for model selection, so it must not be the reference you score on.

    Args:
        collector: a TorchRL collector running ``controller`` followed by the exploration noise (``None`` when a
            resumed run has nothing left to collect).
        loss_module: the :class:`DeLaNLoss` of ``controller.model``.
        optimizer: optimiser over the model's parameters.
        replay_buffer: a TensorDict replay buffer with its sampling ``batch_size`` set.
        controller: the :class:`LyapunovController` whose model is being learned.
        validation_env: the references of the ``E_k`` test: a tracking env whose systems follow a
            :class:`~llearn_torchrl.envs.TrajectoryStack` (or one reference), scored with
            :func:`~llearn_torchrl.evaluation.evaluate_suite`.
        updates_per_iteration: gradient steps after each collection.
        e_min: early-stop threshold on the validation RMSE (``E_min`` of Algorithm 1); ``0`` never stops early.
        grad_clip: max gradient norm, or ``None``.
        logger: a TorchRL logger (``log_scalar(name, value, step)``) or ``None``.
        progress: show a progress bar.
        on_iteration: called as ``on_iteration(trainer, record)`` after each iteration (checkpointing, custom logs).
        noise: the exploration module inside the collector's policy; its schedule is saved by :meth:`state_dict`.
        lr_scheduler: stepped after every gradient step (e.g. :func:`~llearn_torchrl.trainers.make_lr_scheduler`).
        select_by: ``"rmse"`` or ``"itae"`` (mean over the validation references; lower is better) or ``"last"``
            (keep the final model).
        store_validation: also put the validation transitions into the replay buffer (``summary["validation_fitted"]``).
        gain_rule: ``gain_rule(model) -> {"Lambda", "H", "A"}`` (e.g. :func:`~llearn_torchrl.modules.lyapunov_gains`
            with the control period and the configurations to size them at bound), applied to the controller after
            every update round.
        identification: a zero-argument callable returning the identification transitions (e.g. a partial of
            :func:`~llearn_torchrl.trainers.excite`), run once before iteration 1.
        calibrate: set ``model.energy_scale`` and the loss's ``force_scale`` from the identification data
            (:func:`~llearn_torchrl.trainers.estimate_scales`).
        potential_unit: with ``calibrate``, ``model.potential_scale`` from the same data
            (:func:`~llearn_torchrl.trainers.identification.potential_unit`): ``"energy"`` (the paper's one unit) or
            ``"force"``.
        inertia_fit: with ``calibrate``, how the constant inertia behind ``energy_scale`` is fitted
            (:func:`~llearn_torchrl.trainers.estimate_scales`): ``"forward"`` (force on acceleration) or
            ``"inverse"`` (acceleration on force, unbiased under open-loop excitation).
        inertia_prior: with ``calibrate``, also start the DeLaN's mass matrix from a fitted constant inertia
            (``DeLaN.inertia_prior``), where it is positive definite (``scales["inertia_prior_set"]`` says whether):
            ``True`` the fit of ``inertia_fit``, ``"forward"`` / ``"inverse"`` that fit whatever the unit's is
            (``scales["prior_matrix"]``); ``"auto"`` the inverse fit only where its inertia scale exceeds the
            forward fit's by more than ``inertia_prior_ratio`` (``scales["prior_ratio"]``): where little of the
            excitation's acceleration comes from the applied force, which attenuates the forward fit; ``None`` /
            ``False``: no prior.
        inertia_prior_ratio: ``inertia_prior="auto"``'s threshold on the inverse over the forward inertia scale.
        basis_min_share: with ``calibrate``, a DeLaN built with ``potential_basis="auto"`` keeps its basis only where
            the identification's gravity-like force is at least this share of the applied force on some coordinate
            (the largest of ``scales["potential_share"]``, :func:`~llearn_torchrl.trainers.estimate_scales`);
            below it the basis is dropped (``DeLaN.remove_basis``, ``scales["basis_removed"]``), so a plant with no
            potential (the tilt-compensated Crazyflie's attitude) is not fitted one from noise. ``None``: no check.
        transition_sink: called with every batch of plant transitions, time along the last dimension: the
            identification's, each collection's and each validation reference's (e.g.
            :class:`~llearn_torchrl.data.DatasetRecorder`'s ``add``, to log the run in the dataset format).
        noise_rule: ``noise_rule(model) -> I_0`` (e.g. :func:`~llearn_torchrl.modules.inertia_noise_scale` with the
            workspace and the actuator limits), written into ``noise.sigma_init`` after every update round, like the
            gains.
        fit_tolerance, max_update_chunks: fit to a tolerance rather than a fixed count. A round runs
            ``updates_per_iteration`` updates, then, while its force relative error over the last 10 updates (RMS
            force error / RMS force, as logged) is above ``fit_tolerance``, up to ``max_update_chunks - 1`` more
            chunks of as many updates at the learning rate the schedule had reached (the schedule is not stretched).
            ``None`` (the default): one chunk, a fixed count. ``summary["extra_update_chunks"]`` counts the extras.
        refit: how each round's fit starts (:data:`REFIT`): ``"continue"`` (the default, Algorithm 1: the last
            round's weights, one ``lr_scheduler`` over the run), ``"restart"`` (those weights, the schedule from its
            first step again) or ``"reset"`` (the initial weights, an optimiser with no moments and the schedule
            again: each round fits all the data so far from scratch). With either of the last two the schedule is a
            round's, built over its most updates (``updates_per_iteration x max_update_chunks``), and the extra
            chunks go on down it, so a round that stops early at ``fit_tolerance`` stops at a higher rate.
            ``"fallback"``: ``continue``, except that a round still short of ``fit_tolerance`` after its last chunk
            fits the buffer again from the initial weights, with an optimiser of its own and the schedule
            ``fresh_lr_scheduler(optimizer)`` over as many updates, and keeps whichever model has the lower force
            relative error on the same batches of the buffer (``summary["fallback_refits"]`` / ``["fallback_kept"]``
            count the rounds that refitted and those that kept the refit). The run's schedule then goes on where
            it was.
        fresh_lr_scheduler: ``fresh_lr_scheduler(optimizer) -> scheduler`` for ``refit="fallback"``'s refits (e.g. a
            partial of :func:`~llearn_torchrl.trainers.make_lr_scheduler` over a round's most updates); ``None``:
            a constant rate.
        keep_identification: whether the identification's transitions stay in the replay buffer for every round's
            fit (``True``, the default). ``False``: they fit the identification round only, and leave the buffer
            when the first closed-loop round's transitions arrive (``summary["identification_rows_dropped"]``).
            Open-loop excitation drives a chain far faster than any closed-loop round does (the 5-link arm's distal
            joints at 8-9 rad/s RMS, against about 1 rad/s in closed loop; docs/results.md, ``buffer-fit``). Their
            plant steps count in ``samples`` either way.
        final_fit_updates, final_lr_scheduler, final_lr: after the last collection, fit the selected model further on
            the whole buffer for ``final_fit_updates`` updates (``0``, the default: none), with no optimiser moments,
            at ``final_lr`` (``None``: the optimiser's initial rate) down ``final_lr_scheduler(optimizer)`` (``None``:
            constant). The refit model is validated like an iteration's (its rollouts count in ``samples``, and the
            CLI's budget holds them; a
            ``history`` record with ``final_fit: True``) and kept where it validates better
            (``summary["final_fit_kept"]``). A round's fit ends at ``fit_tolerance`` or on an annealed schedule; a
            long fit on a schedule of its own goes further (docs/results.md, ``term-swap-planar5-refit``).

    A run interrupted between iterations continues from :meth:`state_dict`: build the same components with a
    collector for the remaining frames, call :meth:`load_state_dict`, then :meth:`train`.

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
        ...     replay_buffer=make_replay_buffer(200, 32), controller=controller, validation_env=make_env(),
        ...     updates_per_iteration=2, progress=False)
        >>> summary = trainer.train()
        >>> summary["collected"], summary["validation_steps"], summary["samples"], summary["iterations"]
        (96, 48, 144, 2)
    """

    def __init__(
        self,
        *,
        collector,
        loss_module: DeLaNLoss,
        optimizer: torch.optim.Optimizer,
        replay_buffer: ReplayBuffer,
        controller: LyapunovController,
        validation_env: EnvBase,
        updates_per_iteration: int,
        e_min: float = 0.0,
        grad_clip: float | None = None,
        logger=None,
        progress: bool = True,
        on_iteration: Callable[[LLearningTrainer, dict], None] | None = None,
        noise: torch.nn.Module | None = None,
        lr_scheduler: torch.optim.lr_scheduler.LRScheduler | None = None,
        select_by: str = "rmse",
        store_validation: bool = False,
        gain_rule: Callable[[torch.nn.Module], dict] | None = None,
        identification: Callable[[], TensorDictBase] | None = None,
        calibrate: bool = False,
        potential_unit: str = "energy",
        inertia_fit: str = "forward",
        inertia_prior: bool | str | None = None,
        inertia_prior_ratio: float = 3.5,
        basis_min_share: float | None = None,
        transition_sink: Callable[[TensorDictBase], None] | None = None,
        noise_rule: Callable[[torch.nn.Module], float] | None = None,
        keep_identification: bool = True,
        final_fit_updates: int = 0,
        final_lr_scheduler: Callable[[torch.optim.Optimizer], Any] | None = None,
        final_lr: float | None = None,
        fit_tolerance: float | None = None,
        max_update_chunks: int = 1,
        refit: str = "continue",
        fresh_lr_scheduler: Callable[[torch.optim.Optimizer], Any] | None = None,
    ) -> None:
        if updates_per_iteration < 0:
            raise ValueError(f"updates_per_iteration: expected >= 0, got {updates_per_iteration}.")
        if select_by not in SELECT_BY:
            raise ValueError(f"select_by: expected one of {SELECT_BY}, got {select_by!r}.")
        if noise_rule is not None and noise is None:
            raise ValueError("noise_rule needs the exploration module it sizes: pass noise=...")
        if calibrate and identification is None:
            raise ValueError("calibrate=True needs the identification data: pass identification=...")
        if potential_unit not in POTENTIAL_UNITS:
            raise ValueError(f"potential_unit: expected one of {POTENTIAL_UNITS}, got {potential_unit!r}.")
        if inertia_fit not in INERTIA_FITS:
            raise ValueError(f"inertia_fit: expected one of {INERTIA_FITS}, got {inertia_fit!r}.")
        if inertia_prior is True:
            inertia_prior = inertia_fit
        if inertia_prior not in (None, False, "auto", *INERTIA_FITS):
            raise ValueError(f"inertia_prior: expected none, true, 'auto' or one of {INERTIA_FITS}, got "
                             f"{inertia_prior!r}.")
        if not inertia_prior_ratio > 0:
            raise ValueError(f"inertia_prior_ratio: expected a positive ratio of inertia scales, got "
                             f"{inertia_prior_ratio}.")
        self.inertia_fit, self.inertia_prior = inertia_fit, inertia_prior or None
        self.inertia_prior_ratio = float(inertia_prior_ratio)
        if basis_min_share is not None and not basis_min_share >= 0:
            raise ValueError(f"basis_min_share: expected a share >= 0 of the applied force or None, got "
                             f"{basis_min_share}.")
        self.basis_min_share = None if basis_min_share is None else float(basis_min_share)
        if fit_tolerance is not None and not fit_tolerance > 0:
            raise ValueError(f"fit_tolerance: expected a positive relative force error or None, got {fit_tolerance}.")
        if max_update_chunks < 1:
            raise ValueError(f"max_update_chunks: expected >= 1, got {max_update_chunks}.")
        if refit not in REFIT:
            raise ValueError(f"refit: expected one of {REFIT}, got {refit!r}.")
        self.collector, self.loss_module, self.optimizer = collector, loss_module, optimizer
        self.replay_buffer, self.controller, self.validation_env = replay_buffer, controller, validation_env
        self.updates_per_iteration, self.e_min, self.grad_clip = int(updates_per_iteration), float(e_min), grad_clip
        self.logger, self.progress, self.on_iteration, self.noise = logger, progress, on_iteration, noise
        self.lr_scheduler, self.select_by, self.store_validation = lr_scheduler, select_by, bool(store_validation)
        self.gain_rule, self.identification, self.calibrate = gain_rule, identification, bool(calibrate)
        self.transition_sink, self.noise_rule, self.potential_unit = transition_sink, noise_rule, potential_unit
        self.fit_tolerance = None if fit_tolerance is None else float(fit_tolerance)
        self.max_update_chunks = int(max_update_chunks)
        self.refit, self.fresh_lr_scheduler = refit, fresh_lr_scheduler
        self.fallback_refits = self.fallback_kept = 0
        self.keep_identification = bool(keep_identification)
        self.identification_rows = 0  # the identification's transitions in the buffer (its first rows)
        self.identification_rows_dropped = 0
        if int(final_fit_updates) < 0:
            raise ValueError(f"final_fit_updates: expected a count of updates >= 0, got {final_fit_updates}.")
        self.final_fit_updates, self.final_lr_scheduler = int(final_fit_updates), final_lr_scheduler
        self.final_lr = None if final_lr is None else float(final_lr)
        self.final_fit_done = self.final_fit_kept = False
        # the weights a reset round starts from (the buffers, e.g. the energy and potential units, are kept)
        self._initial = {k: v.detach().clone() for k, v in controller.model.named_parameters()}
        self.extra_update_chunks = 0
        self.timer = Timer()
        self.iteration = 0
        self.collected = 0
        self.validation_steps = 0
        self.identification_steps = 0
        self.updates = 0
        self.diverged_transitions = 0
        self.scales: dict | None = None
        self.excitation_sigma: list[float] | None = None  # set where the identification's excitation backed off
        self.best: dict = {"rmse": math.inf, "itae": math.inf, "iteration": 0, "samples": 0}
        self.best_state: dict | None = None
        self.history: list[dict] = []
        self._loss_keys = list(dict.fromkeys(loss_module.in_keys))

    @property
    def samples(self) -> int:
        """Plant steps so far: identification + collection + validation rollouts."""
        return self.identification_steps + self.collected + self.validation_steps

    @property
    def frames(self) -> int:
        """Collected frames (the collector's count; resumed collectors get ``total - frames``)."""
        return self.collected

    def state_dict(self) -> dict:
        """Everything needed to continue training: model, gains, optimiser, noise schedule, buffer, counters, RNG."""
        return {
            "model": self.controller.model.state_dict(), "gains": self.controller.gains(),
            "energy_scale": getattr(self.controller.model, "energy_scale", None),
            "potential_scale": getattr(self.controller.model, "potential_scale", None),
            "inertia_prior": getattr(self.controller.model, "inertia_prior", None),
            "potential_basis": getattr(self.controller.model, "potential_basis", None),
            "loss": self.loss_module.state_dict(), "optimizer": self.optimizer.state_dict(),
            "noise": None if self.noise is None else self.noise.state_dict(),
            "lr_scheduler": None if self.lr_scheduler is None else self.lr_scheduler.state_dict(),
            "replay_buffer": replay_buffer_state(self.replay_buffer), "iteration": self.iteration, "collected": self.collected,
            "validation_steps": self.validation_steps, "identification_steps": self.identification_steps,
            "updates": self.updates, "extra_update_chunks": self.extra_update_chunks,
            "fallback_refits": self.fallback_refits, "fallback_kept": self.fallback_kept,
            "identification_rows": self.identification_rows,
            "identification_rows_dropped": self.identification_rows_dropped,
            "final_fit_done": self.final_fit_done, "final_fit_kept": self.final_fit_kept,
            "diverged_transitions": self.diverged_transitions, "scales": self.scales,
            "excitation_sigma": self.excitation_sigma, "best": self.best, "best_state": self.best_state,
            "history": self.history, "timer": dict(self.timer.totals), "initial_weights": self._initial,
            "torch_rng": torch.get_rng_state(),
        }

    def load_state_dict(self, state: dict) -> None:
        model = self.controller.model
        if state["energy_scale"] is not None:
            model.energy_scale = state["energy_scale"]
        if state.get("potential_scale") is not None:
            model.potential_scale = state["potential_scale"]
        if state.get("inertia_prior") is not None:  # before the weights: a learned energy factor is at 0 then, as
            model.inertia_prior = state["inertia_prior"]  # it was when the identification set the prior
        if state.get("potential_basis", "kept") is None and hasattr(model, "remove_basis"):
            model.remove_basis()  # the identification dropped it (basis_min_share)
        model.load_state_dict(state["model"])
        if state.get("initial_weights") is not None:  # a resumed refit=reset run restarts from the run's own start
            self._initial = state["initial_weights"]
        self._set_gains(state["gains"])
        self.loss_module.load_state_dict(state["loss"])
        self.optimizer.load_state_dict(state["optimizer"])
        if self.noise is not None and state["noise"] is not None:
            self.noise.load_state_dict(state["noise"])
        if self.lr_scheduler is not None and state["lr_scheduler"] is not None:
            self.lr_scheduler.load_state_dict(state["lr_scheduler"])
        load_replay_buffer_state(self.replay_buffer, state["replay_buffer"])
        self.iteration, self.collected, self.updates = state["iteration"], state["collected"], state["updates"]
        self.validation_steps, self.identification_steps = state["validation_steps"], state["identification_steps"]
        self.diverged_transitions, self.scales, self.best = state["diverged_transitions"], state["scales"], state["best"]
        self.best_state, self.history = state["best_state"], state["history"]
        self.excitation_sigma = state.get("excitation_sigma")
        self.extra_update_chunks = state.get("extra_update_chunks", 0)
        self.fallback_refits, self.fallback_kept = state.get("fallback_refits", 0), state.get("fallback_kept", 0)
        self.identification_rows = state.get("identification_rows", 0)
        self.identification_rows_dropped = state.get("identification_rows_dropped", 0)
        self.final_fit_done, self.final_fit_kept = state.get("final_fit_done", False), state.get("final_fit_kept", False)
        self.timer.totals = dict(state["timer"])
        torch.set_rng_state(state["torch_rng"])

    def _set_gains(self, gains: dict) -> None:
        self.controller.set_gains(Lambda=gains["Lambda"], H=gains["H"],
                                  A=gains.get("A") if self.controller.use_integral else None)

    def _store(self, data: TensorDictBase) -> int:
        data = data.reshape(-1)
        diverged = data["next", "terminated"].reshape(-1)
        if diverged.any():
            data = data[~diverged]
        if data.batch_size.numel():  # (a TensorDict's numel() is at least 1)
            self.replay_buffer.extend(data.select(*self._loss_keys))
        return int(diverged.sum())

    def _drop_identification(self) -> None:
        """``keep_identification=False``: the buffer without its first ``identification_rows`` (the excitation's)."""
        filled = len(self.replay_buffer)
        if filled < self.replay_buffer.storage.max_size:  # (a buffer that wrapped wrote over them already)
            kept = self.replay_buffer.storage[self.identification_rows:filled].clone()
            self.replay_buffer.empty()
            self.replay_buffer.extend(kept)
            self.identification_rows_dropped = self.identification_rows
        self.identification_rows = 0

    def _start_round(self) -> None:
        """Where ``refit`` asks for it, start the round's fit afresh: the schedule from its first step, and with
        ``reset`` the initial weights and an optimiser with no moments."""
        if self.refit not in AFRESH:
            return
        if self.refit == "reset":
            with torch.no_grad():
                for name, value in self.controller.model.named_parameters():
                    value.copy_(self._initial[name])
            self.optimizer.state.clear()
        if self.lr_scheduler is not None and self.updates:  # before the first update the schedule is at its start
            self.lr_scheduler.last_epoch = -1
            self.lr_scheduler.step()  # back to step 0's rate (the warm-up's first)

    def _update(self) -> dict[str, float]:
        self._start_round()
        # extra chunks hold the rate the run's schedule reached; a round that starts afresh has a schedule of its own,
        # over all its chunks, and goes on down it
        losses, rmses, relative = self._fit(self.lr_scheduler, extras_step=self.refit in AFRESH)
        if self.refit == "fallback" and self._fit_short(relative):
            refitted = self._fallback()
            if refitted is not None:
                losses, rmses, relative = refitted
        if self.gain_rule is not None:
            self._set_gains(self.gain_rule(self.controller.model))
        if self.noise_rule is not None:
            self.noise.sigma_init.copy_(torch.as_tensor(self.noise_rule(self.controller.model)))
        return self._fit_log(losses, rmses, relative)

    @staticmethod
    def _fit_log(losses: list, rmses: list, relative: list) -> dict[str, float]:
        """A fit's figures: its mean loss, and its force errors over the last 10 updates."""
        if not losses:
            return {}
        return {"loss": float(torch.stack(losses).mean()), "force_rmse": float(torch.stack(rmses)[-10:].mean()),
                "force_relative_error": float(torch.stack(relative)[-10:].mean())}

    def _select(self, metrics: dict) -> bool:
        """Keep the controller's model and gains as the best where ``metrics`` (a validation's) beat the best's."""
        if self.select_by != "last" and not metrics[self.select_by] < self.best[self.select_by]:
            return False
        self.best = {**metrics, "iteration": self.iteration, "samples": self.samples}
        self.best_state = {"model": copy.deepcopy(self.controller.model.state_dict()), "gains": self.controller.gains()}
        return True

    def _fit(self, scheduler, *, extras_step: bool) -> tuple[list, list, list]:
        """One round's updates: a chunk of ``updates_per_iteration``, then extra chunks while the fit is short of
        ``fit_tolerance`` (up to ``max_update_chunks`` in all); ``scheduler`` steps through the first chunk, and
        through the extras too where ``extras_step``."""
        losses, rmses, relative = [], [], []
        for chunk in range(self.max_update_chunks):
            if chunk:
                if not self._fit_short(relative):
                    break
                self.extra_update_chunks += 1
            for _ in range(self.updates_per_iteration):
                self._step(scheduler if not chunk or extras_step else None, losses, rmses, relative)
        return losses, rmses, relative

    def _step(self, scheduler, losses: list, rmses: list, relative: list) -> None:
        """One update on a replay batch (``scheduler`` stepped after it where given); its figures appended."""
        out = self.loss_module(self.replay_buffer.sample())
        loss = out["loss_delan"]
        if not torch.isfinite(loss):
            raise FloatingPointError(
                f"DeLaN loss became {float(loss.detach())} at iteration {self.iteration}; training stopped. "
                "The best model so far is kept; lower the learning rate or enable grad_clip."
            )
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.grad_clip is not None:
            torch.nn.utils.clip_grad_norm_(self.loss_module.parameters(), self.grad_clip)
        self.optimizer.step()
        self.updates += 1
        if scheduler is not None:
            scheduler.step()
        losses.append(loss.detach())
        rmses.append(out["force_rmse"])
        relative.append(out["force_relative_error"])

    def _final_fit(self) -> None:
        """``final_fit_updates``: the selected model fitted further on the whole buffer, validated, kept if better."""
        if self.best_state is not None:
            self.controller.model.load_state_dict(self.best_state["model"])
            self._set_gains(self.best_state["gains"])
        self.optimizer.state.clear()
        for group in self.optimizer.param_groups:  # (a schedule starts from initial_lr, where the run's left one)
            group["lr"] = group["initial_lr"] = (self.final_lr if self.final_lr is not None
                                                 else group.get("initial_lr", group["lr"]))
        scheduler = None if self.final_lr_scheduler is None else self.final_lr_scheduler(self.optimizer)
        losses, rmses, relative = [], [], []
        with self.timer("train"):
            try:
                for _ in range(self.final_fit_updates):
                    self._step(scheduler, losses, rmses, relative)
            except FloatingPointError:  # a final fit that blows up is not kept: the selected model stands
                self.final_fit_done = True
                return
            if self.gain_rule is not None:
                self._set_gains(self.gain_rule(self.controller.model))
        with self.timer("eval"):
            result = self._validate()
        metrics = {"rmse": result.mean("rmse"), "itae": result.mean("itae")}
        record = {"iteration": self.iteration, "final_fit": True, "samples": self.samples, "collected": self.collected,
                  "diverged": 0, **self._fit_log(losses, rmses, relative), **metrics}
        self.history.append(record)
        self.final_fit_done = True
        self.final_fit_kept = self._select(metrics)
        self._log(record)
        if self.on_iteration is not None:
            self.on_iteration(self, record)

    def _fallback(self) -> tuple[list, list, list] | None:
        """``refit="fallback"``: the continued fit fell short, so fit the buffer again from the initial weights
        (an optimiser with no moments, the fresh schedule over the round's most updates) and keep the model with the
        lower force relative error on the same batches of the buffer. Returns the refit's figures when it is kept."""
        model = self.controller.model
        continued = {k: v.detach().clone() for k, v in model.state_dict().items()}
        optimizer_state = copy.deepcopy(self.optimizer.state_dict())
        rates = [group["lr"] for group in self.optimizer.param_groups]
        batches = [self.replay_buffer.sample() for _ in range(8)]  # the one yardstick of both fits
        before = self._relative_error(batches)
        with torch.no_grad():
            for name, value in model.named_parameters():
                value.copy_(self._initial[name])
        self.optimizer.state.clear()
        for group, rate in zip(self.optimizer.param_groups, rates):
            group["lr"] = group.get("initial_lr", rate)
        fresh = None if self.fresh_lr_scheduler is None else self.fresh_lr_scheduler(self.optimizer)
        extra = self.extra_update_chunks
        try:
            figures = self._fit(fresh, extras_step=True)
            kept = self._relative_error(batches) < before
        except FloatingPointError:  # a refit that blows up is a refit not kept: the run goes on with its own fit
            figures, kept = None, False
        self.extra_update_chunks = extra  # the refit's chunks are its own, counted as one fallback round
        self.fallback_refits += 1
        if kept:
            self.fallback_kept += 1
        else:
            model.load_state_dict(continued)
            self.optimizer.load_state_dict(optimizer_state)
        # the run's schedule goes on where it was: the refit stepped a schedule of its own, so only the rate is back
        for group, rate in zip(self.optimizer.param_groups, rates):
            group["lr"] = rate
        return figures if kept else None

    def _relative_error(self, batches: list) -> float:
        """The force relative error (RMS force error / RMS force) over ``batches``, averaged (not under no_grad:
        the loss differentiates the Lagrangian to get its forces)."""
        return float(torch.stack([self.loss_module(batch)["force_relative_error"].detach() for batch in batches]).mean())

    def _fit_short(self, relative: list[torch.Tensor]) -> bool:
        """Whether the round's fit is still short of ``fit_tolerance``: its force relative error over the last 10
        updates (the figure the round reports) is above it."""
        return (self.fit_tolerance is not None and bool(relative)
                and float(torch.stack(relative)[-10:].mean()) > self.fit_tolerance)

    def _identify(self) -> None:
        """The identification phase: excite, store, calibrate the scales, one round of updates (and gains)."""
        with self.timer("collect"):
            data = self.identification()
        self._sink(data)
        data = data.reshape(-1)
        self.identification_steps += data.batch_size.numel()
        stored = len(self.replay_buffer)
        self.diverged_transitions += self._store(data)
        self.identification_rows = len(self.replay_buffer) - stored
        if self.calibrate:
            kept = data[~data["next", "terminated"].reshape(-1)]
            n_kept, n_all = kept.batch_size.numel(), data.batch_size.numel()
            if n_kept < 4 * self.controller.n_dof:
                raise FloatingPointError(
                    f"the identification phase kept {n_kept} of {n_all} transitions (the rest diverged or "
                    "lost track): open-loop excitation cannot identify this plant (too strong for its lightest joint, "
                    "or the plant falls without feedback). Lower algo.noise_fraction (the share of the actuator limits "
                    "it excites with), or set env.inertia_scale and env.force_scale to skip it."
                )
            q, qdot, qddot, u = self.loss_module.samples(kept)
            angular = getattr(self.controller.model, "angular", None)
            self.scales = estimate_scales(q, qdot, qddot, u, angular, self.inertia_fit)
            self.controller.model.energy_scale = self.scales["inertia_scale"]
            if self.inertia_prior is not None:
                fits = {self.inertia_fit: self.scales}
                for fit in INERTIA_FITS if self.inertia_prior == "auto" else (self.inertia_prior,):
                    if fit not in fits:
                        fits[fit] = estimate_scales(q, qdot, qddot, u, angular, fit)
                wanted = True
                if self.inertia_prior == "auto":
                    ratio = fits["inverse"]["inertia_scale"] / fits["forward"]["inertia_scale"]
                    self.scales["prior_ratio"] = ratio
                    wanted = ratio > self.inertia_prior_ratio
                prior = fits["inverse" if self.inertia_prior == "auto" else self.inertia_prior]["inertia_matrix"]
                self.scales["prior_matrix"], self.scales["prior_fit"] = prior, self.inertia_prior
                self.scales["inertia_prior_set"] = wanted and self._set_prior(prior)
            model = self.controller.model
            if (self.basis_min_share is not None and getattr(model, "basis_auto", False)
                    and model.potential_basis is not None):
                removed = max(self.scales["potential_share"]) < self.basis_min_share
                if removed:
                    model.remove_basis()
                self.scales["basis_removed"] = removed
            self.scales["potential_scale"] = potential_unit(self.scales, self.potential_unit)
            self.controller.model.potential_scale = self.scales["potential_scale"]
            self.loss_module.force_scale.copy_(torch.as_tensor(self.scales["force_scale"]))
        self._noise_from_excitation(data)
        with self.timer("train"):
            self._update()
            if self.collector is not None:
                self.collector.update_policy_weights_()

    def _set_prior(self, M) -> bool:
        """``model.inertia_prior = M`` where the model takes it (a fit that is not positive definite leaves the
        model as it was); whether it did."""
        try:
            self.controller.model.inertia_prior = M
        except ValueError:
            return False
        return True

    def _noise_from_excitation(self, data: TensorDictBase) -> None:
        """Where the excitation backed off (:func:`~llearn_torchrl.trainers.identification.excite`), the limits
        misjudged the plant: the collection's force noise ``I_0`` is capped per coordinate at the std the excitation
        ended with (an inertia-shaped noise, whose ``I_0`` is an acceleration from the model, is left alone; where
        the excitation ended is recorded either way, ``excitation_sigma``)."""
        if self.noise is None or "excitation_sigma" not in data.keys():
            return
        used = data["excitation_sigma"].reshape(-1, self.controller.n_dof)
        first, last = used[0], used.amin(0)
        if (last < first).any():
            self.excitation_sigma = last.tolist()
            if self.noise.inertia is not None:
                return
            capped = torch.minimum(self.noise.sigma_init, last.to(self.noise.sigma_init))
            if capped.shape == self.noise.sigma_init.shape:
                self.noise.sigma_init.copy_(capped)  # in place: the collector's workers receive it with the weights
            else:  # a scalar I_0 becomes one per coordinate (in this process; train.py passes one per coordinate)
                self.noise.sigma_init = capped

    def _sink(self, data: TensorDictBase) -> None:
        if self.transition_sink is not None:
            self.transition_sink(data)

    def _validate(self) -> SuiteResult:
        result = evaluate_suite(self.validation_env, self.controller)
        self.validation_steps += result.plant_steps
        for i, steps in enumerate(m["steps"] for m in result.metrics.values()):
            if steps:
                self._sink(result.rollout[i : i + 1, :steps])
        if self.store_validation:
            self._store(result.transitions())
        return result

    def train(self) -> dict:
        """Run Algorithm 1 until the collector's budget is spent or ``E_min`` is reached; returns the summary."""
        if self.identification is not None and self.identification_steps == 0 and self.iteration == 0:
            self._identify()
        if self.collector is None:
            return self.summary()
        total = getattr(self.collector, "total_frames", None)
        total = None if total is None or total < 0 else total + self.collected
        bar = tqdm(total=total, initial=self.collected, disable=not self.progress, desc="L-Learning", unit="frames")
        threads = torch.get_num_threads()
        iterator = iter(self.collector)
        while True:
            with self.timer("collect"):
                data = next(iterator, None)
            if data is None:
                break
            self.iteration += 1
            self.collected += data.numel()
            self._sink(data)
            if self.noise is not None:  # worker processes share this counter: make it exact at each batch boundary
                self.noise.frames.fill_(self.collected)
            diverged = self._store(data)
            self.diverged_transitions += diverged
            if not self.keep_identification and self.identification_rows:
                self._drop_identification()
            with self.timer("train"):
                train_log = self._update()
                self.collector.update_policy_weights_()
            with self.timer("eval"):
                result = self._validate()
            metrics = {"rmse": result.mean("rmse"), "itae": result.mean("itae")}
            record = {"iteration": self.iteration, "samples": self.samples, "collected": self.collected,
                      "diverged": diverged, **train_log, **metrics}
            self.history.append(record)
            self._select(metrics)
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
        # a multiprocess collector adds its worker count to this process's threads when it shuts down (TorchRL):
        # whatever runs next (the ablations' fit, the scoring) keeps the thread count the caller chose
        torch.set_num_threads(threads)
        if self.final_fit_updates and not self.final_fit_done and self.history:
            self._final_fit()
        if self.history and not any(math.isfinite(r["rmse"]) for r in self.history):
            raise FloatingPointError(
                f"every validation rollout diverged ({self.iteration} iterations, {self.samples} plant steps): no model "
                "tracked the validation references. Lower the feedback (algo.gains.sliding_rate, lambda_rate), the "
                "exploration (algo.noise_fraction), or give the training references a smaller workspace."
            )
        return self.summary()

    def summary(self) -> dict:
        """Load the best model (and its gains) into the controller and return the figures of the run so far."""
        if self.best_state is not None:
            self.controller.model.load_state_dict(self.best_state["model"])
            self._set_gains(self.best_state["gains"])
        times = self.timer.totals
        return {
            **self.best, "samples": self.samples, "collected": self.collected, "validation_steps": self.validation_steps,
            "identification_steps": self.identification_steps, "diverged_transitions": self.diverged_transitions,
            "transitions_stored": len(self.replay_buffer), "validation_fitted": self.store_validation,
            "iterations": self.iteration, "updates": self.updates, "refit": self.refit,
            "extra_update_chunks": self.extra_update_chunks, "fallback_refits": self.fallback_refits,
            "fallback_kept": self.fallback_kept, "selected_iteration": self.best["iteration"],
            "identification_rows_dropped": self.identification_rows_dropped,
            "final_fit_updates": self.final_fit_updates if self.final_fit_done else 0,
            "final_fit_kept": self.final_fit_kept,
            # the loss's torch.compile setting at the end (False after a compile failure fell back to eager)
            "loss_compile": getattr(self.loss_module, "compile", False),
            # issue 8's "no runaway": the mean validation RMSE of every iteration (inf where a rollout diverged)
            "validation_history": [float(h["rmse"]) for h in self.history],
            "train_time_s": times.get("collect", 0.0) + times.get("train", 0.0),
            "time_collect_s": times.get("collect", 0.0), "time_update_s": times.get("train", 0.0),
            "time_eval_s": times.get("eval", 0.0), **({"scales": self.scales} if self.scales else {}),
            **({"excitation_sigma": self.excitation_sigma} if self.excitation_sigma else {}),
        }

    def _log(self, record: dict) -> None:
        if self.logger is None:
            return
        step = record["samples"]
        for name in ("loss", "force_rmse", "force_relative_error"):
            if name in record:
                self.logger.log_scalar(f"train/{name}", record[name], step=step)
        for name in ("rmse", "itae"):
            if math.isfinite(record[name]):
                self.logger.log_scalar(f"eval/{name}", record[name], step=step)
        self.logger.log_scalar("train/diverged", record["diverged"], step=step)
        for name, value in self.timer.totals.items():
            self.logger.log_scalar(f"time/{name}", value, step=step)
