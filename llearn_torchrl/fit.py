r"""Hydra entry point: ``python -m llearn_torchrl.fit data=PATH [test_episodes=[...]] [updates=...] [seed=...]``.

Fits DeLaN (eq. 9) offline to a robot's logs (``docs/data.md``) with the eq. (12) loss on measured or estimated
accelerations. Reads top to bottom: the dataset, its accelerations, the split by episode, the data's scales, the
model, the loss, Adam and the learning-rate schedule, the updates, then the test metrics and the run directory's
outputs (``fit.json``, ``fit.png``, ``model.pt``). Below :func:`main` everything takes plain arguments.
"""
from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import hydra
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from llearn_torchrl.checkpoint import save_atomic
from llearn_torchrl.data.dataset import RobotDataset, estimate_derivatives, load_dataset, split_episodes
from llearn_torchrl.models.delan import DeLaN
from llearn_torchrl.objectives.delan_loss import DeLaNLoss
from llearn_torchrl.trainers.factories import make_lr_scheduler, make_model, make_optimizer
from llearn_torchrl.trainers.identification import estimate_scales as identification_scales
from llearn_torchrl.trainers.identification import potential_unit as potential_unit_of

MODEL_FORMAT_VERSION = 1
MODEL_KIND = "delan_fit"


@dataclass
class FitResult:
    """What :func:`fit_model` returns.

    Attributes:
        model: the trained :class:`~llearn_torchrl.models.DeLaN` (in eval mode).
        model_kwargs: its constructor arguments (``DeLaN(n_dof, **model_kwargs)`` rebuilds it).
        metrics: the ``fit.json`` figures (see :func:`evaluate_model` and :func:`fit_model`).
        train, test: the two parts of the split, with the accelerations the fit used.
        history: ``{"update", "loss", "lr"}`` every ``log_every`` updates.
    """

    model: DeLaN
    model_kwargs: dict
    metrics: dict
    train: RobotDataset
    test: RobotDataset
    history: list = field(default_factory=list)


# ------------------------------------------------------------------ data
def prepare_accelerations(dataset: RobotDataset, acceleration: str = "auto", *, window: int = 9, polyorder: int = 4,
                          smooth_velocities: bool = False, time_tolerance: float = 0.01, trim: bool = False) -> RobotDataset:
    """The dataset with the ``qdot`` and ``qddot`` the fit trains on.

    ``acceleration="given"`` uses the logged ``qddot`` (an error if absent), ``"estimated"`` always runs
    :func:`~llearn_torchrl.data.estimate_derivatives` (Savitzky-Golay), ``"auto"`` the former when the log has
    ``qddot`` (and ``qdot``) and the latter otherwise.

    Examples:
        >>> from llearn_torchrl.data import arm_dataset
        >>> data = arm_dataset(episodes=2, samples=30)
        >>> prepare_accelerations(data.replace(qddot=None)).metadata["derivatives"]["window"]
        9
    """
    if acceleration not in ("auto", "given", "estimated"):
        raise ValueError(f"acceleration: expected 'auto', 'given' or 'estimated', got {acceleration!r}.")
    given = dataset.qddot is not None and dataset.qdot is not None and not smooth_velocities
    if acceleration == "given" and not given:
        missing = "qddot" if dataset.qddot is None else "qdot"
        raise ValueError(f"acceleration='given' but the dataset has no {missing!r} field; use 'estimated' or 'auto'.")
    if acceleration == "given" or (acceleration == "auto" and given):
        return dataset
    return estimate_derivatives(dataset, window=window, polyorder=polyorder, smooth_velocities=smooth_velocities,
                                time_tolerance=time_tolerance, trim=trim)


