"""Factories that build L-Learning's components from plain arguments (used by ``train.py`` and by users)."""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.collectors import BaseCollector, Collector, MultiSyncCollector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers import RandomSampler
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType
from torchrl.weight_update import SharedMemWeightSyncScheme

from llearn_torchrl.models.delan import DeLaN
from llearn_torchrl.modules.controller import LyapunovController
from llearn_torchrl.modules.exploration import AnnealedGaussianNoise
from llearn_torchrl.systems import LagrangianSystem

DEVICES = ("cpu", "cuda", "auto")


def resolve_device(device: str | torch.device = "cpu") -> torch.device:
    """The config's ``device``: ``cpu``, ``cuda`` (or ``cuda:N``), or ``auto`` (CUDA when available, else the CPU)."""
    name = str(device)
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.split(":")[0] not in DEVICES:
        raise ValueError(f"device: expected one of {list(DEVICES)} (or cuda:N), got {name!r}.")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device={name}: this torch ({torch.__version__}) sees no CUDA device; use device=cpu, "
                         "or device=auto to take a GPU only where there is one.")
    return torch.device(name)


def make_controller(
    model: LagrangianSystem, env: EnvBase, *, Lambda, H, A=None, alpha=(5.0, 0.1, 1.0)
) -> LyapunovController:
    """The eq. (19) controller on ``model``, clipped to ``env``'s actuator limits."""
    base = getattr(env, "base_env", env)
    return LyapunovController(
        model, Lambda=Lambda, H=H, A=A, alpha=alpha, control_dt=base.control_dt,
        action_low=base.action_low, action_high=base.action_high,
    )


def make_model(n_dof: int, *, hidden_sizes: Sequence[int] = (64, 64), activation: str = "tanh",
               angular: bool | Sequence[bool] = True, epsilon: float = 1e-3, diagonal_shift: float = 1.0,
               diagonal_min: float = 0.1, energy_scale: float = 1.0, learn_energy_scale: bool = False,
               potential_scale: float | None = None, inertia_prior=None, potential_basis: str | None = None,
               basis_scale: float | str = 1.0, basis_max_functions: int = 243,
               large_basis_scale: float | str | None = None, large_basis: str = "multilinear",
               chain_rank: int = 5, inertia_basis: str | None = None, inertia_rows: int | None = None,
               large_inertia_basis: str | None = None, inertia_rank: int = 6,
               inertia_max_functions: int | None = None, potential_network: bool | str = True) -> DeLaN:
    """A :class:`DeLaN` with the defaults that train reliably on the arm (see ``configs/algo/llearn.yaml``)."""
    return DeLaN(n_dof, hidden_sizes=hidden_sizes, activation=activation, angular=angular, epsilon=epsilon,
                 diagonal_shift=diagonal_shift, diagonal_min=diagonal_min, energy_scale=energy_scale,
                 learn_energy_scale=learn_energy_scale, potential_scale=potential_scale, inertia_prior=inertia_prior,
                 potential_basis=potential_basis, basis_scale=basis_scale,
                 basis_max_functions=basis_max_functions, large_basis_scale=large_basis_scale,
                 large_basis=large_basis, chain_rank=chain_rank, inertia_basis=inertia_basis,
                 inertia_rows=inertia_rows, large_inertia_basis=large_inertia_basis, inertia_rank=inertia_rank,
                 inertia_max_functions=inertia_max_functions, potential_network=potential_network)


def make_noise(env: EnvBase, *, sigma_init, total_frames: int, frames_per_batch: int,
               inertia: torch.nn.Module | None = None) -> AnnealedGaussianNoise:
    base = getattr(env, "base_env", env)
    return AnnealedGaussianNoise(
        sigma_init, total_frames=total_frames, frames_per_batch=frames_per_batch,
        action_low=base.action_low, action_high=base.action_high, inertia=inertia,
    )


