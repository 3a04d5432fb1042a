"""Offline DeLaN fit quality against training samples and updates, on a log of the 2-DOF arm.

    python benchmarks/fit.py            # the grid below (~15 min on a 2-core machine)
    python benchmarks/fit.py --quick    # a few small fits (~1 min), to check the script runs

Data: ``arm_dataset(episodes=20, samples=150)`` (3000 samples at 48 Hz, PD + smooth random torques, see
``llearn_torchrl/data/dataset.py``); 4 episodes are held out (the same test set for every row) and the fits train on
the first 4, 8 or 16 of the others. Rows: derivative path (structured / hessian), where ``qddot`` came from (the
simulator's, or Savitzky-Golay estimates from ``qdot`` or from ``q`` alone), training samples, updates; columns:
test MSEs (mean over test samples of the squared error summed over coordinates) of the torque (on the test inputs
the fit had: estimated ``qddot`` where it trained on estimates; and on the simulator's exact inputs) and of each
term of eq. (4), the untrained model's torque MSE, and the training wall time. Prints a markdown table and checks the bars
of the issue: a 20k-update fit on the 3k-sample log within 120 s, and the estimated-``qddot`` fit's test torque MSE
within 3x of the fit that had ``qddot``. Nothing is written to docs/results.md.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
from _report import command, machine, stamp

from llearn_torchrl.data import arm_dataset, split_episodes
from llearn_torchrl.fit import evaluate_model, fit_model

SOURCES = {"given": "simulator", "qdot": "SG of qdot", "q": "SG of q"}


def run(samples: list[int], updates: list[int], hessian_updates: list[int], sources: list[str], q_only_updates: list[int],
        seed: int) -> list[dict]:
    data = arm_dataset(episodes=20, samples=150, seed=0)
    train, test = split_episodes(data, test_fraction=0.2, seed=0)
    test_ids = test.episode_ids.tolist()
    per_episode = len(train) // len(train.episode_ids)
    variants = {"given": data, "qdot": data.replace(qddot=None), "q": data.replace(qdot=None, qddot=None)}
    jobs = []
    for n in samples:
        for u in updates:
            jobs += [("structured", s, n, u) for s in sources if s != "q"]
    jobs += [("structured", "q", max(samples), u) for u in q_only_updates]
    jobs += [("hessian", s, max(samples), u) for u in hessian_updates for s in sources if s != "q"]
    rows = []
    for method, source, n, u in jobs:
        k = max(1, round(n / per_episode))
        ids = train.episode_ids[:k].tolist() + test_ids
        subset = variants[source].select_episodes(ids)
        result = fit_model(subset, test_episodes=test_ids, updates=u, method=method, seed=seed,
                           acceleration="given" if source == "given" else "estimated", log_every=0)
        m = result.metrics
        # the same model on the simulator's qdot and qddot of the test episodes: the model's own error, without the
        # error the estimate puts into the test inputs (torque_mse is what a log without qddot can measure)
        exact = evaluate_model(result.model, data.select_episodes(test_ids))["torque_mse"]
        rows.append({"method": method, "qddot": SOURCES[source], "source": source, **{
            k: m[k] for k in ("train_samples", "test_samples", "updates", "torque_mse", "inertial_mse", "coriolis_mse",
                              "gravity_mse", "mass_matrix_mse", "untrained_torque_mse", "wall_s")},
            "torque_mse_exact_inputs": exact})
        r = rows[-1]
        print(f"  {method:10s} {source:5s} {r['train_samples']:5d} samples {u:6d} updates: torque MSE "
              f"{r['torque_mse']:.3g}, {r['wall_s']:.1f} s", flush=True)
    return rows


def table(rows: list[dict]) -> str:
    head = ("| path | qddot | train samples | updates | test torque MSE | same, exact test inputs | inertial MSE "
            "| Coriolis MSE | gravity MSE | mass matrix MSE | untrained torque MSE | wall s | ms / update |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        mses = " | ".join(f"{r[k]:.3g}" for k in ("torque_mse", "torque_mse_exact_inputs", "inertial_mse", "coriolis_mse",
                                                  "gravity_mse", "mass_matrix_mse", "untrained_torque_mse"))
        lines.append(f"| {r['method']} | {r['qddot']} | {r['train_samples']} | {r['updates']} | {mses} | "
                     f"{r['wall_s']:.1f} | {1e3 * r['wall_s'] / r['updates']:.2f} |")
    return "\n".join(lines)


def bars(rows: list[dict]) -> list[str]:
    """The issue's two bars, on the largest structured fits."""
    out = []
    structured = [r for r in rows if r["method"] == "structured"]
    if not structured:
        return out
    n, u = max(r["train_samples"] for r in structured), max(r["updates"] for r in structured)
    top = {r["source"]: r for r in structured if r["train_samples"] == n and r["updates"] == u}
    if "given" in top:
        wall = top["given"]["wall_s"]
        out.append(f"- {u} structured updates on {n} training samples (20-episode log): {wall:.1f} s "
                   f"({'within' if wall <= 120 else 'ABOVE'} the 120 s bar at {u} updates; the bar is for 20000)")
        for source in ("qdot", "q"):
            if source in top:
                for key, what in (("torque_mse", "on the estimated test inputs"),
                                  ("torque_mse_exact_inputs", "both models on the exact test inputs")):
                    ratio = top[source][key] / top["given"]["torque_mse"]
                    out.append(f"- qddot estimated ({SOURCES[source]}) / given, test torque MSE {what}: {ratio:.2f}x "
                               f"({'within' if ratio <= 3 else 'ABOVE'} the 3x bar)")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="a few small fits, to check the script runs")
    parser.add_argument("--samples", type=int, nargs="+", default=[600, 1200, 2400], help="training samples")
    parser.add_argument("--updates", type=int, nargs="+", default=[2000, 20000], help="structured updates")
    parser.add_argument("--hessian-updates", type=int, nargs="*", default=[2000], help="hessian-path updates (largest n)")
    parser.add_argument("--q-only-updates", type=int, nargs="*", default=[20000],
                        help="updates of the fit with qdot and qddot both estimated from q (largest n)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads (the issue's bar: 1)")
    parser.add_argument("--json", type=Path, default=None, help="also write the rows to this JSON file")
    args = parser.parse_args()
    if args.quick:
        args.samples, args.updates, args.hessian_updates, args.q_only_updates = [600, 2400], [200], [50], [200]
    torch.set_num_threads(args.threads)
    start = time.perf_counter()
    rows = run(args.samples, args.updates, args.hessian_updates, ["given", "qdot", "q"], args.q_only_updates, args.seed)
    print(f"\n### Offline DeLaN fit on the 2-DOF arm\n\n`{command()}`, {stamp()}; {machine()}.\n"
          f"Test set: 4 held-out episodes (600 samples); batch 512, Adam lr 3e-3, warm-up + cosine, seed {args.seed}.\n")
    print(table(rows))
    print("\n" + "\n".join(bars(rows)))
    print(f"\n(total {time.perf_counter() - start:.0f} s)")
    if args.json:
        args.json.write_text(json.dumps({"command": command(), "machine": machine(), "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
