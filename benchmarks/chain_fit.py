"""Issue 8's diagnosis for longer chains: can DeLaN fit an n-link planar arm's data, and what does it take?

Data: the true model under the gain rule's gains tracks ``--members`` draws of the planar task's ``random_sine``
training family for 1,250 control steps, with exploration noise of one of two shapes, each giving the most loaded
joint 15 % of its limit: ``force`` (Algorithm 1's ``N(0, I_0^2)`` on the force, the same on every joint) or
``inertia`` (``D(q) N(0, I_0^2)``, :func:`~llearn_torchrl.modules.inertia_noise_scale`; here with the true ``D``, as
the data source only). Episodes that lose track are dropped. The true model is the data source of a diagnosis,
never a method's input: this says what a fit can do with such data, not what a training run does.

Fit: :func:`~llearn_torchrl.fit.fit_model` with the simulator's accelerations, ``--updates`` updates, and the energy
unit as estimated (the identified constant inertia's geometric-mean eigenvalue), with a learned factor on it
(``learn_energy_scale``), or fixed (``--units``); and the potential in that unit (``energy``, eq. 9) or in a unit of
its own, the data's typical force (``force``, ``potential_unit``; ``--potential-units``). Reported: the torque
error's RMS over the torque's RMS, on the training episodes and on held-out ones (5 % of them). ``--write`` puts the
table into section ``chain-fit`` of docs/results.md.

    python benchmarks/chain_fit.py --links 3 5 --updates 3000 --potential-units energy force [--write]
"""
from __future__ import annotations

import argparse
import itertools
import time

import torch
from _report import command, machine, stamp, write_section

from llearn_torchrl.data import dataset_from_rollout
from llearn_torchrl.envs.registry import make_task
from llearn_torchrl.fit import fit_model
from llearn_torchrl.modules import LyapunovController, inertia_noise_scale, lyapunov_gains
from llearn_torchrl.trainers.identification import POTENTIAL_UNITS

NOISE_SHAPES = ("force", "inertia")


@torch.no_grad()
def closed_loop(task, family: str, shape: str, *, members: int = 8, steps: int = 1250, fraction: float = 0.15,
                seed: int = 0):
    """The true model's closed loop on ``task``'s reference ``family`` with noise of ``shape``: ``(rollout, env)``,
    the rollout ``[members, steps]`` (episodes that lose track end, and their transitions read ``terminated``)."""
    env = task.env(family, batch_size=members, max_tracking_error=1.0)
    env.set_seed(seed)
    arm, limit = task.true_model(), env.action_high.double()  # a URDF env has no .system
    n = arm.n_dof
    controller = LyapunovController(arm, **lyapunov_gains(arm, torch.zeros(1, n, dtype=torch.float64), env.control_dt))
    accel = inertia_noise_scale(arm, torch.zeros(1, n, dtype=torch.float64), limit, fraction)
    generator = torch.Generator().manual_seed(seed)

    def policy(td):
        td = controller(td)
        u = td["action"]
        eps = torch.randn(u.shape, generator=generator, dtype=u.dtype)
        if shape == "force":
            noise = fraction * limit.to(u.dtype) * eps
        else:
            noise = accel * (arm.mass_matrix(td["q"].double()).to(u.dtype) @ eps.unsqueeze(-1)).squeeze(-1)
        td["action"] = torch.maximum(torch.minimum(u + noise, env.action_high), env.action_low)
        return td

    return controller.wrap_env(env).rollout(steps, policy=policy, break_when_any_done=False), env


def collect(n: int, shape: str, *, members: int = 8, steps: int = 1250, fraction: float = 0.15, seed: int = 0):
    """The true model's closed loop on ``random_sine`` with noise of ``shape``; returns the kept transitions."""
    task = make_task("planar", {"n_links": n, "masses": 1.0, "lengths": 0.7})
    rollout, env = closed_loop(task, "random_sine", shape, members=members, steps=steps, fraction=fraction, seed=seed)
    data = dataset_from_rollout(rollout, env.control_dt, system=env.system)
    kept = (~rollout["next", "terminated"].reshape(-1)).nonzero().squeeze(-1).numpy()
    return data.select(kept)


def relative_errors(result) -> tuple[float, float]:
    m = result.metrics
    return (m["train_torque_mse"] / m["torque_mean_square"]) ** 0.5, (m["torque_mse"] / m["torque_mean_square"]) ** 0.5


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--links", type=int, nargs="+", default=[3, 5])
    parser.add_argument("--noise", nargs="+", default=list(NOISE_SHAPES), choices=NOISE_SHAPES)
    parser.add_argument("--updates", type=int, default=3000)
    parser.add_argument("--units", type=float, nargs="*", default=[1.0], help="fixed energy units to try as well")
    parser.add_argument("--potential-units", nargs="+", default=["energy", "force"], choices=POTENTIAL_UNITS)
    parser.add_argument("--steps", type=int, default=1250, help="control steps per member")
    parser.add_argument("--write", action="store_true", help="write the table to docs/results.md")
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = []
    for n in args.links:
        for shape in args.noise:
            data = collect(n, shape, steps=args.steps)
            fits = [("estimated", {}), ("estimated x learned factor", {"learn_energy_scale": True})]
            fits += [(f"fixed {u:g}", {"energy_scale": u}) for u in args.units]
            for (label, kwargs), potential in itertools.product(fits, args.potential_units):
                started = time.perf_counter()
                result = fit_model(data, test_fraction=0.05, acceleration="given", updates=args.updates,
                                   potential_unit=potential, **kwargs)
                train, test = relative_errors(result)
                gain = float(result.model.log_energy_gain.detach().exp()) if result.model.learn_energy_scale else 1.0
                row = {"links": n, "noise": shape, "unit": label, "potential": potential, "samples": len(data),
                       "energy_scale": result.metrics["energy_scale"] * gain, "train": train, "test": test,
                       "wall_s": time.perf_counter() - started}
                print(row, flush=True)
                rows.append(row)
    if args.write:
        write(rows, args.updates)


def write(rows: list[dict], updates: int) -> None:
    lines = [
        "## Planar chains: what DeLaN can fit (issue 8)", "",
        f"Command: `{command()}` — {stamp()} — {machine()}. A diagnosis with the true model as the data source (see "
        f"the script's docstring): {updates} offline updates with the simulator's accelerations. Error: the torque "
        "error's RMS over the torque's RMS, on the training episodes and on 5 % held out. Energy unit: the one the "
        "fitted model ends with. Potential unit: `energy`, the potential in the energy unit (eq. 9's one unit); "
        "`force`, in a unit of its own, the geometric mean of the data's RMS force per coordinate "
        "(`potential_unit=\"force\"`).", "",
        "| links | noise | energy unit | potential unit | samples | unit at the end | train error | held-out error |",
        "|---|---|---|---|---|---|---|---|",
    ]
    lines += [f"| {r['links']} | {r['noise']} | {r['unit']} | {r['potential']} | {r['samples']} | "
              f"{r['energy_scale']:.3g} | {r['train']:.3g} | {r['test']:.3g} |" for r in rows]
    write_section("chain-fit", "\n".join(lines), {"rows": rows, "updates": updates, "machine": machine(),
                                                  "date": stamp()})


if __name__ == "__main__":
    main()
