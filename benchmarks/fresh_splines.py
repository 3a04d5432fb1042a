"""Issue 8's held-out check: trained planar runs scored on fresh random splines that no choice of the recipe saw.

The planar suite's ``spline`` (seed 11) was looked at while the training family and the fitting budget were chosen,
so it no longer tests them cleanly. This draws new splines the same way (8 waypoints uniform in the same box,
``nominal +- (offset + amplitude / 2)``, 15 s, from the hanging pose; seeds ``--seeds``) and scores each run's saved
controller on them, beside the true model under the same gains (``LyapunovController(arm, **controller.gains())``).
It prints one line per run: the RMSE ratio to that oracle per spline and their geometric mean. Evaluation rollouts
only (not counted as training samples: the runs are finished). ``--write`` also writes the table to section
``fresh-splines`` of docs/results.md, each row labelled by its run's overrides (``.hydra/overrides.yaml``).

    python benchmarks/fresh_splines.py runs/p3_default runs/p3_mix --seeds 101 102 103 104 105 [--write]
"""
from __future__ import annotations

import argparse
from pathlib import Path

import torch
import yaml
from _report import command, geomean, machine, stamp, write_section

from llearn_torchrl.checkpoint import load_controller
from llearn_torchrl.envs import TrajectoryStack
from llearn_torchrl.envs.planar import PlanarArm, PlanarArmEnv
from llearn_torchrl.envs.registry import PlanarArmTask
from llearn_torchrl.evaluation import evaluate_suite
from llearn_torchrl.models import DeLaN, ModelFree
from llearn_torchrl.modules import LyapunovController


def fresh_splines(n: int, seeds: list[int], duration: float = 15.0) -> dict:
    """Splines drawn like the suite's ``spline`` about the hanging pose (``joint_reference``), one per seed."""
    task = PlanarArmTask(n)
    return {f"spline_{s}": task.reference("spline", spline_seed=s, spline_duration=duration) for s in seeds}


def score(controller: LyapunovController, references: dict, plant: dict, n: int) -> dict[str, float]:
    env = PlanarArmEnv(n, TrajectoryStack(references), batch_size=len(references), **plant)
    return {k: v["rmse"] for k, v in evaluate_suite(controller.wrap_env(env), controller).metrics.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+", help="planar training runs' directories (with checkpoint.pt)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[101, 102, 103, 104, 105])
    parser.add_argument("--masses", type=float, default=1.0, help="the runs' env.kwargs.masses")
    parser.add_argument("--lengths", type=float, default=0.7, help="the runs' env.kwargs.lengths")
    parser.add_argument("--duration", type=float, default=15.0, help="each spline's length (s), the suite's 15")
    parser.add_argument("--write", action="store_true", help="write the table to docs/results.md")
    args = parser.parse_args()
    torch.set_num_threads(1)
    plant = {"masses": args.masses, "lengths": args.lengths}
    rows = []
    for run in args.runs:
        learned, state = load_controller(run / "checkpoint.pt", env="planar")
        n = learned.model.n_dof
        references = fresh_splines(n, args.seeds, args.duration)
        gains = learned.gains()
        # the ablations under the run's own gains: no model (D = C = G = 0), and a DeLaN of the run's architecture
        # and energy scale as initialised (seeded by its training seed; the run's own initial weights are not saved)
        torch.manual_seed(int(state.get("config", {}).get("seed", 0)))
        untrained = DeLaN(n, **state["model_kwargs"])
        true = score(LyapunovController(PlanarArm(n, **plant), **gains), references, plant, n)
        ratios = {}
        for row, model in (("llearn", learned.model), ("modelfree", ModelFree(n)), ("untrained", untrained)):
            rmse = score(LyapunovController(model, **gains), references, plant, n)
            ratios[row] = {k: rmse[k] / true[k] for k in references}
        print(f"{run}: RMSE / oracle on {list(references)}: {[round(r, 2) for r in ratios['llearn'].values()]}, geometric "
              f"mean {geomean(ratios['llearn'].values()):.3g}; model-free {geomean(ratios['modelfree'].values()):.3g}, "
              f"untrained {geomean(ratios['untrained'].values()):.3g}", flush=True)
        given = run / ".hydra" / "overrides.yaml"
        label = " ".join(yaml.safe_load(given.read_text())) if given.exists() else str(run)
        rows.append({"run": str(run), "overrides": label, "ratios": ratios})
    if args.write:
        write(rows, args.seeds)




def write(rows: list[dict], seeds: list[int]) -> None:
    names = list(rows[0]["ratios"]["llearn"])
    # a spline discriminates when, under every run's gains, the true model is >= 3x better than no model
    discriminating = [k for k in names if all(r["ratios"]["modelfree"][k] >= 3.0 for r in rows)]
    lines = [
        "## Planar arms on fresh splines (issue 8)", "",
        f"Command: `{command()}` — {stamp()} — {machine()}. Finished training runs (their directories named in the "
        "command, scratch space not kept; each row's training overrides below) scored on new random splines drawn "
        f"like the suite's `spline` (seeds {seeds}), which no choice of a recipe looked at. Ratio: RMSE over the true "
        "model's under the run's own gains; the model-free (D = C = G = 0) and untrained-DeLaN columns are the same "
        "law and gains on no model and on a DeLaN of the run's architecture as initialised (geometric means over the "
        "splines). The black-box MLP ablation is not in a checkpoint, so it is not here (the peers-planar table has it "
        "on the suite). Evaluation rollouts only: the runs are finished.", "",
        "| training overrides | " + " | ".join(names) + " | geo. mean | model-free | untrained |",
        "|---|" + "---|" * (len(names) + 3),
    ]
    for r in rows:
        ratios = r["ratios"]
        lines.append(f"| `{r['overrides']}` | " + " | ".join(f"{v:.3g}" for v in ratios["llearn"].values())
                     + f" | {geomean(ratios['llearn'].values()):.3g} | {geomean(ratios['modelfree'].values()):.3g} | "
                     f"{geomean(ratios['untrained'].values()):.3g} |")
    lines += ["", f"Discriminating splines (the true model >= 3x better than no model under every run's gains): "
              f"{discriminating or 'none'}; not discriminating: {[k for k in names if k not in discriminating] or 'none'}."]
    write_section("fresh-splines", "\n".join(lines), {"seeds": seeds, "runs": rows, "machine": machine(), "date": stamp()})

if __name__ == "__main__":
    main()
