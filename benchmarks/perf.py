"""Issues 6 and 11: the hot paths, each variant against its baseline variant, measured in the same run.

    python benchmarks/perf.py            # full table, written to docs/results.md
    python benchmarks/perf.py --quick    # fewer repeats and sizes, no torch.compile variants, no PyBullet

Rows: path, variant, batch, median time per call (the best of 5 rounds' medians), throughput, ratio to the path's
baseline variant (>1 = faster). Variants of one path are interleaved round by round, so a load spike on the shared
machine hits them alike. With a CUDA device present a GPU section repeats the loss and controller rows there.
"""
from __future__ import annotations

import argparse
import os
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


def interleaved(fns: dict, repeats: int, warmup: int = 3, rounds: int = 5, sync=None) -> dict:
    """:func:`median_time` of several variants, round-robin: each round times every variant in turn (``sync`` waits
    for an accelerator's queue), and each variant keeps the best of its rounds' medians."""
    wait = sync or (lambda: None)
    for fn in fns.values():
        for _ in range(warmup):
            fn()
        wait()
    best = dict.fromkeys(fns, float("inf"))
    for _ in range(rounds):
        for name, fn in fns.items():
            times = []
            for _ in range(max(repeats // rounds, 1)):
                start = time.perf_counter()
                fn()
                wait()
                times.append(time.perf_counter() - start)
            best[name] = min(best[name], statistics.median(times))
    return best


def _random_transitions(n: int, batch: int, device="cpu") -> TensorDict:
    """Transitions of an ``n``-coordinate system (the loss's cost does not depend on the values)."""
    g = torch.Generator().manual_seed(n * batch)
    x = lambda scale=1.0: (scale * torch.randn(batch, n, generator=g)).to(device)  # noqa: E731
    return TensorDict({"q": x(), "qdot": x(), "action": x(5.0), "next": {"q": x(), "qdot": x()}}, batch_size=[batch],
                      device=device)


def bench_loss_scaling(ns, batches, repeats, device="cpu"):
    """Eq. (12)'s forward + backward (no optimiser) for both derivative paths, by system size ``n``."""
    rows = []
    sync = torch.cuda.synchronize if torch.device(device).type == "cuda" else None
    for n in ns:
        for batch in batches:
            data = _random_transitions(n, batch, device)
            steps = {}
            for method in ("structured", "hessian"):
                model = make_model(n).to(device)  # the training default (configs/algo/llearn.yaml)
                loss = DeLaNLoss(model, control_dt=1 / 48, method=method).to(device)

                def step(loss=loss, model=model):
                    model.zero_grad(set_to_none=True)
                    loss(data)["loss_delan"].backward()

                steps[method] = step
            times = interleaved(steps, repeats, sync=sync)
            for method, t in times.items():
                rows.append((f"DeLaN loss fwd+bwd, n={n}" + ("" if device == "cpu" else f" ({device})"),
                             "structured" if method == "structured" else "hessian (eq. 11, torch.func HVP)", batch, t,
                             f"{batch / t:,.0f} samples/s", f"{times['structured'] / t:.2f}x"))
    return rows


def bench_controller_n(n, repeats, compile_variants, device="cpu"):
    """The eq. (19) step on a DeLaN of ``n`` coordinates (``control()`` on tensors, integral on)."""
    rows = []
    sync = torch.cuda.synchronize if torch.device(device).type == "cuda" else None
    for batch in (1, 1024):
        ctrl = LyapunovController(make_model(n), 20.0, 5.0, A=0.01, action_low=-30, action_high=30).to(device)
        g = torch.Generator().manual_seed(batch)
        inputs = tuple((0.3 * torch.randn(batch, n, generator=g)).to(device) for _ in range(6))
        time_in = torch.zeros(batch, 1, device=device)
        step = ctrl.deployable()
        variants = {"control() on tensors (learned model)": lambda: ctrl.control(*inputs),
                    "deployable() step, eager": lambda: step(*inputs, time_in)}
        if compile_variants:
            compiled = torch.compile(step, fullgraph=True)
            variants["deployable() + torch.compile"] = lambda: compiled(*inputs, time_in)
        with torch.no_grad():
            times = interleaved(variants, repeats, warmup=10, sync=sync)
        base = next(iter(times.values()))
        for name, t in times.items():
            rows.append((f"controller step, DeLaN n={n}" + ("" if device == "cpu" else f" ({device})"), name, batch,
                         t, f"{1 / t:,.0f} steps/s", f"{base / t:.2f}x"))
    return rows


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
        variants = [("hessian (eq. 11, torch.func)", "hessian", False), ("structured", "structured", False)]
        if compile_variants:
            variants += [("hessian + torch.compile", "hessian", True), ("structured + torch.compile", "structured", True)]
        steps, failed = {}, {}
        for name, method, compiled in variants:
            model = make_model(2)  # the training default (configs/algo/llearn.yaml)
            loss = DeLaNLoss(model, control_dt=1 / 48, method=method)
            opt = torch.optim.Adam(model.parameters(), lr=1e-4)
            forward = torch.compile(loss) if compiled else loss

            def step(forward=forward, opt=opt):
                out = forward(data)["loss_delan"]
                opt.zero_grad(set_to_none=True)
                out.backward()
                opt.step()

            try:
                step()  # a compile failure is reported, not fatal
            except Exception as err:
                failed[name] = f"failed: {type(err).__name__}"
                continue
            steps[name] = step
        times = interleaved(steps, repeats, warmup=5 if compile_variants else 3)
        base = times.get(variants[0][0])
        for name, _, _ in variants:
            if name in failed:
                rows.append(("DeLaN loss fwd+bwd+Adam", name, batch, float("nan"), failed[name], ""))
                continue
            t = times[name]
            rows.append(("DeLaN loss fwd+bwd+Adam", name, batch, t, f"{batch / t:,.0f} samples/s", f"{base / t:.2f}x"))
    return rows


def bench_training_update(repeats):
    """One update as the trainer runs it (a replay sample, eq. 12 with ``potential_basis=auto``, backward, fused
    Adam) with ``DeLaNLoss(compile=False)`` and ``compile=True``, interleaved; and the compiled loss's first update
    (``algo.loss.compile=auto``'s cost) on an empty compile cache and on the cache that left, with the updates that
    pay each back."""
    from torch._inductor.utils import fresh_cache

    from llearn_torchrl.trainers import make_optimizer, make_replay_buffer

    rows = []
    cli = {"potential_basis": "auto", "inertia_basis": "auto"}  # the CLI's bases
    chain = {**cli, "large_basis_scale": 1.0, "large_basis": "chain", "large_inertia_basis": "chain"}
    for n, label, kwargs in ((2, "the arm", cli), (5, "a 5-link arm, 243-function potential and inertia bases", cli),
                             (7, "the iiwa's chain potential, chain inertia basis (not the CLI's default)", chain)):
        buffer = make_replay_buffer(100_000, 512)
        buffer.extend(_random_transitions(n, 20_000))

        def update_step(compiled: bool):
            model = make_model(n, **kwargs)
            loss = DeLaNLoss(model, control_dt=1 / 48, compile=compiled)
            opt = make_optimizer(model, lr=1e-4)

            def step():
                out = loss(buffer.sample())["loss_delan"]
                opt.zero_grad(set_to_none=True)
                out.backward()
                opt.step()
            return step

        first = {}
        with fresh_cache():  # a new process's first compiled update, then another's on the cache the first left
            for cache in ("empty cache", "warm cache"):
                torch._dynamo.reset()
                step = update_step(True)
                start = time.perf_counter()
                step()
                first[cache] = time.perf_counter() - start
            times = interleaved({"eager": update_step(False), "compile=True": step}, repeats, warmup=5)
        path = f"DeLaN update in training, n={n} ({label})"
        for name, t in times.items():
            rows.append((path, name, 512, t, f"{512 / t:,.0f} samples/s", f"{times['eager'] / t:.2f}x"))
        saved = times["eager"] - times["compile=True"]
        for cache, t in first.items():
            payback = f"paid back after {t / saved:,.0f} updates" if saved > 0 else "never paid back"
            rows.append((path, f"compile=True, first update, {cache}", 512, t, payback, ""))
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
        with torch.no_grad():
            times = interleaved(dict(variants), repeats, warmup=10)
        base = times[variants[0][0]]
        for name, t in times.items():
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


def bench_plant(repeats):
    """One control step of the torch plants' RK4 (5 substeps, 20 dynamics evaluations): the same arithmetic on
    torch tensors and on numpy arrays, which the CPU simulator uses up to the system's ``numpy_max_batch``."""
    from llearn_torchrl.envs.planar import PlanarArm
    from llearn_torchrl.envs.rigid_body import RigidBodyTrackingEnv
    from llearn_torchrl.envs.trajectories import SineTrajectory

    rows = []
    for label, system in (("2-DOF arm (closed form)", TwoLinkArm()), ("5-link planar arm (LU solve)", PlanarArm(5))):
        n = system.n_dof
        for batch in (1, 64, 1024):
            ref = SineTrajectory(amplitude=[0.3] * n, frequency=1.0, duration=1.0)
            envs = {k: RigidBodyTrackingEnv(system, ref, action_limit=50.0, batch_size=batch) for k in ("torch", "numpy")}
            envs["torch"]._numpy, envs["numpy"]._numpy = False, True
            g = torch.Generator().manual_seed(batch)
            q, qdot, u = 0.5 * torch.randn(batch, n, generator=g), torch.randn(batch, n, generator=g), torch.zeros(batch, n)

            def step(env):  # from the same state every call: a state that runs away would time other arithmetic
                env._q, env._qdot = q.clone(), qdot.clone()
                env._simulate(u)

            times = interleaved({k: partial(step, env) for k, env in envs.items()}, repeats * 4, warmup=5)
            for name, t in times.items():
                rows.append((f"plant step, {label}", f"RK4 on {name}", batch, t, f"{batch / t:,.0f} system steps/s",
                             f"{times['torch'] / t:.2f}x"))
    return rows


def bench_reference(repeats):
    """The reference at a step of the arm's test suite (six references side by side, as the evaluation rolls them
    out): evaluated at the step's time, member by member, against a lookup in the table the env builds at reset."""
    from llearn_torchrl.envs import TrajectoryStack
    from llearn_torchrl.envs.arm2dof import ARM_PROTOCOL
    from llearn_torchrl.envs.registry import reference

    names = ARM_PROTOCOL["test"]
    rows = []
    evaluated = make_env("arm2dof", TrajectoryStack({n: reference("arm2dof", n) for n in names}), batch_size=len(names))
    tabulated = make_env("arm2dof", TrajectoryStack({n: reference("arm2dof", n) for n in names}), batch_size=len(names))
    evaluated._tabulable = False
    for env in (evaluated, tabulated):
        env.reset_systems()
        env._steps.fill_(env.horizon // 2)
    times = interleaved({"evaluated each step": evaluated.measure, "looked up in the episode's table": tabulated.measure},
                        repeats * 4, warmup=10)
    base = times["evaluated each step"]
    for name, t in times.items():
        rows.append((f"reference at a step, arm test suite ({len(names)} references)", name, len(names), t,
                     f"{1 / t:,.0f} steps/s", f"{base / t:.2f}x"))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--no-write", action="store_true")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads (the training default is 1)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    repeats = 10 if args.quick else 50
    load = os.getloadavg()
    where = machine()  # now: the Crazyflie rows' collectors change the thread count when they start workers
    ns, batches = ((2, 7), (512,)) if args.quick else ((2, 3, 7), (512, 4096))
    rows = bench_loss([512] if args.quick else [512, 4096], repeats, compile_variants=not args.quick)
    rows += bench_loss_scaling(ns, batches, repeats)
    if not args.quick:
        rows += bench_training_update(repeats * 2)
    rows += bench_controller(repeats * 4, compile_variants=not args.quick)
    rows += bench_controller_n(7, repeats * 4, compile_variants=not args.quick)
    rows += bench_plant(repeats)
    rows += bench_collection(repeats)
    rows += bench_reference(repeats)
    if not args.quick:
        rows += bench_crazyflie(repeats)
    gpu = []
    if torch.cuda.is_available():  # the GPU section: the same loss and controller rows on the device
        gpu = bench_loss_scaling(ns, batches, repeats, device="cuda")
        gpu += bench_controller_n(7, repeats * 4, compile_variants=False, device="cuda")
    header = "| path | variant | batch | median time (best of 5 rounds) | throughput | ratio to baseline |"
    lines = [
        "## Hot paths (issues 6 and 11)", "",
        f"Command: `{command()}` — {stamp()} — {where}; load average {load[0]:.1f} at the start, "
        f"{os.getloadavg()[0]:.1f} at the end (2 cores shared with other jobs: absolute times are inflated by the "
        "load, the ratios within a path are interleaved round by round).", "",
        "The loss scaling rows are forward + backward without the optimiser; their ratio is the structured path's "
        "time over the row's (>1: faster than structured).", "",
        header, "|---|---|---|---|---|---|",
    ]
    row = lambda r: f"| {r[0]} | {r[1]} | {r[2]} | {r[3] * 1e3:.3f} ms | {r[4]} | {r[5]} |"  # noqa: E731
    lines += [row(r) for r in rows]
    lines += ["", f"GPU section: {torch.cuda.get_device_name()}." if gpu else "GPU section: no CUDA device here.", ""]
    if gpu:
        lines += [header, "|---|---|---|---|---|---|", *(row(r) for r in gpu)]
    print("\n".join(lines))
    if not args.no_write:
        write_section("perf", "\n".join(lines), {"rows": rows, "gpu_rows": gpu, "load_average": [load[0], os.getloadavg()[0]]})


if __name__ == "__main__":
    main()
