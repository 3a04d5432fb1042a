"""The exploration noise's shape (force or inertia) for the default recipe, chosen on validation alone.

The rule was fixed before its runs finished: on seeds the tables never use (3, 4, 5), run ``algo=llearn`` on the
2-DOF arm and the Crazyflie with ``algo.noise_shape=force`` and ``=inertia`` (``algo.ablations=[]``, the rest
default); ``inertia`` becomes the default when the geometric mean, over the six (env, seed) pairs, of validation
RMSE(inertia) / validation RMSE(force) is below 1. No test figure enters the choice, and none is reported here.

    python benchmarks/select_noise_shape.py [--write]            # the twelve runs, in this process
    python benchmarks/select_noise_shape.py --from DIR [--write] # runs already made: DIR/{env}-{shape}-s{seed}/
"""
from __future__ import annotations

import argparse
import json
import math
import tempfile
from pathlib import Path

from _report import command, machine, run_training, stamp, write_section

ENVS = ("arm2dof", "crazyflie")
SHAPES = ("force", "inertia")


def validation_rmse(run: Path | None, env: str, shape: str, seed: int) -> float:
    if run is not None and (run / "eval.json").exists():
        return float(json.loads((run / "eval.json").read_text())["validation"]["rmse"])
    out = Path(tempfile.mkdtemp(prefix=f"shape-{env}-{shape}-{seed}-"))
    result = run_training([f"+env={env}", "algo=llearn", f"seed={seed}", f"algo.noise_shape={shape}",
                           "algo.ablations=[]", "logger=none", "progress=false", "plot=false"], out)
    return float(result["validation"]["rmse"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[3, 4, 5])
    parser.add_argument("--from", dest="source", type=Path, default=None, help="folder of finished runs")
    parser.add_argument("--write", action="store_true")
    args = parser.parse_args()
    rows, ratios = [], []
    for env in ENVS:
        for seed in args.seeds:
            value = {shape: validation_rmse(None if args.source is None else args.source / f"{env}-{shape}-s{seed}",
                                            env, shape, seed) for shape in SHAPES}
            ratio = value["inertia"] / value["force"]
            ratios.append(ratio)
            rows.append(f"| {env} | {seed} | {value['force']:.4g} | {value['inertia']:.4g} | {ratio:.3f} |")
    mean = math.exp(sum(math.log(r) for r in ratios) / len(ratios))
    choice = "inertia" if mean < 1 else "force"
    lines = ["## The noise shape, chosen on validation (issues 7 and 8)", "",
             f"Command: `{command()}` — {stamp()} — {machine()}.",
             "The rule, fixed before the runs finished: on seeds no table uses, `algo=llearn` with each noise shape "
             "(`algo.ablations=[]`, the rest default); `inertia` becomes the default if the geometric mean of the "
             "validation RMSE ratios inertia / force is below 1. No test figure enters the choice.", "",
             "| env | seed | validation RMSE, force | validation RMSE, inertia | inertia / force |",
             "|---|---|---|---|---|", *rows, "",
             f"Geometric mean of the ratios: {mean:.4f}, so the default noise shape is **{choice}**."]
    markdown = "\n".join(lines)
    print(markdown)
    if args.write:
        write_section("noise-shape-selection", markdown, {"seeds": args.seeds, "ratios": ratios, "geometric_mean": mean,
                                                          "choice": choice})


if __name__ == "__main__":
    main()
