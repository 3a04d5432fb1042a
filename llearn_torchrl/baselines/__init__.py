"""The paper's baselines (Section IV), each a plain-argument ``train_*`` function returning a :class:`BaselineRun`.

* ``pid``: per-coordinate PID, gains tuned by differential evolution (:mod:`~llearn_torchrl.baselines.pid`);
* ``sac``, ``td3``: TorchRL's ``SACLoss`` / ``TD3Loss`` agents (:mod:`~llearn_torchrl.baselines.rl`);
* ``sb3_sac``, ``sb3_td3``: Stable-Baselines3 on the Gymnasium registrations (:mod:`~llearn_torchrl.baselines.sb3`).

``BASELINES`` maps the entry point's ``algo.name`` to its function; every function takes ``env_name``,
``trajectory``, ``env_kwargs`` and the algorithm's own settings (``configs/algo/<name>.yaml``). :func:`load_baseline`
rebuilds a trained one from its ``checkpoint.pt``.
"""
from functools import partial

from llearn_torchrl.baselines.common import BaselineRun, rl_env
from llearn_torchrl.baselines.loading import load_baseline
from llearn_torchrl.baselines.pid import PIDPolicy, PIDTuning, evaluate_pid, make_pid, pid_costs, train_pid, tune_pid
from llearn_torchrl.baselines.rl import (
    OffPolicyAgent,
    make_qvalue,
    make_sac,
    make_sac_actor,
    make_td3,
    make_td3_actor,
    train_off_policy,
    train_rl,
)
from llearn_torchrl.baselines.sb3 import SB3Policy, train_sb3

BASELINES = {
    "pid": train_pid,
    "sac": partial(train_rl, "sac"),
    "td3": partial(train_rl, "td3"),
    "sb3_sac": partial(train_sb3, "sac"),
    "sb3_td3": partial(train_sb3, "td3"),
}

__all__ = [
    "BASELINES", "BaselineRun", "OffPolicyAgent", "PIDPolicy", "PIDTuning", "SB3Policy", "evaluate_pid", "load_baseline",
    "make_pid",
    "make_qvalue", "make_sac", "make_sac_actor", "make_td3", "make_td3_actor", "pid_costs", "rl_env",
    "train_off_policy", "train_pid", "train_rl", "train_sb3", "tune_pid",
]