def estimate_scales(dataset: RobotDataset, angular: Sequence[bool] | None = None) -> dict:
    r"""The data's typical force per coordinate (``force_scale``) and typical inertia (``energy_scale``).

    The same least-squares fit as the training run's identification phase
    (:func:`llearn_torchrl.trainers.estimate_scales`): :math:`\tau \approx M \ddot q + b + K \dot q + P \phi(q)`,
    the geometric mean of the constant inertia's positive eigenvalues as ``energy_scale`` (gravity does not
    masquerade as inertia), the RMS of ``tau`` per coordinate as ``force_scale``. Only the order of magnitude
    matters: the networks then output numbers of order one.

    Examples:
        >>> from llearn_torchrl.data import arm_dataset
        >>> scales = estimate_scales(arm_dataset(episodes=4, samples=100))
        >>> 0.1 < scales["energy_scale"] < 3, len(scales["force_scale"])
        (True, 2)
    """
    if dataset.qddot is None or dataset.qdot is None:
        raise ValueError("estimate_scales: the dataset needs qdot and qddot (run estimate_derivatives first).")
    as_tensor = lambda x: torch.as_tensor(np.asarray(x), dtype=torch.float64)  # noqa: E731
    scales = identification_scales(as_tensor(dataset.q), as_tensor(dataset.qdot), as_tensor(dataset.qddot),
                                   as_tensor(dataset.tau), None if angular is None else torch.as_tensor(angular))
    return {"energy_scale": scales["inertia_scale"], "force_scale": scales["force_scale"]}


# ------------------------------------------------------------------ metrics
@torch.no_grad()
def predict(model: DeLaN, dataset: RobotDataset, batch: int = 8192) -> dict[str, np.ndarray]:
    r"""The model's force terms on the dataset: ``tau`` (eq. 11), ``inertial_force`` :math:`\hat D \ddot q`,
    ``coriolis_force`` :math:`\hat C \dot q`, ``gravity_force`` :math:`\hat G` and ``mass_matrix`` :math:`\hat D`.

    Examples:
        >>> from llearn_torchrl.data import arm_dataset
        >>> predict(DeLaN(2), arm_dataset(episodes=1, samples=10))["tau"].shape
        (10, 2)
    """
    if dataset.qdot is None or dataset.qddot is None:
        raise ValueError("predict: the dataset needs qdot and qddot (see prepare_accelerations).")
    dtype = next(model.parameters()).dtype
    out = {k: [] for k in ("tau", "inertial_force", "coriolis_force", "gravity_force", "mass_matrix")}
    for s in range(0, len(dataset), batch):
        q, qdot, qddot = (torch.as_tensor(x[s:s + batch], dtype=dtype) for x in (dataset.q, dataset.qdot, dataset.qddot))
        D, C, G = model.terms(q, qdot)
        inertial, coriolis = (D @ qddot.unsqueeze(-1)).squeeze(-1), (C @ qdot.unsqueeze(-1)).squeeze(-1)
        for k, v in zip(out, (inertial + coriolis + G, inertial, coriolis, G, D)):
            out[k].append(v.double().numpy())
    return {k: np.concatenate(v) for k, v in out.items()}


def evaluate_model(model: DeLaN, dataset: RobotDataset) -> dict[str, float]:
    r"""Mean over the samples of the squared error summed over coordinates, :math:`\frac1N \sum_i \lVert \hat x_i -
    x_i \rVert^2`, for the torque (``torque_mse``) and, where the dataset has the ground truth, each term of eq. (4)
    (``inertial_mse``, ``coriolis_mse``, ``gravity_mse``; ``mass_matrix_mse`` sums over the matrix entries).
    ``torque_mean_square`` (:math:`\frac1N \sum_i \lVert \tau_i \rVert^2`) gives the scale.

    Examples:
        >>> from llearn_torchrl.data import arm_dataset
        >>> sorted(evaluate_model(DeLaN(2), arm_dataset(episodes=1, samples=10)))
        ['coriolis_mse', 'gravity_mse', 'inertial_mse', 'mass_matrix_mse', 'torque_mean_square', 'torque_mse']
    """
    pred = predict(model, dataset)
    mse = lambda a, b: float(np.mean(np.sum((a - b).reshape(len(a), -1) ** 2, -1)))  # noqa: E731
    out = {"torque_mse": mse(pred["tau"], dataset.tau), "torque_mean_square": mse(dataset.tau, 0 * dataset.tau)}
    for k in ("inertial_force", "coriolis_force", "gravity_force", "mass_matrix"):
        if getattr(dataset, k) is not None:
            out[k.replace("_force", "") + "_mse"] = mse(pred[k], getattr(dataset, k))
    return out