def make_collector(env: EnvBase | Callable[[], EnvBase], controller: LyapunovController,
                   noise: AnnealedGaussianNoise, *, frames_per_batch: int, total_frames: int,
                   num_workers: int = 1) -> BaseCollector:
    """A collector running the controller plus noise on ``env``.

    With ``num_workers=1``, ``env`` is a (batched) env stepped in this process. With ``num_workers > 1``, ``env`` is a
    zero-argument callable building one worker's (wrapped) env, and a ``MultiSyncCollector`` runs one copy per
    process: each worker steps its env and evaluates the policy itself, so the only hand-over is the batch and the
    model weights (shared memory; :class:`LLearningTrainer` calls ``update_policy_weights_()`` after each update
    round). Worth it where a step is expensive (PyBullet), not for the arm's batched RK4.
    """
    if num_workers < 1:
        raise ValueError(f"collector: num_workers must be >= 1, got {num_workers}.")
    if num_workers > 1 and isinstance(env, EnvBase):
        raise ValueError("collector: with num_workers > 1 pass a callable that builds one worker's env, not an env.")
    if total_frames < frames_per_batch:
        raise ValueError(
            f"collector: total_frames ({total_frames}) is smaller than one collection batch ({frames_per_batch}); "
            "lower frames_per_batch or raise total_frames."
        )
    if num_workers > 1:
        probe = env()
        systems = num_workers * max(probe.batch_size.numel(), 1)
        probe.close()
    else:
        systems = max(env.batch_size.numel(), 1)
    if frames_per_batch % systems:
        raise ValueError(
            f"collector: frames_per_batch ({frames_per_batch}) must be a multiple of the number of parallel "
            f"systems ({systems})."
        )
    policy = TensorDictSequential(controller, noise)
    kwargs = dict(frames_per_batch=frames_per_batch, total_frames=total_frames, exploration_type=ExplorationType.RANDOM,
                  auto_register_policy_transforms=False, trust_policy=True)
    if num_workers == 1:
        return Collector(env, policy, **kwargs)
    return MultiSyncCollector([env] * num_workers, policy, **kwargs,
                              weight_sync_schemes={"policy": SharedMemWeightSyncScheme(atomic=False)})


def make_replay_buffer(size: int, batch_size: int, device: str | torch.device = "cpu") -> TensorDictReplayBuffer:
    """Uniform replay (the prioritised buffer's C++ extension does not load with torch 2.13), stored on ``device``
    (the loss's: a sampled batch then needs no copy)."""
    return TensorDictReplayBuffer(
        storage=LazyTensorStorage(size, device=device), sampler=RandomSampler(), batch_size=batch_size,
    )


def replay_buffer_state(buffer: TensorDictReplayBuffer) -> dict:
    """The buffer's state with only its filled rows: a lazy storage holds its whole capacity (10^6 transitions by
    default, 48 MB on the arm) from the first write, and a checkpoint need not. A buffer that has wrapped keeps all."""
    state = buffer.state_dict()
    storage, filled = state["_storage"], len(buffer)
    if storage.get("initialized") and filled < buffer.storage.max_size:
        rows = buffer.storage[:filled].clone()  # a TensorDict: it keeps its batch size, unlike a state dict
        state["_storage"] = {**storage, "_storage": rows, "filled_rows": filled}
    return state


def load_replay_buffer_state(buffer: TensorDictReplayBuffer, state: dict) -> None:
    """:func:`replay_buffer_state`'s inverse: the filled rows back into a storage of this buffer's capacity."""
    storage = state["_storage"]
    if "filled_rows" in storage:
        rows, capacity = storage["_storage"], buffer.storage.max_size
        if len(rows) > capacity:
            raise ValueError(f"the saved replay buffer holds {len(rows)} transitions, more than this buffer's "
                             f"capacity {capacity}: resume with the same algo.buffer_size")
        full = torch.zeros_like(rows[:1]).expand(capacity).clone()
        full[: len(rows)] = rows
        storage = {k: v for k, v in storage.items() if k != "filled_rows"}
        state = {**state, "_storage": {**storage, "_storage": full.state_dict()}}
    buffer.load_state_dict(state)


def replay_buffer_rows(state: dict) -> TensorDict:
    """The filled rows of a saved replay buffer (:func:`replay_buffer_state`'s, or a TorchRL ``state_dict()``'s, whose
    storage is a flat state dict of the whole capacity) as one TensorDict."""
    storage = state["_storage"]
    if "filled_rows" in storage:
        return storage["_storage"]
    flat, length = storage["_storage"], storage["_len"]
    return TensorDict({tuple(k.split(".")): v[:length] for k, v in flat.items()}, batch_size=[length])


