"""Issue 8's diagnosis of a planar run: is its model short of data or short of fitting?

Refits DeLaN offline on a training run's own log (``save_dataset=true``: every plant step of the run, with the
simulator's accelerations) at a given budget, then reports, along each test reference's ``(q_d, qdot_d, qddot_d)``,
the RMS of the learned torque's error against the true ``PlanarArm.inverse_dynamics``, and the test RMSE of the law
on the refitted model over the oracle's under the same gains (the rule's, from the refitted model at the log's
configurations, as ``load_fitted_controller`` sizes them). No plant step of its own is counted: a diagnosis, not a
method. It prints; ``--write`` also writes the table to section ``fit-budget`` of docs/results.md.

    python -m llearn_torchrl.train +env=planar env.n_links=3 save_dataset=true hydra.run.dir=runs/p3
    python benchmarks/fit_budget.py runs/p3 --updates 5000 20000 --lr 0.003 0.01 [--write]
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch
from _report import command, machine, stamp, write_section

from llearn_torchrl.data import load_dataset
from llearn_torchrl.envs import TrajectoryStack
from llearn_torchrl.envs.planar import PlanarArm, PlanarArmEnv
from llearn_torchrl.envs.registry import JOINT_PROTOCOL, joint_reference
from llearn_torchrl.evaluation import evaluate_suite
from llearn_torchrl.fit import _workspace, fit_model, load_fitted_controller, save_model
from llearn_torchrl.modules import LyapunovController


def torque_errors(model, arm: PlanarArm, references: dict) -> dict[str, float]:
    """RMS over the reference's control steps and joints of the model's inverse dynamics minus the arm's."""
    out = {}
    for name, ref in references.items():
        t = torch.arange(0.0, ref.duration, 1 / 48, dtype=torch.float64).unsqueeze(-1)
        q, qd, qdd = ref(t)
        with torch.no_grad():
            D, C, G = model.double().terms(q, qd)
        learned = (D @ qdd.unsqueeze(-1) + C @ qd.unsqueeze(-1)).squeeze(-1) + G
        out[name] = float((learned - arm.inverse_dynamics(q, qd, qdd)).pow(2).mean().sqrt())
    return out


def tracking_ratios(path: Path, n: int, references: dict, plant: dict) -> dict[str, float]:
    """Test RMSE of the law on the fitted model over the true model's, both at the fitted model's gains."""
    env = PlanarArmEnv(n, TrajectoryStack(references), batch_size=len(references), **plant)
    learned, _ = load_fitted_controller(path, env)
    oracle = LyapunovController(env.system, **learned.gains())
    fitted = evaluate_suite(learned.wrap_env(env), learned).metrics
    env = PlanarArmEnv(n, TrajectoryStack(references), batch_size=len(references), **plant)
    true = evaluate_suite(oracle.wrap_env(env), oracle).metrics
    return {name: fitted[name]["rmse"] / true[name]["rmse"] for name in references}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a planar training run's directory (with dataset.npz)")
    parser.add_argument("--updates", type=int, nargs="+", default=[5000, 20000])
    parser.add_argument("--lr", type=float, nargs="+", default=[0.003])
    parser.add_argument("--batch-size", type=int, default=512)
    parser.add_argument("--masses", type=float, default=1.0, help="the run's env.kwargs.masses")
    parser.add_argument("--lengths", type=float, default=0.7, help="the run's env.kwargs.lengths")
    parser.add_argument("--write", action="store_true", help="write the table to docs/results.md")
    args = parser.parse_args()
    torch.set_num_threads(1)
    dataset = load_dataset(args.run / "dataset.npz")
    n = dataset.n_dof
    plant = {"masses": args.masses, "lengths": args.lengths}
    arm = PlanarArm(n, **plant)
    references = {name: joint_reference(name, [0.0] * n, amplitude=0.5, offset=0.8) for name in JOINT_PROTOCOL["test"]}
    print(f"{args.run}: {len(dataset)} samples, {n} joints; columns: {list(references)}")
    rows = []
    for lr in args.lr:
        for updates in args.updates:
            started = time.perf_counter()
            result = fit_model(dataset, test_fraction=0.05, acceleration="given", updates=updates, lr=lr,
                               batch_size=args.batch_size)
            with tempfile.TemporaryDirectory() as tmp:
                path = save_model(Path(tmp) / "model.pt", result.model, result.model_kwargs, metadata=dataset.metadata,
                                  extra={"workspace": _workspace(dataset)})
                ratios = tracking_ratios(path, n, references, plant)
            errors = torque_errors(result.model, arm, references)
            print(f"updates {updates}, lr {lr}: train torque MSE {result.metrics['train_torque_mse']:.3g}; "
                  f"torque error (N m) {[round(e, 3) for e in errors.values()]}; "
                  f"RMSE / oracle {[round(r, 2) for r in ratios.values()]} ({time.perf_counter() - started:.0f} s)",
                  flush=True)
            rows.append({"updates": updates, "lr": lr, "train_torque_mse": result.metrics["train_torque_mse"],
                         "torque_error": errors, "ratio": ratios})
    if args.write:
        write(rows, args.run, len(dataset), list(references))


def write(rows: list[dict], run: Path, samples: int, names: list[str]) -> None:
    head = " | ".join(names)
    lines = [
        "## Planar arms: refitting a run's own log at other budgets (issue 8)", "",
        f"Command: `{command()}` — {stamp()} — {machine()}. The log: the {samples} plant steps of the run in `{run}` "
        "(scratch space, not kept), refitted offline with the simulator's accelerations; no plant step of its own. "
        "Torque error: RMS over the reference's steps and joints of the refitted model's inverse dynamics minus the "
        "true arm's, in N m. Ratio: tracking RMSE on the refitted model over the true model's, under the gains the rule "
        "derives from the refitted model. A diagnosis of one run's fit, not a comparison of methods: the ablation rows "
        "(model-free, untrained, black-box MLP) for these references are in the peers-planar table.", "",
        f"| updates | lr | train torque MSE | torque error: {head} | RMSE / oracle: {head} |",
        "|---|---|---|" + "---|" * (2 * len(names)),
    ]
    lines += [f"| {r['updates']} | {r['lr']} | {r['train_torque_mse']:.3g} | "
              + " | ".join(f"{v:.3g}" for v in r["torque_error"].values()) + " | "
              + " | ".join(f"{v:.3g}" for v in r["ratio"].values()) + " |" for r in rows]
    write_section("fit-budget", "\n".join(lines), {"run": str(run), "samples": samples, "rows": rows,
                                                     "machine": machine(), "date": stamp()})


if __name__ == "__main__":
    main()
