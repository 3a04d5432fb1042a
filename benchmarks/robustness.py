"""Issue 5: a trained arm controller and the DE-tuned PID under perturbations they were not trained for.

Cases: nominal; +0.5 kg payload at the tip of link 2; viscous joint friction 0.5 N m s/rad; Gaussian sensor noise
(1 mrad on q, 0.01 rad/s on qdot); the torque limit cut from 30 to 20 N m. Bounded means the rollout ran the whole
reference without diverging; the largest error over it is reported too.

    python benchmarks/robustness.py [--trajectory sine] [--seed 0]
"""
from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from _report import command, machine, run_training, stamp, write_section

from llearn_torchrl import evaluate_tracking, load_controller
from llearn_torchrl.baselines.pid import make_pid
from llearn_torchrl.envs import Arm2DOFEnv, TwoLinkArm
from llearn_torchrl.trainers.factories import make_controller

CASES = {
    "nominal": {},
    "payload +0.5 kg (link 2 tip)": {"payload": 0.5},
    "viscous friction 0.5 N m s/rad": {"friction": 0.5},
    "sensor noise (1 mrad, 0.01 rad/s)": {"observation_noise": (0.001, 0.01)},
    "torque limit 20 N m": {"torque_limit": 20.0},
}


def _score(env, policy) -> dict:
    metrics, rollout = evaluate_tracking(env, policy)
    e = (rollout["next", "q"] - rollout["next", "q_ref"]).norm(dim=-1)
    return {**metrics, "bounded": bool(rollout.shape[0] == env.horizon and float(e.max()) < 1.0),
            "max_error": float(e.max())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trajectory", default="sine")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="robustness-"))
    base = ["+env=arm2dof", "protocol=paper", "logger=none", "progress=false", "plot=false", f"env.trajectory={args.trajectory}",
            f"seed={args.seed}"]
    run_training(base, tmp / "llearn")
    run_training([*base, "algo=pid"], tmp / "pid")
    controller, _ = load_controller(tmp / "llearn" / "checkpoint.pt", env="arm2dof")
    gains = json.loads((tmp / "pid" / "eval.json").read_text())["gains"]
    rows = {}
    for case, kwargs in CASES.items():
        def env(kwargs=kwargs):
            e = Arm2DOFEnv(args.trajectory, **kwargs)
            e.set_seed(args.seed)
            return e

        pid = make_pid(env(), **gains)
        oracle = make_controller(TwoLinkArm(payload=kwargs.get("payload", 0.0)), env(), Lambda=20.0, H=5.0, A=0.01)
        rows[case] = {
            "L-Learning": _score(controller.wrap_env(env()), controller),
            "PID (DE-tuned)": _score(pid.wrap_env(env()), pid),
            "oracle (true perturbed model)": _score(oracle.wrap_env(env()), oracle),
        }
    lines = [
        "## Robustness of the trained arm controller (issue 5)", "",
        f"Command: `{command()}` — {stamp()} — {machine()}.",
        f"L-Learning trained on the nominal arm ({args.trajectory}, 10,000 samples, seed {args.seed}); the PID tuned by",
        "DE on the nominal arm; the oracle knows the perturbed rigid-body model (it does not model friction or noise).",
        "",
        "| case | method | RMSE | ITAE | max error (rad) | bounded |", "|---|---|---|---|---|---|",
    ]
    for case, methods in rows.items():
        for method, r in methods.items():
            lines.append(f"| {case} | {method} | {r['rmse']:.4g} | {r['itae']:.4g} | {r['max_error']:.3g} | "
                         f"{'yes' if r['bounded'] else 'NO'} |")
    write_section("robustness", "\n".join(lines), {"rows": rows, "pid_gains": gains})
    print("\n".join(lines))


if __name__ == "__main__":
    main()
