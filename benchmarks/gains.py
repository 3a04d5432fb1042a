"""The tracking controller's gains on the true model: RMSE / ITAE of the oracle over a grid of Lambda, H and A.

The oracle (eq. 19 on the plant's own model) is the limit L-Learning approaches, so the grid shows what the fixed gains
of ``configs/env/<env>.yaml`` leave on the table at the 48 Hz control rate, with no learning in the way. One gain set
serves every trajectory (the PID baseline, by contrast, is DE-tuned per trajectory).

    python benchmarks/gains.py                                   # Crazyflie: Lambda x H grid, plus A at the default
    python benchmarks/gains.py --Lambda 25 50 --H 3e-4 --A none 100
    python benchmarks/gains.py --quick                           # two points, a smoke check of the script
"""
from __future__ import annotations

import argparse
import itertools
import tempfile
from pathlib import Path

from _report import ROOT, command, machine, run_training, stamp, write_section
from omegaconf import OmegaConf


def _gain(text: str):
    return None if text.lower() in ("none", "null") else float(text)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="crazyflie", choices=["crazyflie", "arm2dof"])
    parser.add_argument("--trajectories", nargs="+", default=None, help="default: both of the env's")
    parser.add_argument("--Lambda", type=float, nargs="+", default=[25.0, 30.0, 35.0, 40.0, 50.0, 70.0, 100.0])
    parser.add_argument("--H", type=float, nargs="+", default=[2e-4, 3e-4, 4.5e-4, 6e-4, 7.5e-4])
    parser.add_argument("--A", type=_gain, nargs="+", default=[None, 100.0, 1000.0], help="'none' = no integral term")
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    trajectories = args.trajectories or {"crazyflie": ["step", "sine"], "arm2dof": ["sine", "quintic"]}[args.env]
    # the full Lambda x H grid without the integral term, then each A > 0 at every Lambda of the grid's best H
    grid = [(lam, h, None) for lam, h in itertools.product(args.Lambda, args.H)]
    if args.quick:
        trajectories, grid = trajectories[:1], grid[:2]
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        def evaluate(lam, h, a, traj):
            overrides = [f"+env={args.env}", "protocol=paper", "algo=oracle", f"env.trajectory={traj}", "logger=none",
                         "progress=false", "threads=1", f"env.paper.controller.Lambda={lam}", f"env.paper.controller.H={h}",
                         f"env.paper.controller.A={'null' if a is None else a}"]
            out = run_training(overrides, Path(tmp) / f"{traj}-{lam}-{h}-{a}")
            row = {"Lambda": lam, "H": h, "A": a, "trajectory": traj, "rmse": out["rmse"], "itae": out["itae"]}
            print(row, flush=True)
            results.append(row)

        for (lam, h, a), traj in itertools.product(grid, trajectories):
            evaluate(lam, h, a, traj)
        if not args.quick:
            worst = {g: max(r["rmse"] / min(s["rmse"] for s in results if s["trajectory"] == r["trajectory"])
                            for r in results if (r["Lambda"], r["H"], r["A"]) == g) for g in grid}
            best_h = min(worst, key=worst.get)[1]
            for lam, a in itertools.product(args.Lambda, [a for a in args.A if a is not None]):
                for traj in trajectories:
                    evaluate(lam, best_h, a, traj)
    table = {}
    for r in results:
        table.setdefault((r["Lambda"], r["H"], r["A"]), {})[r["trajectory"]] = r
    shipped = OmegaConf.load(ROOT / "configs" / "env" / f"{args.env}.yaml").env.paper.controller
    shipped = (float(shipped.Lambda), float(shipped.H), None if shipped.A is None else float(shipped.A))
    best = {t: min((r for r in results if r["trajectory"] == t), key=lambda r: r["rmse"]) for t in trajectories}
    lines = [f"## Controller gains on the true model: {args.env}", "",
             f"Command: `{command()}` — {stamp()} — {machine()}.",
             "The oracle (eq. 19 on the plant's own model, the bar L-Learning approaches) over a grid of gains; A = - is "
             "no integral term. The smallest RMSE per trajectory is bold; 'shipped' marks the gains of "
             f"`configs/env/{args.env}.yaml`.", "",
             "| Lambda | H | A | " + " | ".join(f"{t} RMSE | {t} ITAE" for t in trajectories) + " | |",
             "|---|---|---|" + "---|---|" * len(trajectories) + "---|"]
    for (lam, h, a), by_traj in table.items():
        cells = []
        for t in trajectories:
            r = by_traj.get(t)
            rmse = "-" if r is None else (f"**{r['rmse']:.4g}**" if r is best[t] else f"{r['rmse']:.4g}")
            itae = "-" if r is None else f"{r['itae']:.4g}"
            cells.append(f"{rmse} | {itae}")
        lines.append(f"| {lam:g} | {h:g} | {'-' if a is None else f'{a:g}'} | " + " | ".join(cells)
                     + (" | shipped |" if (lam, h, a) == shipped else " | |"))
    markdown = "\n".join(lines)
    if not args.quick:  # a smoke check is printed, never written into the results page
        write_section(f"gains-{args.env}", markdown, {"results": results})
    print(markdown)


if __name__ == "__main__":
    main()