# ------------------------------------------------------------------ the fit
def fit_model(
    dataset: RobotDataset,
    *,
    test_episodes: Sequence[int | str] | None = None,
    test_fraction: float = 0.2,
    seed: int = 0,
    updates: int = 5000,
    batch_size: int = 512,
    method: str = "structured",
    loss_function: str = "l2",
    acceleration: str = "auto",
    window: int = 9,
    polyorder: int = 4,
    smooth_velocities: bool = False,
    time_tolerance: float = 0.01,
    trim: bool = True,
    hidden_sizes: Sequence[int] = (64, 64),
    activation: str = "tanh",
    angular: bool | Sequence[bool] | None = None,
    epsilon: float = 1e-3,
    diagonal_shift: float = 1.0,
    diagonal_min: float = 0.1,
    energy_scale: float | None = None,
    learn_energy_scale: bool = False,
    potential_unit: str = "force",
    force_scale: float | Sequence[float] | None = None,
    lr: float = 3e-3,
    warmup_updates: int | None = None,
    final_lr_fraction: float = 0.01,
    weight_decay: float = 0.0,
    grad_clip: float | None = None,
    log_every: int = 100,
    progress: bool = False,
) -> FitResult:
    """Fit a :class:`~llearn_torchrl.models.DeLaN` to ``dataset`` by the eq. (12) loss; evaluate it on held-out episodes.

    Each update draws ``batch_size`` training samples uniformly (with replacement) and takes one Adam step on
    :class:`~llearn_torchrl.objectives.DeLaNLoss` with ``acceleration="simulator"``, i.e. on the samples'
    ``(q, qdot, qddot, tau)`` as they are (measured, or estimated by :func:`prepare_accelerations`). The learning
    rate follows :func:`~llearn_torchrl.trainers.factories.make_lr_scheduler` (linear warm-up, cosine decay).

    Args:
        dataset: the log.
        test_episodes, test_fraction, seed: the split (:func:`~llearn_torchrl.data.split_episodes`); ``seed`` also
            seeds the initial weights and the batches.
        updates, batch_size: number of Adam steps and samples per step.
        method: ``"structured"`` or ``"hessian"`` (the two derivative paths of DeLaN; same value, different cost).
        loss_function: ``"l2"`` (eq. 12) or ``"mse"``.
        acceleration, window, polyorder, smooth_velocities, time_tolerance, trim: where ``qddot`` comes from
            (:func:`prepare_accelerations`); with estimated derivatives ``trim`` drops each episode's first and last
            ``window // 2`` samples, whose off-centre estimates are the worst, from training and test alike.
        hidden_sizes, activation, epsilon, diagonal_shift, diagonal_min, learn_energy_scale: the model
            (:func:`make_model`).
        angular: which coordinates are angles; ``None`` takes ``metadata["angular"]`` or else all ``True``.
        energy_scale, force_scale: ``None`` estimates them from the training episodes (:func:`estimate_scales`).
        potential_unit: the DeLaN's potential unit, ``"force"`` (the geometric mean of ``force_scale``; the default,
            as ``algo.potential_unit`` online) or ``"energy"`` (eq. 9's one unit)
            (:func:`~llearn_torchrl.trainers.identification.potential_unit`).
        lr, warmup_updates, final_lr_fraction, weight_decay, grad_clip: the optimiser; ``warmup_updates=None`` is
            ``min(300, updates // 10)``.
        log_every: record the loss every this many updates (0 = never).
        progress: a progress bar on stderr.

    Returns:
        A :class:`FitResult`; its ``metrics`` hold :func:`evaluate_model` on the test episodes plus
        ``untrained_torque_mse`` (the initial model), ``train_torque_mse``, ``train_samples``, ``test_samples``,
        ``train_episodes``, ``test_episodes`` (names), ``updates``, ``wall_s`` (seconds of training), and the
        settings that shaped the fit.

    Examples:
        >>> from llearn_torchrl.data import arm_dataset
        >>> result = fit_model(arm_dataset(episodes=3, samples=50), test_episodes=[0], updates=20, batch_size=64)
        >>> result.metrics["train_samples"], result.metrics["test_samples"], result.metrics["test_episodes"]
        (100, 50, ['arm0'])
    """
    if updates < 1 or batch_size < 1:
        raise ValueError(f"fit: expected updates >= 1 and batch_size >= 1, got {updates}, {batch_size}.")
    if log_every < 0:
        raise ValueError(f"fit: log_every must be >= 0, got {log_every}.")
    torch.manual_seed(seed)
    data = prepare_accelerations(dataset, acceleration, window=window, polyorder=polyorder,
                                 smooth_velocities=smooth_velocities, time_tolerance=time_tolerance, trim=trim)
    train, test = split_episodes(data, test_episodes=test_episodes, test_fraction=test_fraction, seed=seed)

    n = data.n_dof
    if angular is None:
        angular = data.metadata.get("angular", True)
    angular = [bool(angular)] * n if isinstance(angular, bool) else [bool(a) for a in angular]
    scales = estimate_scales(train, angular)
    energy_scale = scales["energy_scale"] if energy_scale is None else float(energy_scale)
    force_scale = scales["force_scale"] if force_scale is None else force_scale
    force_scale = np.asarray(force_scale, dtype=np.float64).reshape(-1)
    if force_scale.size not in (1, n) or not (force_scale > 0).all():
        raise ValueError(f"fit: force_scale must be one positive number or {n} (one per coordinate), got {force_scale.tolist()}.")
    force_scale = [float(f) for f in np.broadcast_to(force_scale, (n,))]

    model_kwargs = {"hidden_sizes": [int(h) for h in hidden_sizes], "activation": activation, "angular": angular,
                    "epsilon": epsilon, "diagonal_shift": diagonal_shift, "diagonal_min": diagonal_min,
                    "energy_scale": energy_scale, "learn_energy_scale": bool(learn_energy_scale),
                    "potential_scale": potential_unit_of({"force_scale": force_scale}, potential_unit)}
    model = make_model(n, **model_kwargs)
    untrained = evaluate_model(model, test)["torque_mse"]

    # the dataset's own step as control_dt: unused with acceleration="simulator", which reads qddot as given
    control_dt = float(data.metadata.get("control_dt", 0.0))
    loss = DeLaNLoss(model, control_dt=control_dt if control_dt > 0 else 1.0, method=method, acceleration="simulator",
                     loss_function=loss_function, force_scale=torch.tensor(force_scale))
    loss.set_keys(action="tau", qddot="qddot")
    optimizer = make_optimizer(model, lr=lr, weight_decay=weight_decay)
    warmup = min(300, updates // 10) if warmup_updates is None else int(warmup_updates)
    scheduler = make_lr_scheduler(optimizer, total_updates=updates, warmup_updates=warmup,
                                  final_fraction=final_lr_fraction)

    samples = train.as_tensordict().select("q", "qdot", "qddot", "tau")
    generator = torch.Generator().manual_seed(seed)
    history = []
    model.train()
    start = time.perf_counter()
    for update in tqdm(range(1, updates + 1), disable=not progress, desc="fit", mininterval=1.0):
        batch = samples[torch.randint(len(samples), (batch_size,), generator=generator)]
        value = loss(batch)["loss_delan"]
        optimizer.zero_grad(set_to_none=True)
        value.backward()
        if grad_clip is not None:
            torch.nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
        optimizer.step()
        scheduler.step()
        if log_every and (update % log_every == 0 or update == updates):
            loss_value = float(value.detach())
            if not math.isfinite(loss_value):
                raise FloatingPointError(f"fit: the loss became {loss_value} at update {update}; lower lr or set grad_clip.")
            history.append({"update": update, "loss": loss_value, "lr": optimizer.param_groups[0]["lr"]})
    wall_s = time.perf_counter() - start
    model.eval()

    metrics = {
        **evaluate_model(model, test), "untrained_torque_mse": untrained,
        "train_torque_mse": evaluate_model(model, train)["torque_mse"],
        "train_samples": len(train), "test_samples": len(test),
        "train_episodes": [train.name_of(i) for i in train.episode_ids.tolist()],
        "test_episodes": [test.name_of(i) for i in test.episode_ids.tolist()],
        "updates": int(updates), "batch_size": int(batch_size), "wall_s": wall_s, "method": method,
        "acceleration": "given" if data is dataset else "estimated",
        "energy_scale": energy_scale, "force_scale": force_scale,
    }
    if metrics["acceleration"] == "estimated":
        metrics["derivatives"] = data.metadata["derivatives"]
    return FitResult(model=model, model_kwargs=model_kwargs, metrics=metrics, train=train, test=test, history=history)


# ------------------------------------------------------------------ outputs
def save_model(path: str | os.PathLike, model: DeLaN, model_kwargs: dict, *, metadata: dict | None = None,
               extra: dict | None = None) -> Path:
    """Write ``model.pt``: the DeLaN state, its constructor kwargs and the dataset's metadata (atomically).

    Examples:
        >>> import tempfile
        >>> with tempfile.TemporaryDirectory() as tmp:
        ...     path = save_model(f"{tmp}/model.pt", DeLaN(2, hidden_sizes=(8,)), {"hidden_sizes": [8]})
        ...     load_model(path).hidden_sizes
        (8,)
    """
    path = Path(path)
    state = {"format_version": MODEL_FORMAT_VERSION, "kind": MODEL_KIND, "n_dof": model.n_dof,
             "model_kwargs": model_kwargs, "model_state": model.state_dict(), "dataset_metadata": metadata or {},
             **(extra or {})}
    save_atomic(state, path)
    return path


def load_model(path: str | os.PathLike) -> DeLaN:
    """The :class:`~llearn_torchrl.models.DeLaN` saved by ``python -m llearn_torchrl.fit`` (its ``model.pt``), in eval mode.

    The file also holds ``model_kwargs``, ``dataset_metadata`` and the fit's ``metrics``
    (``torch.load(path, weights_only=False)``). A fitted model drops into the controller like a trained one:
    ``make_controller(load_model(path), env, Lambda=..., H=...)``.

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: the file is not a fitted model of this format.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"No model at {str(path)!r}: expected the model.pt written by `python -m llearn_torchrl.fit`.")
    state = torch.load(path, map_location="cpu", weights_only=False)
    if not isinstance(state, dict) or state.get("kind") != MODEL_KIND:
        raise ValueError(f"{str(path)!r} is not a fitted DeLaN (expected a model.pt from llearn_torchrl.fit).")
    if state.get("format_version") != MODEL_FORMAT_VERSION:
        raise ValueError(f"{str(path)!r} has model format {state.get('format_version')}, this version reads "
                         f"{MODEL_FORMAT_VERSION}.")
    model = DeLaN(state["n_dof"], **state["model_kwargs"])
    try:
        model.load_state_dict(state["model_state"])
    except RuntimeError as err:
        raise ValueError(f"{str(path)!r} does not match its model kwargs: {err}") from err
    return model.eval()


def _workspace(dataset: RobotDataset, size: int = 2048) -> torch.Tensor:
    """Up to ``size`` configurations of the training episodes (evenly spaced rows): where the log's robot moved."""
    rows = np.linspace(0, len(dataset) - 1, min(size, len(dataset))).round().astype(int)
    return torch.as_tensor(dataset.q[rows], dtype=torch.float32)


def load_fitted_controller(path: str | os.PathLike, env, *, lambda_rate: float = 0.5, sliding_rate: float = 0.5,
                           integral_damping: float | None = 1.0, alpha=(5.0, 0.1, 1.0)):
    """A :class:`~llearn_torchrl.modules.LyapunovController` on a fitted ``model.pt`` for ``env``'s limits and period.

    The gains come from the fitted model by the training runs' rule (:func:`~llearn_torchrl.modules.lyapunov_gains`),
    sized at the configurations of the log's training episodes (saved in ``model.pt`` as ``workspace``): no tuning
    on the robot. Returns ``(controller, state)``, ``state`` the file's contents (metrics, metadata).

    Examples:
        >>> import tempfile
        >>> from llearn_torchrl.envs import Arm2DOFEnv
        >>> with tempfile.TemporaryDirectory() as tmp:
        ...     path = save_model(f"{tmp}/model.pt", DeLaN(2, hidden_sizes=(8,)), {"hidden_sizes": [8]},
        ...                       extra={"workspace": torch.zeros(4, 2)})
        ...     controller, _ = load_fitted_controller(path, Arm2DOFEnv("quintic"))
        >>> controller.gains()["Lambda"][0][0]
        24.0
    """
    from llearn_torchrl.modules.gains import lyapunov_gains
    from llearn_torchrl.trainers.factories import make_controller

    model = load_model(path)
    state = torch.load(path, map_location="cpu", weights_only=False)
    workspace = state.get("workspace")
    if workspace is None:
        raise ValueError(f"{str(path)!r} holds no workspace (configurations to size the gains at): refit with this "
                         "version, or pass gains to make_controller(load_model(path), env, Lambda=..., H=...).")
    base = getattr(env, "base_env", env)
    gains = lyapunov_gains(model, workspace, base.control_dt, lambda_rate=lambda_rate, sliding_rate=sliding_rate,
                           integral_damping=integral_damping)
    return make_controller(model, env, **gains, alpha=alpha), state


def plot_fit(model: DeLaN, dataset: RobotDataset, path: str | os.PathLike, *, title: str = "") -> None:
    """Predicted vs measured torque per coordinate over the dataset's episodes (laid end to end), and with the
    ground truth the decomposition of eq. (4): inertial, Coriolis and gravity forces, predicted vs true."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pred = predict(model, dataset)
    episodes = [rows for _, rows in dataset.episodes()]
    steps = np.concatenate([np.diff(dataset.t[rows]) for rows in episodes])
    dt = float(np.median(steps)) if len(steps) else 1.0
    starts = np.cumsum([0] + [len(rows) for rows in episodes]) * dt  # episodes end to end, one median step apart
    terms = [("tau", "torque")]
    if dataset.has_ground_truth:
        terms += [("inertial_force", "inertial D qddot"), ("coriolis_force", "Coriolis C qdot"),
                  ("gravity_force", "gravity G")]
    n = dataset.n_dof
    names = dataset.metadata.get("coordinate_names") or [f"q_{i}" for i in range(n)]
    fig, axes = plt.subplots(n, len(terms), figsize=(4.5 * len(terms), 2.3 * n), sharex=True, squeeze=False)
    for j, (key, label) in enumerate(terms):
        truth = getattr(dataset, key)
        for i in range(n):
            ax = axes[i, j]
            for e, rows in enumerate(episodes):
                x = starts[e] + dt * np.arange(len(rows))
                ax.plot(x, truth[rows, i], "k-", lw=1.2, label=None if e else "measured" if key == "tau" else "true")
                ax.plot(x, pred[key][rows, i], "C1--", lw=1.0, label=None if e else "DeLaN")
                if e:
                    ax.axvline(starts[e], color="0.8", lw=0.6)
            ax.set_title(f"{label}, {names[i]}", fontsize=9)
        axes[-1, j].set_xlabel("test time, episodes end to end [s]")
    axes[0, 0].legend(fontsize=8, loc="upper right")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------ Hydra
def _plain(node):
    return OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node


def run(cfg: DictConfig, out_dir: Path) -> dict:
    """``fit_model`` on ``cfg.data`` with the config's settings; writes ``fit.json``, ``fit.png``, ``model.pt``."""
    torch.set_num_threads(cfg.threads)
    dataset = load_dataset(cfg.data)
    derivatives, model, optim = _plain(cfg.derivatives), _plain(cfg.model), _plain(cfg.optim)
    result = fit_model(
        dataset, test_episodes=_plain(cfg.test_episodes), test_fraction=cfg.test_fraction, seed=cfg.seed,
        updates=cfg.updates, batch_size=cfg.batch_size, method=cfg.method, loss_function=cfg.loss_function,
        acceleration=cfg.acceleration, **derivatives, **model, force_scale=_plain(cfg.force_scale), **optim,
        log_every=cfg.log_every, progress=cfg.progress,
    )
    metrics = {"data": str(cfg.data), "seed": int(cfg.seed), **result.metrics}
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "fit.json").write_text(json.dumps(metrics, indent=2))
    workspace = _workspace(result.train)
    save_model(out_dir / "model.pt", result.model, result.model_kwargs, metadata=dataset.metadata,
               extra={"metrics": metrics, "history": result.history, "config": OmegaConf.to_container(cfg, resolve=True),
                      "workspace": workspace})
    if cfg.plot:
        plot_fit(result.model, result.test, out_dir / "fit.png",
                 title=f"test episodes: torque MSE {metrics['torque_mse']:.4g} (untrained "
                       f"{metrics['untrained_torque_mse']:.4g}), {metrics['updates']} updates, {metrics['method']}")
    return metrics


@hydra.main(config_path="configs", config_name="fit", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    if OmegaConf.is_missing(cfg, "data"):
        sys.exit("No dataset given. Pass one with data=PATH (a .npz or .csv log, see docs/data.md), e.g. "
                 "`python -m llearn_torchrl.fit data=logs/arm.npz`.")
    out_dir = Path(HydraConfig.get().runtime.output_dir)
    try:
        result = run(cfg, out_dir)
    except FloatingPointError as err:
        sys.exit(f"Fit stopped: {err}")
    except (ValueError, KeyError, FileNotFoundError) as err:
        sys.exit(f"Invalid configuration: {err}")
    summary = {k: result[k] for k in ("torque_mse", "untrained_torque_mse", "train_samples", "test_samples", "wall_s")}
    print(json.dumps(summary))
    return result


if __name__ == "__main__":
    main()
