"""Issue 6's end-to-end figure: train_time_s of the 10,000-sample arm run and the 100,000-sample Crazyflie run.

Each run is broken down into collection / model updates / evaluation (the per-iteration tracking tests, not counted
in train_time_s, the paper's definition), with its RMSE so the speed is not bought with accuracy. The update time per
gradient step is set against the bare loss step of ``perf.py``: the gap is the training loop's own overhead (replay
sampling, the learning-rate schedule).

    python benchmarks/end_to_end.py                       # arm sine + quintic (3 seeds), Crazyflie step + sine
    python benchmarks/end_to_end.py --crazyflie-workers 1 2
"""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from _report import command, machine, mean_std, run_training, stamp, write_section

TARGETS = {"arm2dof": 20.0, "crazyflie": 90.0}  # seconds, issue 6
PAPER = {"arm2dof": "1 min 10 s", "crazyflie": "5 min 11 s"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--crazyflie-seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--crazyflie-workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--skip", nargs="*", default=[], choices=["arm2dof", "crazyflie"])
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="e2e-"))
    base = ["logger=none", "progress=false", "plot=false"]
    jobs = []
    if "arm2dof" not in args.skip:
        jobs += [("arm2dof", t, 10_000, args.seeds, 1) for t in ("sine", "quintic")]
    if "crazyflie" not in args.skip:
        jobs += [("crazyflie", t, 100_000, args.crazyflie_seeds, w) for t in ("step", "sine") for w in args.crazyflie_workers]
    lines = ["## End to end: one training run (issue 6)", "",
             f"Command: `{command()}` — {stamp()} — {machine()}.",
             "Time = collection + model updates (train_time_s, the paper's definition); evaluation = the per-iteration "
             "tracking tests, reported apart. ms/update = model-update time / gradient steps (replay sampling and "
             "schedule included), to set against the bare loss step of the hot-path table.", "",
             "| env | trajectory | samples | processes | seeds | Time (s) | collect / update / eval (s) | ms/update "
             "| RMSE | target | paper |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    data = {}
    for env, traj, frames, seeds, workers in jobs:
        runs = [run_training([f"+env={env}", f"env.trajectory={traj}", f"collector.total_frames={frames}", f"seed={s}",
                              f"env.num_workers={workers}", *base], tmp / f"{env}-{traj}-{workers}-{s}") for s in seeds]
        data[f"{env}-{traj}-{workers}"] = runs
        times = [r["train_time_s"] for r in runs]
        parts = "/".join(mean_std([r[k] for r in runs]) for k in ("time_collect_s", "time_update_s", "time_eval_s"))
        per_update = [1e3 * r["time_update_s"] / max(r["updates"], 1) for r in runs]
        met = "met" if max(times) <= TARGETS[env] else "NOT met"
        lines.append(f"| {env} | {traj} | {frames} | {workers} | {len(seeds)} | {mean_std(times)} | {parts} | "
                     f"{mean_std(per_update)} | {mean_std([r['rmse'] for r in runs])} | <= {TARGETS[env]:.0f} s: {met} "
                     f"(every seed) | {PAPER[env]} |")
        print(lines[-1], flush=True)
    write_section("e2e", "\n".join(lines), data)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