# algo.loss.compile=auto compiles the DeLaN loss of a run that plans at least this many updates (every default run of
# protocol=split plans 6,000, the paper's 2,000). The first compiled update costs 24-35 s on an empty compile cache
# on the 2-core machine, 0.9-1.5 s on the cache a previous run left, and each update then takes about 1/1.5 of its eager
# time (docs/results.md, perf's "DeLaN update in training" rows, which also give the updates that pay it back)
COMPILE_MIN_UPDATES = 4000


def compile_loss(setting: bool | str, planned_updates: int) -> bool | str:
    """Resolve ``algo.loss.compile`` for :class:`~llearn_torchrl.objectives.DeLaNLoss`: ``true`` / ``false`` or a
    backend's name as given, ``"auto"`` true where the run plans at least :data:`COMPILE_MIN_UPDATES` updates (its
    rounds times ``updates_per_iteration``, before any extra chunk).

    Examples:
        >>> compile_loss("auto", 6000), compile_loss("auto", 2000), compile_loss(False, 6000)
        (True, False, False)
    """
    if setting == "auto":
        return int(planned_updates) >= COMPILE_MIN_UPDATES
    if isinstance(setting, bool) or (isinstance(setting, str) and setting):
        return setting
    raise ValueError(f"algo.loss.compile: expected true, false, 'auto' or a torch.compile backend, got {setting!r}.")


def make_optimizer(model: torch.nn.Module, *, lr: float, weight_decay: float = 0.0) -> torch.optim.Optimizer:
    """Adam; the fused kernel where the parameters allow it (a few ops per step instead of ~10 per tensor)."""
    params = list(model.parameters())
    fused = all(p.device.type in ("cpu", "cuda") and p.dtype in (torch.float32, torch.float64) for p in params)
    return torch.optim.Adam(params, lr=lr, weight_decay=weight_decay, fused=fused or None)


def make_lr_scheduler(optimizer: torch.optim.Optimizer, *, total_updates: int, warmup_updates: int = 0,
                      final_fraction: float = 1.0) -> torch.optim.lr_scheduler.LambdaLR:
    """Linear warm-up over ``warmup_updates``, then a cosine from the base rate down to ``final_fraction`` of it.

    The warm-up keeps the first large-error updates from collapsing the mass matrix (``R -> 0`` is a saddle of
    ``D = R R^T``); ``final_fraction=1`` keeps the rate constant after the warm-up.
    """
    if not 0 < final_fraction <= 1 or warmup_updates < 0:
        raise ValueError(f"lr schedule: expected 0 < final_fraction <= 1 and warmup_updates >= 0, got "
                         f"{final_fraction}, {warmup_updates}.")
    total = max(int(total_updates), 1)

    def factor(step: int) -> float:
        if step < warmup_updates:
            return (step + 1) / warmup_updates
        progress = min((step - warmup_updates) / max(total - warmup_updates, 1), 1.0)
        return final_fraction + (1 - final_fraction) * 0.5 * (1 + math.cos(math.pi * progress))

    return torch.optim.lr_scheduler.LambdaLR(optimizer, factor)


def make_logger(kind: str, out_dir, exp_name: str, **kwargs):
    """A TorchRL logger writing under ``out_dir``: ``csv``, ``wandb`` (offline unless told otherwise) or ``none``."""
    from torchrl.record.loggers import get_logger

    if kind in ("none", "", None):
        return None
    if kind == "csv":
        return get_logger("csv", logger_name=str(out_dir), experiment_name=exp_name)
    if kind == "wandb":
        wandb_kwargs = {"offline": kwargs.pop("offline", True), "project": kwargs.pop("project", "llearn-torchrl"),
                        **kwargs}
        return get_logger("wandb", logger_name=str(out_dir), experiment_name=exp_name, wandb_kwargs=wandb_kwargs)
    raise ValueError(f"Unknown logger {kind!r}: expected csv, wandb or none.")
