"""Issue 2's acceptance on the 2-DOF arm: L-Learning at 10,000 samples vs the oracle and the paper's Table 3.

Also the sample efficiency: the smallest budget at which L-Learning's RMSE is within 1.1x of the oracle's.

    python benchmarks/arm.py                 # 3 seeds, both trajectories, budget sweep
    python benchmarks/arm.py --quick         # 1 seed, small budgets: a smoke check of the script
"""
from __future__ import annotations

import argparse

from llearn_table import run_table

PAPER = {"sine": (0.009, 1.561, "1 min 10 s"), "quintic": (0.007, 0.259, "1 min 10 s")}
ACCEPT = {"sine": (0.0045, 0.2), "quintic": (0.0006, 0.01)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--frames", type=int, default=10_000)
    parser.add_argument("--sweep", type=int, nargs="*", default=[2000, 4000, 6000, 8000])
    parser.add_argument("--trajectories", nargs="+", default=["sine", "quintic"])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--extra", nargs="*", default=[], help="extra Hydra overrides for every run")
    args = parser.parse_args()
    if args.quick:
        args.seeds, args.frames, args.sweep = [0], 2000, [1000]
    run_table(
        env="arm2dof", title="2-DOF arm: L-Learning vs the oracle (issue 2)",
        note="The paper's protocol (`protocol=paper`). L-Learning and the first oracle row use the controller of "
             "`env.paper` in `configs/env/arm2dof.yaml` (Lambda = 20, H = 5, integral term A = 0.01 with the leakage of "
             "eq. 20); the issue's quoted oracle has no integral term.",
        trajectories=args.trajectories, seeds=args.seeds, frames=args.frames, sweep=args.sweep, paper=PAPER,
        accept=ACCEPT, extra=args.extra, section="arm",
        oracle_variants={"Oracle, same controller as L-Learning": [],
                         "Oracle, no integral term (A = null)": ["env.paper.controller.A=null"]},
    )


if __name__ == "__main__":
    main()
