"""Issue 7's tables: L-Learning under the split protocol, with the ablations, on every test reference.

Each seed is one real training run (``protocol=split``, the default): the references in three roles, the gains from
the learned model, every plant step counted. Each run also scores the same law and gains on the true model
(oracle), on no model, on the untrained DeLaN and on a black-box MLP trained on the same data. The table marks
which test references discriminate (oracle >= 3x better than model-free in RMSE) and the gap each method closes.

    python benchmarks/protocol.py --env arm2dof            # 3 seeds, 10,000 plant steps
    python benchmarks/protocol.py --env crazyflie          # 3 seeds, 100,000 plant steps
    python benchmarks/protocol.py --env iiwa               # 3 seeds, 50,000 plant steps (issue 8's bar)
    python benchmarks/protocol.py --env planar3            # the 3-link planar arm, 10,000 plant steps (issue 8)
    python benchmarks/protocol.py --env planar5            # the 5-link planar arm, 20,000 plant steps (issue 8)
    python benchmarks/protocol.py --env arm2dof --quick    # 1 seed, 2,000 steps: a smoke check of the script
"""
from __future__ import annotations

import argparse
import json
import math
import statistics
import tempfile
from pathlib import Path

from _report import command, machine, mean_std, run_training, stamp, validation_fitted, write_section

ROWS = ("oracle", "modelfree", "untrained", "mlp", "llearn")
LABELS = {"oracle": "oracle (true model)", "modelfree": "model-free (D = C = G = 0)", "untrained": "untrained DeLaN",
          "mlp": "black-box MLP", "llearn": "**L-Learning**"}
# issue 7's acceptance: RMSE and ITAE ratios to the same-gains oracle on every test reference, gap closed on the
# discriminating ones; issue 8's for the iiwa: RMSE <= 1.5x the oracle's on its test suite
# and for the planar arms RMSE <= 1.5x and ITAE <= 3x on every test reference
ACCEPT = {"arm2dof": {"rmse": 1.3, "itae": 2.0, "gap": 0.8}, "crazyflie": {"gap": 0.8}, "iiwa": {"rmse": 1.5},
          "planar3": {"rmse": 1.5, "itae": 3.0}, "planar5": {"rmse": 1.5, "itae": 3.0}}
# each table's command line: the shipped env, and issue 8's size and budget for the planar arms
ENV_ARGS = {"planar3": ["+env=planar", "env.n_links=3"],
            "planar5": ["+env=planar", "env.n_links=5", "collector.total_frames=20000"]}
ISSUE = {"arm2dof": "issue 7", "crazyflie": "issue 7"}
DISCRIMINATES = 3.0


def gap_closed(method: float, modelfree: float, oracle: float) -> float:
    """``(log mf - log method) / (log mf - log oracle)``: 1 = the oracle, 0 = no better than no model."""
    if not math.isfinite(method):
        return -math.inf
    if not math.isfinite(modelfree):
        return 1.0 if math.isfinite(oracle) else math.nan
    denominator = math.log(modelfree) - math.log(oracle)
    return (math.log(modelfree) - math.log(method)) / denominator if denominator != 0 else math.nan


def _validation_data(runs: list[dict]) -> str:
    """Whether the runs fitted on their validation rollouts (``algo.store_validation``)."""
    fitted = {validation_fitted(r) for r in runs}
    if len(fitted) > 1:
        return "their rollouts held out of the fit in some runs and fitted on in others"
    return "its rollouts fitted on too" if fitted.pop() else "its rollouts counted but held out of the fit"


def runaway(runs: list[dict]) -> dict:
    """Issue 8's "no runaway": per seed, the iterations after the first whose mean validation RMSE is not finite (a
    validation rollout diverged); ``None`` for a run made before ``validation_history`` was recorded."""
    return {int(r["seed"]): None if "validation_history" not in r else
            [k for k, v in enumerate(r["validation_history"], start=1) if k > 1 and not math.isfinite(v)] for r in runs}


def runaway_line(found: dict) -> str:
    recorded = {s: its for s, its in found.items() if its is not None}
    if not recorded:
        return "No runaway: not recorded (runs made before `validation_history` existed)."
    bad = {s: its for s, its in recorded.items() if its}
    verdict = ("no validation rollout diverged after the first iteration on any seed" if not bad else
               "validation diverged after the first iteration: " + "; ".join(
                   f"seed {s} at iterations {its}" for s, its in bad.items()))
    missing = sorted(set(found) - set(recorded))
    return (f"No runaway (issue 8, from each run's `validation_history`): {verdict}"
            + (f" (not recorded for seeds {missing})" if missing else "") + ".")


