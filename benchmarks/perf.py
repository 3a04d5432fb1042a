"""Issue 6: the three hot paths, each variant against its baseline variant, measured in the same run.

    python benchmarks/perf.py            # full table, written to docs/results.md
    python benchmarks/perf.py --quick    # fewer repeats, no torch.compile variants

Rows: path, variant, batch, median time per call (the best of 5 rounds' medians), throughput, ratio to the path's
baseline variant (>1 = faster).
"""
from __future__ import annotations

import argparse
import statistics
import time
from functools import partial

import torch
from _report import command, machine, stamp, write_section
from tensordict import TensorDict

from llearn_torchrl.envs import Arm2DOFEnv, TwoLinkArm
from llearn_torchrl.envs.registry import make_env
from llearn_torchrl.modules import LyapunovController
from llearn_torchrl.objectives import DeLaNLoss
from llearn_torchrl.trainers import make_collector, make_controller, make_model, make_noise


def median_time(fn, repeats: int, warmup: int = 3, rounds: int = 5) -> float:
    """The best of ``rounds`` medians of ``repeats // rounds`` calls: a shared VM's noise only ever slows a call down."""
    for _ in range(warmup):
        fn()
    best = float("inf")
    for _ in range(rounds):
        times = []
        for _ in range(max(repeats // rounds, 1)):
            start = time.perf_counter()
            fn()
            times.append(time.perf_counter() - start)
        best = min(best, statistics.median(times))
    return best


def _transitions(batch: int) -> TensorDict:
    env = Arm2DOFEnv("sine", batch_size=batch)
    td = env.reset()
    td["action"] = torch.randn(batch, 2) * 5
    out = env.step(td)
    return out.select("q", "qdot", "action", ("next", "q"), ("next", "qdot"))


def bench_loss(batches, repeats, compile_variants):
    rows = []
    for batch in batches:
        data = _transitions(batch)
        base = None
        variants = [("hessian (eq. 11, torch.func)", "hessian", False), ("structured", "structured", False)]
        if compile_variants:
            variants += [("hessian + torch.compile", "hessian", True), ("structured + torch.compile", "structured", True)]
        for name, method, compiled in variants:
            model = make_model(2)  # the training default (configs/algo/llearn.yaml)
            loss = DeLaNLoss(model, control_dt=1 / 48, method=method)
            opt = torch.optim.Adam(model.parameters(), lr=1e-4)
            forward = torch.compile(loss) if compiled else loss

            def step():
                out = forward(data)["loss_delan"]
                opt.zero_grad(set_to_none=True)
                out.backward()
                opt.step()

            try:
                t = median_time(step, repeats, warmup=5 if compiled else 3)
            except Exception as err:  # a compile failure is reported, not fatal
                rows.append(("DeLaN loss fwd+bwd+Adam", name, batch, float("nan"), f"failed: {type(err).__name__}", ""))
                continue
            base = base or t
            rows.append(("DeLaN loss fwd+bwd+Adam", name, batch, t, f"{batch / t:,.0f} samples/s", f"{base / t:.2f}x"))
    return rows


def bench_controller(repeats, compile_variants):
    rows = []
    for batch in (1, 1024):
        env = Arm2DOFEnv("sine", batch_size=() if batch == 1 else batch)
        ctrl = LyapunovController(make_model(2), 20.0, 5.0, A=0.01, action_low=-30, action_high=30)
        td = ctrl.wrap_env(env).reset()
        step = ctrl.deployable()
        inputs = tuple(td[k] for k in ("q", "qdot", "q_ref", "qdot_ref", "qddot_ref", "d_hat", "time"))
        variants = [("TensorDict module (learned model)", lambda: ctrl(td)),
                    ("control() on tensors (learned model)", lambda: ctrl.control(*inputs[:6])),
                    ("deployable() step, eager", lambda: step(*inputs))]
        if compile_variants:
            compiled = torch.compile(step, fullgraph=True)
            exported = torch.export.export(step, inputs).module()
            variants += [("deployable() + torch.compile", lambda: compiled(*inputs)),
                         ("deployable() + torch.export, .module()", lambda: exported(*inputs))]
        base = None
        for name, fn in variants:
            with torch.no_grad():
                t = median_time(fn, repeats, warmup=10)
            base = base or t
            rows.append(("controller step (integral on)", name, batch, t, f"{1 / t:,.0f} steps/s", f"{base / t:.2f}x"))
    return rows


def bench_crazyflie(repeats):
    """Crazyflie collection, learned-model controller + noise in the loop: one process vs one per core."""
    rows = []
    eval_env = make_env("crazyflie", "step")
    for drones in (4, 8):
        base = None
        for workers in (1, 2):
            ctrl = make_controller(make_model(3, energy_scale=1e-5), eval_env, Lambda=25.0, H=3e-4, A=1e-4)
            noise = make_noise(eval_env, sigma_init=[1e-3, 1e-3, 5e-4], total_frames=10**7, frames_per_batch=2000)
            build = partial(_crazyflie_env, ctrl, drones // workers)
            collector = make_collector(build() if workers == 1 else build, ctrl, noise, frames_per_batch=2000,
                                       total_frames=10**7, num_workers=workers)
            it = iter(collector)
            next(it)
            times = []
            for _ in range(max(repeats // 10, 3)):
                start = time.perf_counter()
                next(it)
                times.append(time.perf_counter() - start)
            collector.shutdown()
            rate = 2000 / statistics.median(times)
            base = base or rate
            rows.append(("Crazyflie collection (controller in loop)", f"{drones} drones, {workers} process(es)", drones,
                         statistics.median(times) / (2000 / drones), f"{rate:,.0f} control steps/s", f"{rate / base:.2f}x"))
    return rows


def _crazyflie_env(ctrl, drones):
    return ctrl.wrap_env(make_env("crazyflie", "step", batch_size=drones))


def bench_collection(repeats):
    rows = []
    base = None
    for batch in (1, 64, 1024):
        env = Arm2DOFEnv("sine", batch_size=() if batch == 1 else batch)
        ctrl = LyapunovController(TwoLinkArm(), 20.0, 5.0, action_low=-30, action_high=30)
        steps = 48
        with torch.no_grad():
            t = median_time(lambda: env.rollout(steps, ctrl, break_when_any_done=False), max(repeats // 10, 2), warmup=1)
        per_step = t / steps
        rate = batch / per_step
        base = base or rate
        rows.append(("arm collection (controller in loop)", "batched env", batch, per_step, f"{rate:,.0f} control steps/s",
                     f"{rate / base:.1f}x"))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--no-write", action="store_true")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads (the training default is 1)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    repeats = 10 if args.quick else 50
    rows = bench_loss([512] if args.quick else [512, 4096], repeats, compile_variants=not args.quick)
    rows += bench_controller(repeats * 4, compile_variants=not args.quick)
    rows += bench_collection(repeats)
    rows += bench_crazyflie(repeats)
    lines = [
        "## Hot paths (issue 6)", "",
        f"Command: `{command()}` — {stamp()} — {machine()}.", "",
        "| path | variant | batch | median time (best of 5 rounds) | throughput | ratio to baseline |",
        "|---|---|---|---|---|---|",
    ]
    for path, variant, batch, t, thr, ratio in rows:
        lines.append(f"| {path} | {variant} | {batch} | {t * 1e3:.3f} ms | {thr} | {ratio} |")
    print("\n".join(lines))
    if not args.no_write:
        write_section("perf", "\n".join(lines), {"rows": rows})


if __name__ == "__main__":
    main()
