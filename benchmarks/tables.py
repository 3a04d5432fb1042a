"""Issue 4: the paper's Tables 3 and 4 rerun side by side — L-Learning, PID (DE), SAC, TD3 (TorchRL and SB3), oracle.

Every row is a real run of ``python -m llearn_torchrl.train`` in its own directory under ``--runs``; a row whose
``eval.json`` exists is not run again and one interrupted with a ``state.pt`` continues from it (``resume=true``), so
a long table is finished across several sittings (``--max-frames`` runs the cheap rows first). The table is
rewritten in docs/results.md after every finished run, rows not yet run marked. Each finished run's figures are kept in
benchmarks/results/table-ENV.json and its seed-0 tracking rollout under benchmarks/results/rollouts/ENV/, both
committed, so a checkout without the run directories (a fresh clone, another machine) renders the same table and
plots, and adds new runs to them.

    python benchmarks/tables.py --env arm2dof --jobs 2                  # the full arm table
    python benchmarks/tables.py --env arm2dof --max-frames 10000        # only the rows up to 10k samples
    python benchmarks/tables.py --env crazyflie --quick                 # smoke check: tiny budgets, one seed
    python benchmarks/tables.py --env arm2dof --render-only             # rewrite the table from finished runs
    python benchmarks/tables.py --env crazyflie --only-missing          # run only the rows not recorded yet
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import statistics
import subprocess
import sys
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import _report
import torch
from _report import ROOT, command, machine, mean_std, stamp, write_section
from tensordict import TensorDict

from llearn_torchrl.plotting import plot_tracking

# (algo, trajectory, samples, seeds) per the paper's tables; samples None = no budget (PID, oracle)
SEEDS3, SEED1 = (0, 1, 2), (0,)
TABLES = {
    "arm2dof": {
        "trajectories": ("sine", "quintic"),
        "rows": [("oracle", t, None, SEED1) for t in ("sine", "quintic")]
        + [(a, t, 10_000, SEEDS3) for t in ("sine", "quintic") for a in ("llearn", "sac", "td3", "sb3_sac", "sb3_td3")]
        + [("pid", t, None, SEEDS3) for t in ("sine", "quintic")]
        + [(a, "sine", 50_000, SEEDS3) for a in ("sac", "td3")] + [(a, "quintic", 30_000, SEEDS3) for a in ("sac", "td3")],
        "paper": {("llearn", "sine", 10_000): (0.009, 1.561, "1 min 10 s"), ("pid", "sine", None): (0.022, 4.152, "-"),
                  ("sac", "sine", 10_000): (0.225, 45.047, "1 min 55 s"),
                  ("sac", "sine", 50_000): (0.021, 3.919, "10 min 49 s"),
                  ("td3", "sine", 10_000): (0.412, 81.364, "1 min 13 s"), ("td3", "sine", 50_000): (0.029, 5.409, "9 min 30 s"),
                  ("llearn", "quintic", 10_000): (0.007, 0.259, "1 min 10 s"), ("pid", "quintic", None): (0.018, 1.013, "-"),
                  ("sac", "quintic", 10_000): (0.142, 7.492, "2 min 54 s"),
                  ("sac", "quintic", 30_000): (0.023, 1.202, "7 min 9 s"),
                  ("td3", "quintic", 10_000): (0.114, 5.557, "1 min 17 s"),
                  ("td3", "quintic", 30_000): (0.035, 1.575, "4 min 3 s")},
    },
    "crazyflie": {
        "trajectories": ("step", "sine"),
        "rows": [("oracle", t, None, SEED1) for t in ("step", "sine")]
        + [(a, t, 100_000, SEEDS3) for t in ("step", "sine") for a in ("llearn", "sac", "td3", "sb3_sac", "sb3_td3")]
        + [("pid", t, None, SEEDS3) for t in ("step", "sine")]
        + [(a, t, 250_000, SEED1) for t in ("step", "sine") for a in ("sac", "td3")] + [("td3", "sine", 500_000, SEED1)],
        "paper": {("llearn", "step", 100_000): (0.107, 1.705, "5 min 11 s"), ("pid", "step", None): (0.098, 2.195, "-"),
                  ("sac", "step", 100_000): (0.156, 6.914, "22 min 6 s"),
                  ("sac", "step", 250_000): (0.090, 3.255, "51 min 28 s"),
                  ("td3", "step", 100_000): (0.218, 9.955, "14 min 33 s"),
                  ("td3", "step", 250_000): (0.101, 4.236, "46 min 17 s"),
                  ("llearn", "sine", 100_000): (0.007, 0.392, "5 min 11 s"), ("pid", "sine", None): (0.048, 2.397, "-"),
                  ("sac", "sine", 100_000): (0.054, 2.852, "22 min 49 s"),
                  ("sac", "sine", 250_000): (0.023, 1.258, "51 min 28 s"),
                  ("td3", "sine", 100_000): (0.196, 9.816, "14 min 6 s"), ("td3", "sine", 250_000): (0.172, 7.321, "38 min 33 s"),
                  ("td3", "sine", 500_000): (0.057, 2.548, "65 min 27 s")},
    },
}
NAMES = {"llearn": "**L-Learning**", "oracle": "Oracle (true model)", "pid": "PID (DE)", "sac": "SAC (TorchRL)",
         "td3": "TD3 (TorchRL)", "sb3_sac": "SAC (SB3)", "sb3_td3": "TD3 (SB3)"}


def _key(algo, traj, frames, seed) -> str:
    return f"{algo}-{traj}-{frames or 'na'}-s{seed}"


def _run(env: str, runs: Path, algo: str, traj: str, frames, seed: int, quick: bool) -> None:
    out = runs / _key(algo, traj, frames, seed)
    if (out / "eval.json").exists():
        return
    overrides = [f"+env={env}", "protocol=paper", f"algo={algo}", f"env.trajectory={traj}", f"seed={seed}", "logger=csv",
                 "progress=false",
                 f"hydra.run.dir={out}"]
    if frames is not None:
        overrides.append(f"collector.total_frames={frames}")
    if (out / "state.pt").exists() and algo != "pid":  # an interrupted row continues from its last checkpoint
        overrides.append("resume=true")
    if quick and algo == "pid":
        overrides += ["algo.popsize=2", "algo.maxiter=1"]
    if quick and algo in ("llearn",):
        overrides.append("env.paper.iterations=2")
    env_vars = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "WANDB_MODE": "offline"}
    proc = subprocess.run([sys.executable, "-m", "llearn_torchrl.train", *overrides], env=env_vars,
                          capture_output=True, text=True)
    if proc.returncode != 0:
        print(f"FAILED {out.name}:\n{proc.stderr[-2000:]}", file=sys.stderr)


def _stats(values):
    if not values:
        return "not run yet"
    return mean_std(values)


_LOCK = threading.Lock()


def render(env: str, runs: Path, rows, quick: bool) -> None:
    with _LOCK:
        _render(env, runs, rows, quick)


def _recorded(env: str) -> dict:
    """Run key -> the eval.json the results page was last written from (empty if it has not been written)."""
    path = _report.RESULTS_DIR / f"table-{env}.json"
    if not path.exists():
        return {}
    data = json.loads(path.read_text())["runs"]
    return {row.removesuffix("-sall") + f"-s{r['seed']}": r for row, results in data.items() for r in results}


def _result(runs: Path, key: str, recorded: dict) -> dict | None:
    path = runs / key / "eval.json"
    return json.loads(path.read_text()) if path.exists() else recorded.get(key)


def _rollout(runs: Path, store: Path | None, key: str) -> Path | None:
    """A run's tracking rollout: from its run directory (copied into ``store`` to keep), else the kept copy."""
    path = runs / key / "rollout.pt"
    if store is None:
        return path if path.exists() else None
    kept = store / f"{key}.pt"
    if path.exists():
        store.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(path, kept)
    return kept if kept.exists() else None


