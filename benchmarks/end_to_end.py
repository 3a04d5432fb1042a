"""The wait a user sees: wall time of the default training command, start to eval.json (issues 6 and 11).

Each run is the default of its env (``protocol=split``: identification, collection, validation rollouts, updates, the
test suite with the ablation rows, the plots off). ``wall_s`` is the run's own start-to-finish (process start-up,
about 5 s of imports, is not in it); ``train_time_s`` is collection + updates (the paper's definition); the phases
break it down, with the test RMSE so speed is not bought with accuracy.

    python benchmarks/end_to_end.py                     # arm (3 seeds), Crazyflie and iiwa (1 seed each)
    python benchmarks/end_to_end.py --protocol paper    # the paper's setting, as issue 6 measured it
    python benchmarks/end_to_end.py --compare-eager     # each run also with algo.loss.compile=false, interleaved
    python benchmarks/end_to_end.py --skip arm2dof crazyflie --iiwa-seeds 0 1 2 --section e2e-iiwa  # one plant's rows

The runs start from an empty ``torch.compile`` cache, as a new user's first run does: the first run that compiles the
DeLaN loss (``algo.loss.compile=auto``) pays the full compile, later runs of the same shapes load what it left.
"""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from _report import command, machine, mean_std, run_training, stamp, write_section
from torch._inductor.utils import fresh_cache

TARGETS = {"arm2dof": 15.0, "crazyflie": 60.0, "iiwa": 300.0}  # seconds of wall time, issue 11
PAPER = {"arm2dof": "1 min 10 s", "crazyflie": "5 min 11 s", "iiwa": "-"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--crazyflie-seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--iiwa-seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--protocol", choices=["split", "paper"], default="split")
    parser.add_argument("--skip", nargs="*", default=[], choices=sorted(TARGETS))
    parser.add_argument("--section", default="e2e", help="the docs/results.md section the table fills")
    parser.add_argument("--compare-eager", action="store_true",
                        help="run each seed also with algo.loss.compile=false (before it), as a row of its own")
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
             "ablation's fit and the test suite. ms/update includes the loss's compile (algo.loss.compile=auto: every "
             "default run compiles it); the table starts from an empty compile cache, so the first run of each shape "
             "pays the whole compile" + (", and each seed's eager run (compile=false) went just before its compiled "
             "one" if args.compare_eager else "") + ".", "",
             "| env | plant steps | seeds | wall (s) | wall per seed (s) | train (s) | collect / update / eval (s) "
             "| updates (per seed) | ms/update | first test RMSE | target (wall) | paper (train) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    variants = {"": []} if not args.compare_eager else {" (compile=false)": ["algo.loss.compile=false"], "": []}
    data = {}
    with fresh_cache():
        for env, env_seeds in jobs:
            runs = {label: [] for label in variants}
            for s in env_seeds:  # the variants interleaved seed by seed, so a slow spell of the machine hits both
                for label, extra in variants.items():
                    runs[label].append(run_training([f"+env={env}", f"seed={s}", *base, *extra],
                                                    tmp / f"{env}{label.strip(' ()').replace('=', '-')}-{s}"))
            for label, env_runs in runs.items():
                data[env + label] = env_runs
                lines.append(_row(env + label, env, env_runs))
                print(lines[-1], flush=True)
    write_section(args.section, "\n".join(lines), data)
    print("\n".join(lines))


def _row(name: str, env: str, runs: list[dict]) -> str:
    walls = [r["wall_s"] for r in runs]
    parts = "/".join(mean_std([r[k] for r in runs]) for k in ("time_collect_s", "time_update_s", "time_eval_s"))
    per_update = [1e3 * r["time_update_s"] / max(r["updates"], 1) for r in runs]
    met = "met" if max(walls) <= TARGETS[env] else "NOT met"
    return (f"| {name} | {runs[0]['samples']} | {len(runs)} | {mean_std(walls)} | {'/'.join(f'{w:.1f}' for w in walls)} | "
            f"{mean_std([r['train_time_s'] for r in runs])} | {parts} | {'/'.join(str(r['updates']) for r in runs)} | "
            f"{mean_std(per_update)} | {mean_std([r['rmse'] for r in runs])} | <= {TARGETS[env]:.0f} s: {met} "
            f"(every seed) | {PAPER[env]} |")


if __name__ == "__main__":
    main()
