"""Issue 3's acceptance on the Crazyflie: L-Learning at 100,000 samples vs the oracle and the paper's Table 4.

    python benchmarks/crazyflie.py               # 3 seeds, both references, budget sweep
    python benchmarks/crazyflie.py --quick       # 1 seed, 20k samples: a smoke check of the script
"""
from __future__ import annotations

import argparse

from llearn_table import run_table

PAPER = {"step": (0.107, 1.705, "5 min 11 s"), "sine": (0.007, 0.392, "5 min 11 s")}
ACCEPT = {"step": (0.07, 1.0), "sine": (0.002, 0.05)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--frames", type=int, default=100_000)
    parser.add_argument("--sweep", type=int, nargs="*", default=[20_000, 50_000])
    parser.add_argument("--trajectories", nargs="+", default=["step", "sine"])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--extra", nargs="*", default=[], help="extra Hydra overrides for every run")
    args = parser.parse_args()
    if args.quick:
        args.seeds, args.frames, args.sweep = [0], 20_000, []
    run_table(
        env="crazyflie", title="Crazyflie 2.0 attitude: L-Learning vs the oracle (issue 3)",
        note="The oracle is the same controller on the rigid-body attitude model from the URDF (D = W^T J W).",
        trajectories=args.trajectories, seeds=args.seeds, frames=args.frames, sweep=args.sweep, paper=PAPER,
        accept=ACCEPT, extra=args.extra, section="crazyflie", oracle_variants={"Oracle (true model)": []},
    )


if __name__ == "__main__":
    main()