def _render(env: str, runs: Path, rows, quick: bool) -> None:
    spec = TABLES[env]
    # a quick table is a smoke check of tiny budgets: it neither reads nor keeps the real table's runs
    recorded = {} if quick else _recorded(env)
    store = None if quick else _report.RESULTS_DIR / "rollouts" / env
    docs = runs if quick else _report.RESULTS_MD.parent
    lines = [f"## Table: {env} — every method side by side (issue 4)", "",
             f"Command: `{command()}` — {stamp()} — {machine()}."
             + (" QUICK MODE: tiny budgets, not the real figures." if quick else ""),
             "Mean ± standard deviation over the seeds listed; time = collection + training (the paper's). "
             "'not run yet' rows are part of the table but have not been run on this machine yet. The paper's SAC and "
             "TD3 are SB3's, so its figures stand beside both implementations.", "",
             "| Method | Trajectory | Samples | Seeds | RMSE | ITAE | Time (s) | paper RMSE / ITAE / time |",
             "|---|---|---|---|---|---|---|---|"]
    data = {}
    for algo, traj, frames, seeds in rows:
        results = [r for r in (_result(runs, _key(algo, traj, frames, s), recorded) for s in seeds) if r is not None]
        data[_key(algo, traj, frames, "all")] = results
        paper = spec["paper"].get((algo.removeprefix("sb3_"), traj, frames), ("-", "-", "-"))
        done = f"{len(results)}/{len(seeds)}" + (" (one seed)" if len(seeds) == 1 and algo not in ("oracle",) else "")
        lines.append(f"| {NAMES[algo]} | {traj} | {frames or '-'} | {done} | {_stats([r['rmse'] for r in results])} | "
                     f"{_stats([r['itae'] for r in results])} | {_stats([r['train_time_s'] for r in results])} | "
                     f"{paper[0]} / {paper[1]} / {paper[2]} |")
    lines += ["", "Samples SAC and TD3 need before every seed is at or below L-Learning's mean RMSE "
              "(within this table's budgets):"]
    images = []
    for traj in spec["trajectories"]:
        ref = [r["rmse"] for (a, t, f, _s) in rows if a == "llearn" and t == traj for r in data[_key(a, t, f, "all")]]
        if not ref:
            continue
        target = statistics.mean(r for r in ref if math.isfinite(r)) if any(math.isfinite(r) for r in ref) else math.inf
        for algo in ("sac", "td3", "sb3_sac", "sb3_td3"):
            budgets = sorted(f for (a, t, f, _s) in rows if a == algo and t == traj and data[_key(a, t, f, "all")])
            reached = [f for f in budgets if all(r["rmse"] <= target for r in data[_key(algo, traj, f, "all")])]
            if budgets:
                lines.append(f"- {traj}, {NAMES[algo]}: " + (f"{reached[0]} samples" if reached else
                             f"not reached within {budgets[-1]} samples (L-Learning {target:.4g})"))
        largest = {}  # each method's largest budget on this trajectory whose seed-0 rollout is at hand
        for algo, t, frames, seeds in rows:
            path = _rollout(runs, store, _key(algo, t, frames, seeds[0])) if t == traj else None
            if path is not None and (algo not in largest or (frames or 0) > (largest[algo][0] or 0)):
                largest[algo] = (frames, path)
        name = f"overlay_{env}_{traj}.png"
        finished = {a for (a, t, f, _s) in rows if t == traj and data[_key(a, t, f, "all")]}
        if finished - set(largest) and (docs / name).exists():
            # redrawing now would drop methods from the figure: keep it until their rollouts are at hand again
            print(f"{name} kept: no seed-0 rollout at hand for {sorted(finished - set(largest))}", file=sys.stderr)
        elif largest:
            plot = {NAMES[algo].strip("*") + (f" {frames}" if frames else ""): TensorDict(torch.load(path, weights_only=False))
                    for algo, (frames, path) in largest.items()}
            plot_tracking(plot, docs / name, title=f"{env} / {traj}: every method, seed 0, largest budget")
        if (docs / name).exists():
            images.append(f"![{env} / {traj}: every method against the reference]({name})")
    if images:
        lines += ["", "Every method against the reference (seed 0, each method's largest budget whose rollout was at hand "
                  "when the figure was drawn: the legend gives each budget; Figs. 3-4 of the paper):",
                  *(line for image in images for line in ("", image))]
    if quick:  # a smoke check of the script: printed, never written into the results page
        (runs / "table.md").write_text("\n".join(lines))
    else:
        write_section(f"table-{env}", "\n".join(lines), {"runs": data})


