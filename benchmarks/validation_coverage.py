"""Validation references one by one: a selection's finished runs scored on a sine and on a point-to-point member.

A diagnosis, not a selection (issues 7 and 8). ``select_setting.py`` decides on ``eval.json``'s validation RMSE,
the mean over the run's validation suite (by default the joint tasks' is ``validation_sine`` alone: one member of
the sine family, which cannot show how the workspace is covered). This script takes the runs
of such a selection (``DIR/{env}-{label}-s{seed}/``, each with its ``checkpoint.pt``: the model the run kept) and
scores each kept controller, with its own final gains, on ``validation_sine`` and on ``validation_move`` (the task's
named references; ``validation_move`` is one fixed member, seed 1000, of the point-to-point half of ``random_mix``:
four rest-to-rest moves between waypoints uniform in the box that family fills). Neither reference is a test
reference, and no figure here changes a default.

    python benchmarks/validation_coverage.py --from DIR --labels sine mix \\
        --envs arm2dof planar3=planar:env.n_links=3 iiwa --section validation-coverage
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from _report import command, machine, stamp, write_section
from omegaconf import OmegaConf

from llearn_torchrl.checkpoint import load_controller
from llearn_torchrl.envs import TrajectoryStack
from llearn_torchrl.evaluation import evaluate_suite

REFERENCES = ("validation_sine", "validation_move")


def score(run: Path) -> dict[str, float]:
    """RMSE of the run's kept controller on ``validation_sine`` and ``validation_move`` (its own task, built from
    the run's saved config as the run built it), and the run's own validation suite (``selected_on``)."""
    from hydra.utils import instantiate

    if not (run / "checkpoint.pt").exists():
        raise SystemExit(f"validation_coverage: no checkpoint.pt in {run} (expected a finished training run).")
    cfg = OmegaConf.load(run / ".hydra" / "config.yaml")
    task = instantiate(cfg.env.task, _convert_="all")
    controller, _ = load_controller(run / "checkpoint.pt")
    references = TrajectoryStack({name: task.reference(name) for name in REFERENCES})
    env = task.env(references, batch_size=2, max_tracking_error=None)
    try:
        metrics = evaluate_suite(controller.wrap_env(env), controller).metrics
    finally:
        env.close()
    selected_on = json.loads((run / "eval.json").read_text())["validation_trajectory"]
    return {**{name: float(metrics[name]["rmse"]) for name in references.names}, "selected_on": selected_on}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--from", dest="source", type=Path, required=True, help="folder of finished runs")
    parser.add_argument("--labels", nargs=2, required=True, metavar=("BASELINE", "CANDIDATE"))
    parser.add_argument("--envs", nargs="+", required=True, help="NAME or NAME=ENV:OVERRIDE,... (the run folders')")
    parser.add_argument("--seeds", type=int, nargs="+", default=[3, 4, 5])
    parser.add_argument("--section", default="validation-coverage")
    parser.add_argument("--write", action="store_true")
    args = parser.parse_args()
    base, cand = args.labels
    rows, ratios, suites = [], {}, set()
    for spec in args.envs:
        env = spec.partition("=")[0]
        for seed in args.seeds:
            a, b = (score(args.source / f"{env}-{label}-s{seed}") for label in args.labels)
            suites |= {tuple(a.pop("selected_on")), tuple(b.pop("selected_on"))}
            r = {k: b[k] / a[k] for k in a}
            for k, v in r.items():
                ratios.setdefault((env, k), []).append(v)
            rows.append(f"| {env} | {seed} | {a['validation_sine']:.4g} | {b['validation_sine']:.4g} | "
                        f"{r['validation_sine']:.3f} | {a['validation_move']:.4g} | {b['validation_move']:.4g} | "
                        f"{r['validation_move']:.3f} |")
    geo = {key: math.exp(sum(map(math.log, xs)) / len(xs)) for key, xs in ratios.items()}
    envs = list(dict.fromkeys(env for env, _ in geo))
    selected = " or ".join(f"`{list(suite)}`" for suite in sorted(suites))
    lines = [f"## Validation references, one by one: {base} and {cand} runs selected on {selected}", "",
             f"Command: `{command()}` — {stamp()} — {machine()}.",
             "A diagnosis, not a selection: each finished run's kept controller (its own final gains) scored on "
             f"`validation_sine` and on `validation_move` one by one (the runs selected on {selected}; "
             "`validation_move` is a fixed member, seed 1000, "
             "of `random_mix`'s point-to-point half: four rest-to-rest moves between waypoints uniform in the box it "
             "fills). Neither is a test reference; no default is chosen from this table.", "",
             f"| env | seed | validation_sine, {base} | validation_sine, {cand} | ratio | validation_move, {base} | "
             f"validation_move, {cand} | ratio |", "|---|---|---|---|---|---|---|---|", *rows, "",
             f"Geometric mean of the {cand} / {base} ratios per env: "
             + "; ".join(f"{env} {geo[(env, 'validation_sine')]:.3f} on validation_sine, "
                         f"{geo[(env, 'validation_move')]:.3f} on validation_move" for env in envs) + "."]
    markdown = "\n".join(lines)
    print(markdown)
    if args.write:
        write_section(args.section, markdown, {"labels": args.labels, "envs": args.envs, "seeds": args.seeds,
                                                "ratios": {f"{e}/{k}": v for (e, k), v in ratios.items()},
                                                "geometric_means": {f"{e}/{k}": v for (e, k), v in geo.items()}})


if __name__ == "__main__":
    main()
