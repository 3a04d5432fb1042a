"""Tracking plots in the style of the paper's Figs. 3 and 4."""
from __future__ import annotations

import os

import numpy as np
from tensordict import TensorDictBase


def _pyplot():
    """matplotlib's pyplot on the Agg backend, imported on first use (it costs about half a second at import)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_tracking(rollouts: dict[str, TensorDictBase], path: str | os.PathLike, *, names=None, title: str = "") -> None:
    """Each coordinate against its reference (one panel per coordinate) and the error ``e`` over time.

    Args:
        rollouts: label -> tracking rollout (``("next", "q")``, ``("next", "q_ref")``, ``("next", "time")``);
            several labels overlay several methods on the same reference.
        path: output image file.
        names: coordinate names for the panel titles.
    """
    plt = _pyplot()
    first = next(iter(rollouts.values()))
    n = first["next", "q"].shape[-1]
    names = names or [f"q{i + 1}" for i in range(n)]
    fig, axes = plt.subplots(n + 1, 1, figsize=(7, 2.0 * (n + 1)), sharex=True)
    t = first["next", "time"].squeeze(-1).numpy()
    ref = first["next", "q_ref"].numpy()
    for i in range(n):
        axes[i].plot(t, ref[:, i], "k--", lw=1.5, label="Target")
    e_max = 0.0
    for label, ro in rollouts.items():
        tt = ro["next", "time"].squeeze(-1).numpy()
        q = ro["next", "q"].numpy()
        for i in range(n):
            axes[i].plot(tt, q[:, i], lw=1.0, label=label)
        e = (ro["next", "q"] - ro["next", "q_ref"]).norm(dim=-1).numpy()
        axes[n].plot(tt, e, lw=1.0, label=label)
        finite = e[np.isfinite(e)]
        e_max = max(e_max, float(finite.max())) if finite.size else e_max
    for i in range(n):
        axes[i].set_ylabel(f"{names[i]} [rad]")
        # keep the reference readable when a method diverges (its error still shows in the last panel)
        lo, hi = float(ref[:, i].min()), float(ref[:, i].max())
        pad = max(0.5 * (hi - lo), 0.1)
        axes[i].set_ylim(lo - pad, hi + pad)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[n].set_ylabel("e [rad]")
    axes[n].set_xlabel("t [s]")
    axes[n].set_yscale("log")
    if e_max > 0:  # an exact model's error falls to 1e-16 between steps; six decades keep the others readable
        axes[n].set_ylim(bottom=max(axes[n].get_ylim()[0], 1e-6 * e_max))
    if title:
        axes[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_suite(results: dict, path: str | os.PathLike, *, title: str = "") -> None:
    """The tracking error ``e`` over time on every reference of a suite, one panel per reference.

    Args:
        results: label -> :class:`~llearn_torchrl.evaluation.SuiteResult` of the same references; several labels
            overlay several methods (or ablations).
        path: output image file.
    """
    plt = _pyplot()
    first = next(iter(results.values()))
    names = list(first.metrics)
    fig, axes = plt.subplots(len(names), 1, figsize=(7, 1.8 * len(names)), squeeze=False)
    for label, result in results.items():
        e = (result.rollout["next", "q"] - result.rollout["next", "q_ref"]).norm(dim=-1)
        t = result.rollout["next", "time"].squeeze(-1)
        for i, name in enumerate(names):
            valid = result.valid[i]
            axes[i, 0].plot(t[i][valid].numpy(), e[i][valid].numpy(), lw=1.0,
                            label=f"{label} (RMSE {result.metrics[name]['rmse']:.3g})")
    for i, name in enumerate(names):
        axes[i, 0].set_yscale("log")
        axes[i, 0].set_ylabel("e [rad]")
        axes[i, 0].set_title(name, fontsize=9)
        axes[i, 0].legend(loc="upper right", fontsize=7)
    axes[-1, 0].set_xlabel("t [s]")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