def _todo(rows, max_frames: int | None, algos: list[str] | None, skip) -> list[tuple]:
    """The (algo, trajectory, frames, seed) runs to do: within ``max_frames`` and ``algos``, less the ``skip`` keys."""
    return [(a, t, f, s) for a, t, f, seeds in rows for s in seeds
            if (max_frames is None or (f or 0) <= max_frames) and (algos is None or a in algos)
            and _key(a, t, f, s) not in skip]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", choices=sorted(TABLES), default="arm2dof")
    parser.add_argument("--runs", type=Path, default=None, help="run directories (default benchmarks/runs/ENV)")
    parser.add_argument("--max-frames", type=int, default=None, help="only rows with at most this budget")
    parser.add_argument("--algos", nargs="*", default=None)
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--render-only", action="store_true", help="rewrite the table from the runs already done")
    parser.add_argument("--only-missing", action="store_true",
                        help="skip the rows recorded in benchmarks/results/table-ENV.json even where their run "
                             "directories are gone (finish a table on a fresh checkout instead of rerunning it)")
    args = parser.parse_args()
    rows = TABLES[args.env]["rows"]
    if args.quick:
        rows = [(a, t, None if f is None else 2000, SEED1) for a, t, f, _ in rows
                if f is None or f == min(ff for aa, tt, ff, _ in rows if ff is not None)]
    runs = args.runs or ROOT / "benchmarks" / "runs" / (args.env + ("-quick" if args.quick else ""))
    skip = _recorded(args.env) if args.only_missing and not args.quick else {}
    todo = [] if args.render_only else _todo(rows, args.max_frames, args.algos, skip)
    runs.mkdir(parents=True, exist_ok=True)  # the quick table is written there before any run has made it
    render(args.env, runs, rows, args.quick)
    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        for _ in pool.map(lambda job: (_run(args.env, runs, *job, args.quick), render(args.env, runs, rows, args.quick)),
                          todo):
            pass
    print((runs / "table.md").read_text() if args.quick else _report.RESULTS_MD.read_text())


if __name__ == "__main__":
    main()
