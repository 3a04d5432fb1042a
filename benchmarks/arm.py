"""Issue 2's acceptance on the 2-DOF arm: L-Learning at 10,000 samples vs the oracle and the paper's Table 3.

Also the sample efficiency: the smallest budget at which L-Learning's RMSE is within 1.1x of the oracle's.

    python benchmarks/arm.py                 # 3 seeds, both trajectories, budget sweep
    python benchmarks/arm.py --quick         # 1 seed, small budgets: a smoke check of the script
"""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from _report import command, machine, mean_std, run_training, stamp, write_section

PAPER = {"sine": (0.009, 1.561, "1 min 10 s"), "quintic": (0.007, 0.259, "1 min 10 s")}
ACCEPT = {"sine": (0.0045, 0.2), "quintic": (0.0006, 0.01)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--frames", type=int, default=10_000)
    parser.add_argument("--sweep", type=int, nargs="*", default=[2000, 4000, 6000, 8000])
    parser.add_argument("--trajectories", nargs="+", default=["sine", "quintic"])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--extra", nargs="*", default=[], help="extra Hydra overrides for every L-Learning run")
    args = parser.parse_args()
    if args.quick:
        args.seeds, args.frames, args.sweep = [0], 2000, [1000]
    tmp = Path(tempfile.mkdtemp(prefix="arm-bench-"))
    base = ["+env=arm2dof", "logger=none", "progress=false", "plot=false"]
    data: dict = {"machine": machine(), "date": stamp(), "command": command(), "rows": {}}
    lines = [
        "## 2-DOF arm: L-Learning vs the oracle (issue 2)",
        "",
        f"Command: `{data['command']}` — {data['date']} — {data['machine']}.",
        f"Seeds {args.seeds}; budget {args.frames} samples (control steps collected). Time = collection + model",
        "updates (the paper's definition); the per-iteration tracking tests are listed separately.",
        "",
        "| Method | Trajectory | Samples | RMSE | ITAE | Time (s) | collect / update / eval (s) | acceptance "
        "| paper (RMSE / ITAE / time) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for traj in args.trajectories:
        oracle = run_training([*base, "algo=oracle", f"env.trajectory={traj}"], tmp / f"oracle-{traj}")
        runs = [run_training([*base, f"env.trajectory={traj}", f"seed={s}", f"collector.total_frames={args.frames}",
                              *args.extra], tmp / f"llearn-{traj}-{s}") for s in args.seeds]
        rmse, itae = [r["rmse"] for r in runs], [r["itae"] for r in runs]
        t = [r["train_time_s"] for r in runs]
        parts = "/".join(mean_std([r[k] for r in runs]) for k in ("time_collect_s", "time_update_s", "time_eval_s"))
        ok_r, ok_i = ACCEPT[traj]
        passed = all(r <= ok_r for r in rmse) and all(i <= ok_i for i in itae)
        p = PAPER[traj]
        lines.append(f"| Oracle (true model) | {traj} | - | {oracle['rmse']:.4g} | {oracle['itae']:.4g} | - | - | bar | - |")
        lines.append(
            f"| **L-Learning** | {traj} | {args.frames} | {mean_std(rmse)} | {mean_std(itae)} | {mean_std(t)} | {parts} | "
            f"{'met' if passed else 'NOT met'} (RMSE <= {ok_r}, ITAE <= {ok_i}, every seed) | {p[0]} / {p[1]} / {p[2]} |"
        )
        sweep = {}
        for frames in args.sweep:
            sweep[frames] = [run_training([*base, f"env.trajectory={traj}", f"seed={s}", f"collector.total_frames={frames}",
                                           *args.extra], tmp / f"sweep-{traj}-{frames}-{s}")["rmse"] for s in args.seeds]
        sweep[args.frames] = rmse
        within = [f for f in sorted(sweep) if max(sweep[f]) <= 1.1 * oracle["rmse"]]
        data["rows"][traj] = {"oracle": oracle, "llearn": runs, "sweep_rmse": sweep, "within_1.1x_oracle": within[:1]}
        data.setdefault("efficiency", []).append(
            f"- {traj}: RMSE (worst seed) by budget: "
            + ", ".join(f"{f}: {max(v):.4g}" for f, v in sorted(sweep.items()))
            + f"; oracle x1.1 = {1.1 * oracle['rmse']:.4g}; smallest budget within 1.1x of the oracle on every seed: "
            + (f"**{within[0]}**" if within else "none of these")
        )
    lines += ["", "Sample efficiency:", *data["efficiency"]]
    write_section("arm", "\n".join(lines), data)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
