"""A table of finished training runs, read off their ``eval.json``: what a set of overrides did, side by side.

For each run directory (``hydra.run.dir`` of ``python -m llearn_torchrl.train ...``) it reports the run's own
overrides (``.hydra/overrides.yaml``, less logging and output settings), the validation RMSE, the selected
iteration, the energy unit the selected model ends with (``-`` where eval.json predates it), the wall time and,
per test reference, the RMSE and ITAE over the oracle's under the run's final gains (``ablations.oracle``), with
their geometric mean. The ablation rows (model-free, untrained DeLaN, black-box MLP) are summarised by the
geometric mean of their RMSE ratios, and a reference is marked discriminating (``*``) where the oracle tracks at
least 3x better than the model-free law. Nothing is rerun: the figures are the runs'. ``--write`` puts the table
into section ``--section`` of docs/results.md and the runs' eval.json files into its JSON.

    python -m llearn_torchrl.train +env=planar env.n_links=5 collector.total_frames=20000 hydra.run.dir=runs/a
    python -m llearn_torchrl.train +env=planar env.n_links=5 collector.total_frames=20000 algo.noise_shape=inertia \\
        hydra.run.dir=runs/b
    python benchmarks/runs_table.py runs/a runs/b --section my-runs --title "What noise_shape changes" [--write]
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import yaml
from _report import command, geomean, machine, stamp, write_section

QUIET = ("logger=", "progress=", "plot=", "hydra.run.dir=")
ABLATION_ROWS = ("modelfree", "untrained", "mlp")


def overrides(run: Path) -> str:
    path = run / ".hydra" / "overrides.yaml"
    given = yaml.safe_load(path.read_text()) if path.exists() else []
    return " ".join(o for o in given if not o.startswith(QUIET)) or "(defaults)"


def summarise(run: Path) -> dict:
    """The figures of one run; raises with the path when it has no finished ``eval.json``."""
    path = run / "eval.json"
    if not path.exists():
        raise FileNotFoundError(f"{run}: no eval.json (a finished training run's directory was expected)")
    result = json.loads(path.read_text())
    oracle = result.get("ablations", {}).get("oracle")
    if not oracle:
        raise ValueError(f"{path}: no ablations.oracle, so no ratio can be formed (run with algo.ablations=[oracle,...])")
    names = list(result["test"])
    ratio = {k: result["test"][k]["rmse"] / oracle[k]["rmse"] for k in names}
    itae = {k: result["test"][k]["itae"] / oracle[k]["itae"] for k in names}
    modelfree = result["ablations"].get("modelfree", {})
    rows = {row: geomean([result["ablations"][row][k]["rmse"] / oracle[k]["rmse"] for k in names])
            for row in ABLATION_ROWS if row in result["ablations"]}
    return {
        "run": str(run), "overrides": overrides(run), "env": result["env"], "seed": result["seed"],
        "samples": result["samples"], "validation_rmse": result["validation"]["rmse"],
        "selected_iteration": result.get("selected_iteration"), "wall_s": result.get("wall_s"),
        "energy_unit": result.get("energy_unit"),
        "ratio": ratio, "itae_ratio": itae, "geometric_mean": geomean(ratio.values()),
        "ablations": rows,
        "discriminating": {k: bool(modelfree) and modelfree[k]["rmse"] >= 3 * oracle[k]["rmse"] for k in names},
        "eval": result,
    }


def render(runs: list[dict], title: str) -> str:
    names = list(dict.fromkeys(k for r in runs for k in r["ratio"]))
    mark = {k: "*" if any(r["discriminating"].get(k) for r in runs) else "" for k in names}
    head = " | ".join(f"{k}{mark[k]}" for k in names)
    fmt = lambda v: "-" if v is None else f"{v:.3g}" if math.isfinite(v) else "inf"  # noqa: E731 (-: not in that run)
    lines = [
        f"## {title}", "",
        f"Command: `{command()}` — {stamp()} — {machine()} (the runs' own machine facts are in their eval.json). "
        "Each row is one finished run, labelled by its overrides of `python -m llearn_torchrl.train`. Ratio: the run's "
        "test RMSE (and ITAE) over the true model's under the run's final gains; geo: their geometric mean. The "
        "ablation columns are the geometric means of the same ratio for the same law and gains with no model, an "
        "untrained DeLaN and the black-box MLP. `*`: the reference discriminates in at least one run (the oracle at "
        "least 3x better than the model-free law). Plant steps: the runs' `samples`, validation included.", "",
        f"| overrides | seed | plant steps | validation RMSE | selected | energy unit | wall (s) | RMSE / oracle: {head} | geo | "
        f"ITAE / oracle: {head} | model-free | untrained | MLP |",
        "|---|---|---|---|---|---|---|" + "---|" * len(names) + "---|" + "---|" * len(names) + "---|---|---|",
    ]
    for r in runs:
        cells = [fmt(r["ratio"].get(k)) for k in names] + [fmt(r["geometric_mean"])]
        cells += [fmt(r["itae_ratio"].get(k)) for k in names]
        cells += [fmt(r["ablations"].get(row)) if row in r["ablations"] else "-" for row in ABLATION_ROWS]
        lines.append(f"| `{r['overrides']}` | {r['seed']} | {r['samples']} | {r['validation_rmse']:.3g} | "
                     f"{r['selected_iteration']} | {fmt(r['energy_unit'])} | {fmt(r['wall_s'])} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+", help="finished training runs' directories")
    parser.add_argument("--section", default="runs", help="the results.md section to write (with --write)")
    parser.add_argument("--title", default="Training runs side by side")
    parser.add_argument("--write", action="store_true", help="write the table to docs/results.md")
    args = parser.parse_args()
    runs = [summarise(run) for run in args.runs]
    text = render(runs, args.title)
    print(text)
    if args.write:
        write_section(args.section, text, {"runs": runs, "machine": machine(), "date": stamp()})


if __name__ == "__main__":
    main()
