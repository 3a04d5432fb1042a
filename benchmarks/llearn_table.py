"""The L-Learning table of one system: L-Learning at its budget vs the oracle, the paper and the acceptance bar.

Used by ``arm.py`` (issue 2) and ``crazyflie.py`` (issue 3); each row is a real training run, nothing typed in.
"""
from __future__ import annotations

import tempfile
from pathlib import Path

from _report import command, machine, mean_std, run_training, stamp, write_section


def run_table(*, env: str, title: str, note: str, trajectories: list[str], seeds: list[int], frames: int,
              sweep: list[int], paper: dict, accept: dict, extra: list[str], section: str,
              oracle_variants: dict[str, list[str]]) -> dict:
    """Train and evaluate; write the ``section`` of docs/results.md; return the raw figures.

    Args:
        oracle_variants: label -> extra overrides of an oracle row (the first one is the 1.1x reference).
    """
    tmp = Path(tempfile.mkdtemp(prefix=f"{env}-bench-"))
    base = [f"+env={env}", "protocol=paper", "logger=none", "progress=false", "plot=false"]
    data: dict = {"machine": machine(), "date": stamp(), "command": command(), "rows": {}, "efficiency": []}
    lines = [
        f"## {title}", "",
        f"Command: `{data['command']}` — {data['date']} — {data['machine']}.",
        f"Seeds {seeds}; budget {frames} samples (control steps collected). Time = collection + model updates (the",
        "paper's definition); the per-iteration tracking tests are listed separately.", note, "",
        "| Method | Trajectory | Samples | RMSE | ITAE | Time (s) | collect / update / eval (s) | acceptance "
        "| paper (RMSE / ITAE / time) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for traj in trajectories:
        oracles = {label: run_training([*base, "algo=oracle", f"env.trajectory={traj}", *extra, *ov],
                                       tmp / f"oracle-{traj}-{i}") for i, (label, ov) in enumerate(oracle_variants.items())}
        reference = next(iter(oracles.values()))

        def train(budget, seed, traj=traj):
            return run_training([*base, f"env.trajectory={traj}", f"seed={seed}", f"collector.total_frames={budget}",
                                 *extra], tmp / f"llearn-{traj}-{budget}-{seed}")

        runs = [train(frames, s) for s in seeds]
        rmse, itae = [r["rmse"] for r in runs], [r["itae"] for r in runs]
        parts = "/".join(mean_std([r[k] for r in runs]) for k in ("time_collect_s", "time_update_s", "time_eval_s"))
        ok_r, ok_i = accept[traj]
        passed = all(r <= ok_r for r in rmse) and all(i <= ok_i for i in itae)
        for label, o in oracles.items():
            lines.append(f"| {label} | {traj} | - | {o['rmse']:.4g} | {o['itae']:.4g} | - | - | bar | - |")
        p = paper[traj]
        lines.append(
            f"| **L-Learning** | {traj} | {frames} | {mean_std(rmse)} | {mean_std(itae)} | "
            f"{mean_std([r['train_time_s'] for r in runs])} | {parts} | {'met' if passed else 'NOT met'} "
            f"(RMSE <= {ok_r}, ITAE <= {ok_i}, every seed) | {p[0]} / {p[1]} / {p[2]} |"
        )
        by_budget = {b: [train(b, s)["rmse"] for s in seeds] for b in sweep}
        by_budget[frames] = rmse
        within = [b for b in sorted(by_budget) if max(by_budget[b]) <= 1.1 * reference["rmse"]]
        data["rows"][traj] = {"oracles": oracles, "llearn": runs, "sweep_rmse": by_budget, "within_1.1x": within[:1]}
        data["efficiency"].append(
            f"- {traj}: RMSE (worst seed) by budget: "
            + ", ".join(f"{b}: {max(v):.4g}" for b, v in sorted(by_budget.items()))
            + f"; first oracle row x1.1 = {1.1 * reference['rmse']:.4g}; smallest budget within 1.1x of it on every seed: "
            + (f"**{within[0]}**" if within else "none of these")
        )
    lines += ["", "Sample efficiency:", *data["efficiency"]]
    write_section(section, "\n".join(lines), data)
    print("\n".join(lines))
    return data
