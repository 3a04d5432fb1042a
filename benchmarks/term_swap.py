"""Issue 8's diagnosis of a trained joint-space run: which learned term of eq. (4) limits its tracking?

    python benchmarks/term_swap.py RUN_DIR [RUN_DIR ...] [--seeds 201 202 203 204 205] [--refit 0.001:12000] [--write]
    python benchmarks/term_swap.py RUN_DIR ... --swaps G --write --section potential-basis-splines  # learned, true G

For each finished L-Learning run on a joint-space task (planar, iiwa: its ``checkpoint.pt`` and ``state.pt``), hybrid
models take some of ``D``, ``C``, ``G`` from the true model and the rest from the learned one. Each drives the run's
own final gains on fresh splines drawn like the suite's ``spline`` with new seeds (``spline_seed``: no test reference
is read), beside the true model under the same gains. Ratio: RMSE over the true model's. If the row with the true
``G`` alone closes the gap, the potential's gradient is what limits the run. The table also gives ``G-hat``'s RMS
error along the splines' positions, per joint. ``--refit LR:UPDATES`` (repeatable) also fits the kept model further
on the run's own replay buffer (``refit_diagnosis.py``'s fit, warm) and scores it the same way: whether more fitting
lowers the error the swap points at. The true model is the diagnosis's yardstick only; nothing is chosen from it.
Evaluation rollouts only (the runs are finished). ``--write`` puts the table into section ``term-swap``.
"""
from __future__ import annotations

import argparse
import copy
from pathlib import Path

import torch
from _report import command, geomean, machine, run_label, stamp, write_section
from refit_diagnosis import _buffer, _fit, _loss

from llearn_torchrl.checkpoint import load_controller
from llearn_torchrl.envs import TrajectoryStack
from llearn_torchrl.envs.registry import make_task
from llearn_torchrl.evaluation import evaluate_suite
from llearn_torchrl.modules import LyapunovController
from llearn_torchrl.systems import LagrangianSystem

TERMS = "DCG"
SWAPS = ("", "G", "D", "C", "DC")  # the true model's terms in each row ("": the learned model as it is)


class Hybrid(LagrangianSystem):
    """``(D, C, G)`` with the terms named in ``true_terms`` (some of ``"DCG"``) from ``true``, the rest from ``learned``."""

    def __init__(self, learned: LagrangianSystem, true: LagrangianSystem, true_terms: str) -> None:
        super().__init__()
        self.learned, self.true, self.true_terms = learned, true, true_terms
        self.n_dof = learned.n_dof

    def terms(self, q, qdot):
        mine = self.learned.terms(q, qdot)
        theirs = self.true.terms(q.double(), qdot.double())
        return tuple(theirs[i].to(q.dtype) if TERMS[i] in self.true_terms else mine[i] for i in range(3))


def _score(task, references: dict, model, gains: dict) -> dict[str, float]:
    env = task.env(TrajectoryStack(references), batch_size=len(references), max_tracking_error=None)
    controller = LyapunovController(model, **gains)
    with torch.no_grad():
        metrics = evaluate_suite(controller.wrap_env(env), controller).metrics
    env.close()
    return {name: m["rmse"] for name, m in metrics.items()}


def _gravity_error(model, true, positions: torch.Tensor) -> list[float]:
    with torch.no_grad():
        error = model.gravity(positions.float()) - true.gravity(positions).float()
    return error.pow(2).mean(0).sqrt().tolist()


def _force_error(controller, data, trainer: dict, batches: int = 20, batch_size: int = 512) -> float:
    """The loss's relative RMS force error of ``controller``'s model on random batches of the buffer (no update)."""
    loss, generator = _loss(controller, trainer), torch.Generator().manual_seed(0)
    errors = [float(loss(data[torch.randint(len(data), (batch_size,), generator=generator)])["force_relative_error"])
              for _ in range(batches)]
    return sum(errors) / batches


