"""The wait a user sees: wall time of the default training command, start to eval.json (issues 6 and 11).

Each run is the default of its env (``protocol=split``: identification, collection, validation rollouts, updates, the
test suite with the ablation rows, the plots off). ``wall_s`` is the run's own start-to-finish (process start-up,
about 5 s of imports, is not in it); ``train_time_s`` is collection + updates (the paper's definition); the phases
break it down, with the test RMSE so speed is not bought with accuracy.

    python benchmarks/end_to_end.py                     # arm (3 seeds), Crazyflie and iiwa (1 seed each)
    python benchmarks/end_to_end.py --protocol paper    # the paper's setting, as issue 6 measured it
"""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from _report import command, machine, mean_std, run_training, stamp, write_section

TARGETS = {"arm2dof": 15.0, "crazyflie": 60.0, "iiwa": 300.0}  # seconds of wall time, issue 11
PAPER = {"arm2dof": "1 min 10 s", "crazyflie": "5 min 11 s", "iiwa": "-"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--crazyflie-seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--iiwa-seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--protocol", choices=["split", "paper"], default="split")
    parser.add_argument("--skip", nargs="*", default=[], choices=sorted(TARGETS))
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="e2e-"))
    base = ["logger=none", "progress=false", "plot=false", f"protocol={args.protocol}"]
    seeds = {"arm2dof": args.seeds, "crazyflie": args.crazyflie_seeds, "iiwa": args.iiwa_seeds}
    # the iiwa has no paper setting (protocol=paper refuses it)
    jobs = [(env, s) for env, s in seeds.items() if env not in args.skip and not (env == "iiwa" and args.protocol == "paper")]
    lines = ["## End to end: the default command, start to eval.json (issues 6 and 11)", "",
             f"Command: `{command()}` — {stamp()} — {machine()}.",
             f"Protocol `{args.protocol}`, each env's default config. Wall = the run's own start to eval.json (plus ~5 s "
             "of imports for a fresh process); train = collection + updates (train_time_s, the paper's definition); "
             "eval = the per-iteration validation rollouts; the rest of the wall time is the identification, the MLP "
             "ablation's fit and the test suite.", "",
             "| env | plant steps | seeds | wall (s) | train (s) | collect / update / eval (s) | updates (per seed) | ms/update "
             "| first test RMSE | target (wall) | paper (train) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    data = {}
    for env, env_seeds in jobs:
        runs = [run_training([f"+env={env}", f"seed={s}", *base], tmp / f"{env}-{s}") for s in env_seeds]
        data[env] = runs
        walls = [r["wall_s"] for r in runs]
        parts = "/".join(mean_std([r[k] for r in runs]) for k in ("time_collect_s", "time_update_s", "time_eval_s"))
        per_update = [1e3 * r["time_update_s"] / max(r["updates"], 1) for r in runs]
        met = "met" if max(walls) <= TARGETS[env] else "NOT met"
        lines.append(f"| {env} | {runs[0]['samples']} | {len(env_seeds)} | {mean_std(walls)} | "
                     f"{mean_std([r['train_time_s'] for r in runs])} | {parts} | {'/'.join(str(r['updates']) for r in runs)} | "
                     f"{mean_std(per_update)} | {mean_std([r['rmse'] for r in runs])} | <= {TARGETS[env]:.0f} s: {met} "
                     f"(every seed) | {PAPER[env]} |")
        print(lines[-1], flush=True)
    write_section("e2e", "\n".join(lines), data)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