def fit_line(runs: list[dict]) -> str:
    """Each seed's fit (``algo.refit``, the updates, and ``refit=fallback``'s rounds that refitted from the initial
    weights and kept the refit), from its eval.json."""
    refits = {r.get("refit", "not recorded") for r in runs}
    per_seed = "; ".join(
        f"seed {r['seed']}: {r['updates']} updates"
        + (f", {r['fallback_refits']} rounds refitted, {r['fallback_kept']} refits kept"
           if r.get("refit") == "fallback" else "") for r in runs)
    return f"Fit: `algo.refit` {', '.join(sorted(refits))} ({per_seed})."


def _median(values: list[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return statistics.median(finite) if len(finite) == len(values) else math.inf


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", choices=sorted(ACCEPT), default="arm2dof")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--extra", nargs="*", default=[], help="extra Hydra overrides for every run")
    parser.add_argument("--runs-dir", type=Path, default=None,
                        help="keep the runs here and reuse finished ones (eval.json present): several processes "
                             "with disjoint --seeds can fill it, then one call with every seed writes the table")
    parser.add_argument("--no-table", action="store_true", help="run the seeds, write nothing (with --runs-dir)")
    parser.add_argument("--name", default=None,
                        help="a diagnosis with --extra: its own section, protocol-ENV-NAME, titled with the overrides "
                             "(the default's table stays the env's)")
    args = parser.parse_args()
    extra = list(args.extra)
    if args.quick:
        args.seeds = [0]
        extra += ["collector.total_frames=2000", "collector.iterations=2", "algo.updates_per_iteration=20"]
    if args.no_table and args.runs_dir is None:
        parser.error("--no-table keeps nothing without --runs-dir")
    if (args.name is None) != (not args.extra):
        parser.error("--name and --extra go together: a table of other settings is a diagnosis, not the env's table")
    root = args.runs_dir / args.env if args.runs_dir else Path(tempfile.mkdtemp(prefix=f"protocol-{args.env}-"))
    env_args = ENV_ARGS.get(args.env, [f"+env={args.env}"])

    def run(seed: int) -> dict:
        out = root / f"seed{seed}"
        if args.runs_dir is not None and (out / "eval.json").exists():
            return json.loads((out / "eval.json").read_text())
        return run_training([*env_args, f"seed={seed}", "logger=none", "progress=false", "plot=false", *extra], out)

    runs = [run(s) for s in args.seeds]
    if args.no_table:
        return
    stability = [json.loads((root / f"seed{s}" / "stability.json").read_text()) for s in args.seeds]
    refs = runs[0]["test_trajectories"]
    table = {row: {ref: {m: [(r["test"] if row == "llearn" else r["ablations"][row])[ref][m] for r in runs]
                         for m in ("rmse", "itae")} for ref in refs} for row in ROWS}
    section = f"protocol-{args.env}" + (f"-{args.name}" if args.name else "")
    title = f" — a diagnosis, not the default: {' '.join(f'`{o}`' for o in extra)}" if args.name else ""
    data = {"machine": machine(), "date": stamp(), "command": command(), "seeds": args.seeds, "runs": runs,
            "stability": stability}
    first = runs[0]
    lines = [
        f"## The split protocol: {args.env} ({ISSUE.get(args.env, 'issue 8')}){title}", "",
        f"Command: `{data['command']}` — {data['date']} — {data['machine']}.",
        f"Seeds {args.seeds}; budget {first['samples']} plant steps per run, every one counted: "
        f"{first['identification_steps']} identification, {first['collected']} collected, "
        f"{first['validation_steps']} in validation rollouts. Trained on `{first['train_trajectory']}`, selected on "
        f"{first['validation_trajectory']} ({_validation_data(runs)}), scored on the test references below, none of "
        "which training or selection saw. Every row uses L-Learning's own final gains (from its learned model), so rows "
        "differ only in the model. "
        f"Wall time per run (all rows): {mean_std([r['wall_s'] for r in runs])} s. {fit_line(runs)}", "",
        "Per test reference: RMSE / ITAE (mean ± std over seeds); ratio = the method's median over the oracle's; gap "
        "closed = (log RMSE_mf - log RMSE) / (log RMSE_mf - log RMSE_oracle), on the medians. A reference "
        f"**discriminates** when the oracle's RMSE is at least {DISCRIMINATES:g}x below the model-free law's.", "",
    ]
    summary = {"discriminating": [], "not_discriminating": [], "acceptance": {}}
    accept = ACCEPT[args.env]
    for ref in refs:
        med = {row: {m: _median(table[row][ref][m]) for m in ("rmse", "itae")} for row in ROWS}
        ratio_mf = med["modelfree"]["rmse"] / med["oracle"]["rmse"]
        discriminating = ratio_mf >= DISCRIMINATES
        summary["discriminating" if discriminating else "not_discriminating"].append(ref)
        lines += [f"**{ref}** — oracle {ratio_mf:.3g}x better than model-free: "
                  f"{'discriminates' if discriminating else 'does not discriminate'}.", "",
                  "| row | RMSE | ITAE | RMSE / oracle | ITAE / oracle | gap closed |", "|---|---|---|---|---|---|"]
        for row in ROWS:
            rmse, itae = table[row][ref]["rmse"], table[row][ref]["itae"]
            r_ratio = med[row]["rmse"] / med["oracle"]["rmse"]
            i_ratio = med[row]["itae"] / med["oracle"]["itae"]
            gap = gap_closed(med[row]["rmse"], med["modelfree"]["rmse"], med["oracle"]["rmse"])
            lines.append(f"| {LABELS[row]} | {mean_std(rmse)} | {mean_std(itae)} | {r_ratio:.3g} | {i_ratio:.3g} | "
                         f"{gap:.2f} |")
        lines.append("")
        worst = {m: max(table["llearn"][ref][m][i] / table["oracle"][ref][m][i] for i in range(len(runs)))
                 for m in ("rmse", "itae")}
        gaps = [gap_closed(table["llearn"][ref]["rmse"][i], table["modelfree"][ref]["rmse"][i],
                           table["oracle"][ref]["rmse"][i]) for i in range(len(runs))]
        checks = {}
        if "rmse" in accept:
            checks[f"RMSE <= {accept['rmse']}x oracle"] = worst["rmse"] <= accept["rmse"]
        if "itae" in accept:
            checks[f"ITAE <= {accept['itae']}x oracle"] = worst["itae"] <= accept["itae"]
        if discriminating and "gap" in accept:
            checks[f"gap closed >= {accept['gap']}"] = min(gaps) >= accept["gap"]
        elif not discriminating:
            checks["no worse than model-free"] = all(
                table["llearn"][ref]["rmse"][i] <= table["modelfree"][ref]["rmse"][i] for i in range(len(runs)))
        summary["acceptance"][ref] = {"checks": checks, "worst_rmse_ratio": worst["rmse"],
                                      "worst_itae_ratio": worst["itae"], "min_gap_closed": min(gaps)}
    # generated from the figures above: which bars hold, seed by seed (worst seed)
    lines += ["Acceptance, every seed (generated from the figures above):", ""]
    for ref, result in summary["acceptance"].items():
        verdicts = ", ".join(f"{name}: {'met' if ok else 'NOT met'}" for name, ok in result["checks"].items())
        lines.append(f"- {ref}: {verdicts} (worst seed: RMSE {result['worst_rmse_ratio']:.3g}x, ITAE "
                     f"{result['worst_itae_ratio']:.3g}x the oracle's, gap closed {result['min_gap_closed']:.2f}).")
    mlp_wins = [ref for ref in refs if _median(table["mlp"][ref]["rmse"]) < _median(table["llearn"][ref]["rmse"])]
    lines += ["", f"Discriminating references: {summary['discriminating'] or 'none'}; not discriminating: "
                  f"{summary['not_discriminating'] or 'none'}. The black-box MLP ({first.get('mlp_parameters', '?')} "
                  f"parameters) beats L-Learning's median RMSE on: {mlp_wins or 'none'}.",
              "", "Stability report (`stability.json`: the Lyapunov decrease measured along the plant's test rollouts, "
                  "docs/protocol.md): " + "; ".join(
                      f"seed {s}: {'passed' if st['passed'] else 'failed'}, V fell on {st['v_decrease_share']:.0%} of "
                      f"{st['steps_above_floor']} steps above the floor (true model: "
                      f"{st['true_model_v_decrease_share']:.0%}), D-hat eigenvalues {st['min_eig_mass_matrix']:.3g} to "
                      f"{st['max_eig_mass_matrix']:.3g}" for s, st in zip(args.seeds, stability)) + "."]
    summary["runaway"] = runaway(runs)
    lines += ["", runaway_line(summary["runaway"])]
    data["summary"] = summary
    write_section(section, "\n".join(lines), data)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
