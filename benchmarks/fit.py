"""Offline DeLaN fit quality against training samples and updates, on a log of the 2-DOF arm.

    python benchmarks/fit.py            # the grid below (~15 min on a 2-core machine)
    python benchmarks/fit.py --quick    # a few small fits (~1 min), to check the script runs

Data: ``arm_dataset(episodes=20, samples=150)`` (3000 samples at 48 Hz, PD + smooth random torques, see
``llearn_torchrl/data/dataset.py``); 4 episodes are held out (the same test set for every row) and the fits train on
the first 4, 8 or 16 of the others. Rows: derivative path (structured / hessian), where ``qddot`` came from (the
simulator's, or Savitzky-Golay estimates from ``qdot`` or from ``q`` alone), training samples, updates; columns:
test MSEs (mean over test samples of the squared error summed over coordinates) of the torque (on the test inputs
the fit had: estimated ``qddot`` where it trained on estimates; and on the simulator's exact inputs) and of each
term of eq. (4), the untrained model's torque MSE, and the training wall time. Writes the table (section ``fit`` of
docs/results.md) and checks the bars of the issue: a 20k-update fit on the 3k-sample log within 120 s, and the
estimated-``qddot`` fit's test torque MSE within 3x of the fit that had ``qddot``.

    python benchmarks/fit.py --round-trip   # logs -> fit -> controller (section ``fit-round-trip``), 3 seeds

The round trip: an arm training run at its default budget writes its log (``save_dataset=true``), the fit command's
defaults fit a DeLaN to it, and ``load_fitted_controller`` drives the arm with the rule's gains on every test
reference, beside the same law and gains on the true model and on no model.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
from _report import command, machine, mean_std, run_training, stamp, write_section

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
        rows.append({"method": method, "qddot": SOURCES[source], "source": source, "requested_samples": n, **{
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
    # the same training episodes (trimming estimated derivatives drops a few samples of each)
    size = lambda r: r.get("requested_samples", r["train_samples"])  # noqa: E731
    n, u = max(size(r) for r in structured), max(r["updates"] for r in structured)
    top = {r["source"]: r for r in structured if size(r) == n and r["updates"] == u}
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
    parser.add_argument("--round-trip", action="store_true", help="logs -> fit -> controller on the arm instead")
    parser.add_argument("--render-only", action="store_true", help="rewrite the section from benchmarks/results/fit.json")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="round trip: training seeds")
    args = parser.parse_args()
    if args.render_only:  # the section again from the recorded rows (benchmarks/results/fit.json), no fit run
        recorded = json.loads((Path(__file__).parent / "results" / "fit.json").read_text())
        recorded["rows"] = [{**r, "requested_samples": r.get("requested_samples", _requested(r))} for r in recorded["rows"]]
        return _write(recorded["rows"], recorded["command"], recorded["date"], recorded["machine"], args.seed,
                      recorded.get("total_s"), args.json)
    if args.round_trip:
        torch.set_num_threads(args.threads)
        return round_trip([0] if args.quick else args.seeds,
                          ["collector.total_frames=2000", "collector.iterations=2"] if args.quick else [])
    if args.quick:
        args.samples, args.updates, args.hessian_updates, args.q_only_updates = [600, 2400], [200], [50], [200]
    torch.set_num_threads(args.threads)
    start = time.perf_counter()
    rows = run(args.samples, args.updates, args.hessian_updates, ["given", "qdot", "q"], args.q_only_updates, args.seed)
    _write(rows, command(), stamp(), machine(), args.seed, time.perf_counter() - start, args.json)


def _requested(row: dict) -> int:
    """The training-set size a row asked for (rows recorded before trimming kept that field implicit)."""
    return min((600, 1200, 2400), key=lambda n: abs(n - row["train_samples"]))


def _write(rows, cmd, date, where, seed, total, json_path) -> None:
    text = "\n".join([
        "## Offline DeLaN fit on the 2-DOF arm (issue 10)", "",
        f"Command: `{cmd}` — {date} — {where}.",
        f"Test set: 4 held-out episodes (600 samples, fewer where estimated derivatives are trimmed); batch 512, Adam "
        f"lr 3e-3, warm-up + cosine, seed {seed}.", "",
        table(rows), "", *bars(rows), "", f"(total {total:.0f} s)" if total else ""])
    print(text)
    data = {"command": cmd, "machine": where, "date": date, "rows": rows, "total_s": total}
    write_section("fit", text, data)
    if json_path:
        json_path.write_text(json.dumps(data, indent=2))


def round_trip(seeds: list[int], extra: list[str]) -> None:
    """Logs -> fit -> controller on the arm, scored on every test reference against the same-gains oracle."""
    import tempfile

    from llearn_torchrl.data import load_dataset
    from llearn_torchrl.envs import TrajectoryStack, TwoLinkArm
    from llearn_torchrl.envs.registry import make_env, reference
    from llearn_torchrl.evaluation import evaluate_controllers
    from llearn_torchrl.fit import _workspace, load_fitted_controller, save_model
    from llearn_torchrl.models import ModelFree
    from llearn_torchrl.trainers.factories import make_controller

    tmp = Path(tempfile.mkdtemp(prefix="round-trip-"))
    rows = []
    for seed in seeds:
        out = tmp / f"seed{seed}"
        run = run_training(["+env=arm2dof", f"seed={seed}", "save_dataset=true", "algo.ablations=[]", "logger=none",
                            "progress=false", "plot=false", *extra], out)
        log = load_dataset(out / "dataset.npz")
        fit = fit_model(log, seed=seed, progress=False)  # the fit command's defaults
        save_model(out / "model.pt", fit.model, fit.model_kwargs, extra={"workspace": _workspace(fit.train)})
        names = run["test_trajectories"]
        env = make_env("arm2dof", TrajectoryStack([reference("arm2dof", n) for n in names] * 3), batch_size=3 * len(names))
        fitted, _ = load_fitted_controller(out / "model.pt", env)
        gains = {k: v for k, v in fitted.gains().items() if k in ("Lambda", "H", "A", "alpha")}
        scores = evaluate_controllers(env, {"fitted": fitted, "oracle": make_controller(TwoLinkArm(), env, **gains),
                                            "model-free": make_controller(ModelFree(2), env, **gains)}, names)
        rows.append({"seed": seed, "log_samples": len(log), "fit": fit.metrics,
                     "rmse": {k: {n: v.metrics[n]["rmse"] for n in names} for k, v in scores.items()}})
    names = rows[0]["rmse"]["fitted"].keys()
    lines = ["## Logs -> fit -> controller on the arm (issue 10)", "",
             f"Command: `{command()}` — {stamp()} — {machine()}.",
             f"Seeds {seeds}: each an L-Learning arm run at its default budget with `save_dataset=true` "
             f"({rows[0]['log_samples']} logged plant steps), fitted by the fit command's defaults "
             f"({rows[0]['fit']['updates']} updates, {mean_std([r['fit']['wall_s'] for r in rows])} s; test torque MSE "
             f"{mean_std([r['fit']['torque_mse'] for r in rows])} against "
             f"{mean_std([r['fit']['untrained_torque_mse'] for r in rows])} untrained), driving the arm through "
             "`load_fitted_controller` (the rule's gains). The oracle and model-free rows use the fitted controller's "
             "gains.", "",
             "| test reference | fitted RMSE | oracle RMSE | model-free RMSE | fitted / oracle (worst seed) | within 1.5x |",
             "|---|---|---|---|---|---|"]
    for n in names:
        ratio = max(r["rmse"]["fitted"][n] / r["rmse"]["oracle"][n] for r in rows)
        lines.append(f"| {n} | {mean_std([r['rmse']['fitted'][n] for r in rows])} | "
                     f"{mean_std([r['rmse']['oracle'][n] for r in rows])} | "
                     f"{mean_std([r['rmse']['model-free'][n] for r in rows])} | {ratio:.3g} | "
                     f"{'yes' if ratio <= 1.5 else 'no'} |")
    text = "\n".join(lines)
    print(text)
    write_section("fit-round-trip", text, {"command": command(), "machine": machine(), "date": stamp(), "rows": rows})


if __name__ == "__main__":
    main()
