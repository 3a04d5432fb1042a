"""Issue 8's held-out check: trained planar runs scored on fresh random splines that no choice of the recipe saw.

The planar suite's ``spline`` (seed 11) was looked at while the training family and the fitting budget were chosen,
so it no longer tests them cleanly. This draws new splines the same way (8 waypoints uniform in the same box,
``nominal +- (offset + amplitude / 2)``, 15 s, from the hanging pose; seeds ``--seeds``) and scores each run's saved
controller on them, beside the true model under the same gains (``LyapunovController(arm, **controller.gains())``).
It prints one line per run: the RMSE ratio to that oracle per spline and their geometric mean. Evaluation rollouts
only (not counted as training samples: the runs are finished); nothing is written to docs/.

    python benchmarks/fresh_splines.py runs/p3_default runs/p3_mix --seeds 101 102 103 104 105
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

import torch

from llearn_torchrl.checkpoint import load_controller
from llearn_torchrl.envs import TrajectoryStack, random_spline
from llearn_torchrl.envs.planar import PlanarArm, PlanarArmEnv
from llearn_torchrl.evaluation import evaluate_suite
from llearn_torchrl.modules import LyapunovController


def fresh_splines(n: int, seeds: list[int], *, amplitude: float = 0.5, offset: float = 0.8) -> dict:
    """Splines drawn like ``joint_reference("spline", ...)`` about the hanging pose, one per seed."""
    half = offset + amplitude / 2
    return {f"spline_{s}": random_spline([-half] * n, [half] * n, waypoints=8, duration=15.0, hold=2.0, start=[0.0] * n,
                                         generator=torch.Generator().manual_seed(s)) for s in seeds}


def score(controller: LyapunovController, references: dict, plant: dict, n: int) -> dict[str, float]:
    env = PlanarArmEnv(n, TrajectoryStack(references), batch_size=len(references), **plant)
    return {k: v["rmse"] for k, v in evaluate_suite(controller.wrap_env(env), controller).metrics.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+", help="planar training runs' directories (with checkpoint.pt)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[101, 102, 103, 104, 105])
    parser.add_argument("--masses", type=float, default=1.0, help="the runs' env.kwargs.masses")
    parser.add_argument("--lengths", type=float, default=0.7, help="the runs' env.kwargs.lengths")
    args = parser.parse_args()
    torch.set_num_threads(1)
    plant = {"masses": args.masses, "lengths": args.lengths}
    for run in args.runs:
        learned, state = load_controller(run / "checkpoint.pt", env="planar")
        n = learned.model.n_dof
        references = fresh_splines(n, args.seeds)
        oracle = LyapunovController(PlanarArm(n, **plant), **learned.gains())
        mine, true = score(learned, references, plant, n), score(oracle, references, plant, n)
        ratios = [mine[k] / true[k] for k in references]
        geomean = math.exp(sum(math.log(r) for r in ratios) / len(ratios)) if all(map(math.isfinite, ratios)) else math.inf
        print(f"{run}: RMSE / oracle on {list(references)}: {[round(r, 2) for r in ratios]}, geometric mean "
              f"{geomean:.3g}", flush=True)


if __name__ == "__main__":
    main()
