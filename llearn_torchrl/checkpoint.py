"""Saving and loading a trained controller, with the metadata needed to rebuild and check it."""
from __future__ import annotations

import os
from pathlib import Path

import torch

from llearn_torchrl.models.delan import DeLaN
from llearn_torchrl.modules.controller import LyapunovController

FORMAT_VERSION = 1


def save_atomic(obj, path: str | os.PathLike) -> None:
    """``torch.save`` to a temporary file then rename it, so a crash never leaves a half-written checkpoint."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def controller_state(controller: LyapunovController, *, env: str, trajectory: str, algo: str, model_kwargs: dict,
                     controller_kwargs: dict, extra: dict | None = None) -> dict:
    """Everything :func:`load_controller` needs, as a plain dict."""
    model = controller.model
    return {
        "format_version": FORMAT_VERSION, "env": env, "trajectory": trajectory, "algo": algo,
        "n_dof": model.n_dof, "model_kwargs": model_kwargs if isinstance(model, DeLaN) else None,
        "model_state": model.state_dict() if isinstance(model, DeLaN) else None,
        "controller_kwargs": controller_kwargs, **(extra or {}),
    }


def load_controller(path: str | os.PathLike, *, env: str | None = None, model=None) -> tuple[LyapunovController, dict]:
    """Rebuild the controller saved at ``path``; returns ``(controller, metadata)``.

    Args:
        path: a checkpoint written by ``train`` (``checkpoint.pt``).
        env: if given, the env name the checkpoint must have been trained on.
        model: the plant model to use when the checkpoint holds an oracle controller (no learned model).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"No checkpoint at {str(path)!r}: expected the checkpoint.pt written by a training run.")
    state = torch.load(path, map_location="cpu", weights_only=False)
    if not isinstance(state, dict) or state.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{str(path)!r} is not an llearn-torchrl checkpoint (format {FORMAT_VERSION}).")
    if env is not None and state["env"] != env:
        raise ValueError(f"Checkpoint {str(path)!r} was trained on env {state['env']!r}, not {env!r}.")
    if state["model_state"] is not None:
        model = DeLaN(state["n_dof"], **state["model_kwargs"])
        try:
            model.load_state_dict(state["model_state"])
        except RuntimeError as err:
            raise ValueError(f"Checkpoint {str(path)!r} does not match its model shape: {err}") from err
    elif model is None:
        raise ValueError(f"Checkpoint {str(path)!r} holds an oracle controller: pass the plant model as model=.")
    return LyapunovController(model, **state["controller_kwargs"]), state