def diagnose(run: Path, seeds: list[int], refits: list[tuple[float, int]], swaps=SWAPS, compile: bool = False,
             spline_duration: float = 15.0) -> list[dict]:
    state = torch.load(run / "state.pt", weights_only=False, map_location="cpu")
    trainer, config = state["trainer"], state["config"]
    env_cfg = config["env"]
    task = make_task(env_cfg["name"], {k: v for k, v in env_cfg["task"].items() if k != "_target_"})
    kept, _ = load_controller(run / "checkpoint.pt")
    references = {f"spline_{s}": task.reference("spline", spline_seed=s, spline_duration=spline_duration)
                  for s in seeds}
    positions = torch.cat([
        ref(torch.arange(0.0, ref.duration, kept.control_dt, dtype=torch.float64).unsqueeze(-1))[0]
        .reshape(-1, kept.model.n_dof) for ref in references.values()])
    true = task.true_model()
    gains = kept.gains()
    oracle = _score(task, references, true, gains)
    data = _buffer(trainer)
    models = [(f"true {', '.join(swap)}" if swap else "learned (the kept model)", Hybrid(kept.model, true, swap)
               if swap else kept.model, None if swap else _force_error(kept, data, trainer)) for swap in swaps]
    for lr, updates in refits:
        refit = copy.deepcopy(kept)
        algo = copy.deepcopy(config["algo"])
        algo["optim"]["lr"] = lr
        _fit(refit, data, trainer, algo, updates, seed=0, compile=compile)
        error = _force_error(refit, data, trainer)
        models.append((f"learned, refitted warm: {updates} updates at lr {lr:g}", refit.model, error))
    rows = []
    for label, model, fit_error in models:
        rmse = _score(task, references, model, gains)
        ratios = {name: rmse[name] / oracle[name] for name in references}
        rows.append({"run": str(run), "env": env_cfg["name"], "model": label, "ratios": ratios,
                     "geomean": geomean(ratios.values()), "fit_error": fit_error,
                     "gravity_error": _gravity_error(model, true, positions)})
        print(f"{run.name}: {label}: ratio {rows[-1]['geomean']:.3g}, G-hat error "
              f"{[round(e, 4) for e in rows[-1]['gravity_error']]}", flush=True)
    return rows


def render(rows: list[dict], seeds: list[int]) -> str:
    names = [f"spline_{s}" for s in seeds]
    lines = [
        "## Which learned term limits a run? The true model's terms swapped in (issue 8)", "",
        f"Command: `{command()}` — {stamp()} — {machine()}. Finished runs (their directories named in the command, "
        "scratch space not kept) scored on fresh splines drawn like the suite's `spline` (seeds "
        f"{seeds}; no test reference is read) under each run's final gains. Each row takes the named terms of eq. (4) "
        "from the true model and the rest from the learned DeLaN. Ratio: RMSE over the true model's under the same "
        "gains. G-hat error: the RMS of G-hat - G along the splines' positions, per joint (N m). Refit rows: the kept "
        "model fitted further on the run's own replay buffer with the trainer's loss. Force error: the loss's "
        "relative RMS force error on 20 random batches of that buffer. The true model is the diagnosis's yardstick "
        "only.", "",
        f"| run | model | {' | '.join(names)} | geo. mean | G-hat error | force error |",
        "|---|---|" + "---|" * (len(names) + 3),
    ]
    for r in rows:
        fit = "-" if r["fit_error"] is None else f"{r['fit_error']:.3g}"
        lines.append(f"| `{run_label(r['run'])}` ({r['env']}) | {r['model']} | "
                     f"{' | '.join(format(r['ratios'][n], '.3g') for n in names)} | {r['geomean']:.3g} | "
                     f"{', '.join(f'{e:.3g}' for e in r['gravity_error'])} | {fit} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+", help="finished L-Learning runs' directories (planar, iiwa)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[201, 202, 203, 204, 205])
    parser.add_argument("--refit", action="append", default=[], metavar="LR:UPDATES",
                        help="also refit the kept model warm on its buffer at this rate and update count")
    parser.add_argument("--swaps", nargs="*", default=[t for t in SWAPS if t], choices=[t for t in SWAPS if t],
                        help="the hybrid rows beside the learned model's (the true model's terms in each)")
    parser.add_argument("--duration", type=float, default=15.0, help="each spline's length (s), the suite's 15")
    parser.add_argument("--compile", action="store_true",
                        help="run the refits' loss under torch.compile (DeLaNLoss(compile=True)): long refits")
    parser.add_argument("--write", action="store_true", help="write the table to docs/results.md")
    parser.add_argument("--section", default="term-swap", help="the section --write fills")
    args = parser.parse_args()
    torch.set_num_threads(1)
    refits = []
    for spec in args.refit:
        lr, _, updates = spec.partition(":")
        try:
            refits.append((float(lr), int(updates)))
        except ValueError:
            parser.error(f"--refit: expected LR:UPDATES such as 0.001:12000, got {spec!r}")
    rows = [row for run in args.runs for row in diagnose(run, args.seeds, refits, swaps=("", *args.swaps),
                                                          spline_duration=args.duration, compile=args.compile)]
    text = render(rows, args.seeds)
    print(text)
    if args.write:
        write_section(args.section, text, {"rows": rows, "seeds": args.seeds, "date": stamp(), "machine": machine()})


if __name__ == "__main__":
    main()
