"""Issue 8's diagnosis of which data limit a run's fit: slices of its replay buffer, and the true model's own data.

    python benchmarks/buffer_fit.py RUN_DIR [RUN_DIR ...] --updates 4000 [20000 ...] [--compile] [--write]
    python benchmarks/buffer_fit.py RUN_DIR --updates 20000 --sets "whole buffer" \
        --model multilinear=inertia_basis:multilinear --model chain=inertia_basis:chain,inertia_rank:3

For each finished L-Learning run (``checkpoint.pt``, ``state.pt`` with the replay buffer), the run's DeLaN as its
first round started it (:func:`refit_diagnosis.fresh_copy`: fresh weights, the identification's units and prior) is
fitted with the trainer's loss (finite differences, the run's force scale and learning rate; ``--compile`` runs it
under ``torch.compile``), once per ``--updates`` budget, on each of these data sets:

* the whole buffer, as the run's last round saw it;
* the buffer without the identification's open-loop excitation (its first rows);
* the buffer without the identification and without iteration 1 (the rounds whose model already tracked);
* the true model's closed loop on the run's training family, as many rows: the gain rule's gains on the true model,
  inertia-shaped noise at ``algo.noise_fraction`` of the limits (:func:`chain_fit.closed_loop`). The true model is
  the data source of a diagnosis here, never a method's input.

``--sets`` keeps some of these. ``--model LABEL=KEY:VALUE,...`` fits, beside the run's own DeLaN, a variant of it
built from the checkpoint's model arguments with those replaced (an inertia basis, say): its networks start from the
same fresh weights, its basis at its own start, so the rows differ only in the model's structure.

Every fit is then scored by the loss's relative RMS force error on each data set (20 random batches); by its
inverse dynamics along the splines below (``D qddot + C qdot + G`` at the references' own states, the feedforward a
perfect tracker applies), RMS error over the true model's RMS torque there; by ``G-hat``'s RMS error at those
positions, per joint; and by tracking: its model under the run's final gains on fresh splines drawn like the suite's
``spline`` (seeds ``--seeds``; no test reference is read), RMSE over the true model's under the same gains.
``--write`` puts the table into section ``buffer-fit`` of docs/results.md (``--section`` names another).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch
from _report import command, geomean, machine, run_label, stamp, write_section
from chain_fit import closed_loop
from refit_diagnosis import _buffer, _fit, fresh_copy
from tensordict import TensorDict
from term_swap import _force_error, _gravity_error, _score

from llearn_torchrl.checkpoint import load_controller
from llearn_torchrl.envs.registry import make_task
from llearn_torchrl.models import DeLaN, ModelFree

TRUE_LOOP = "the true model's closed loop"
MODEL_FREE = "model-free (D = C = G = 0)"


def slices(trainer: dict, config: dict) -> dict[str, TensorDict]:
    """The run's buffer, whole and without its first rows: the identification's, then iteration 1's too."""
    if config["algo"].get("store_validation"):
        raise ValueError("buffer_fit: the run stored its validation rollouts (algo.store_validation=true), so its "
                         "buffer's rows cannot be told apart by round; expected a run with store_validation=false.")
    data, history = _buffer(trainer), trainer["history"]
    stored = [h["collected"] - (history[i - 1]["collected"] if i else 0) - h["diverged"] for i, h in enumerate(history)]
    identification = len(data) - sum(stored)
    if identification < 0 or not stored:
        raise ValueError(f"buffer_fit: the buffer's {len(data)} rows do not match the history's {sum(stored)} "
                         "collected and stored ones; expected a finished run's state.pt.")
    return {"whole buffer": data, "without the identification": data[identification:],
            "without the identification and iteration 1": data[identification + stored[0]:]}


def true_loop(task, rows: int, family: str, fraction: float, members: int = 8, seed: int = 0) -> TensorDict:
    """The true model's closed loop as the trainer's loss reads a buffer: ``rows`` transitions, lost tracks dropped."""
    rollout, _ = closed_loop(task, family, "inertia", members=members, steps=-(-rows // members),
                             fraction=fraction, seed=seed)
    r = rollout.reshape(-1)
    r = r[~r["next", "terminated"].reshape(-1)][:rows]
    return TensorDict({"q": r["q"], "qdot": r["qdot"], "action": r["next", "u_applied"],
                       "next": {"q": r["next", "q"], "qdot": r["next", "qdot"]}}, batch_size=r.batch_size)


def reference_error(model, true, states: tuple[torch.Tensor, torch.Tensor, torch.Tensor]) -> float:
    """The relative RMS of ``model``'s inverse dynamics minus the true model's at the reference states ``states``."""
    q, qdot, qddot = states
    with torch.no_grad():
        u = true.inverse_dynamics(q, qdot, qddot)
        error = model.inverse_dynamics(q.float(), qdot.float(), qddot.float()).double() - u
    return float(error.pow(2).sum(-1).mean().sqrt() / u.pow(2).sum(-1).mean().sqrt())


def variant(controller, model_kwargs: dict, overrides: dict):
    """``controller`` (a fresh copy) on a DeLaN built from ``model_kwargs`` with ``overrides``: the networks' weights
    (and every other parameter of the same name and shape) from the copy, the rest at the new model's own start."""
    model = DeLaN(controller.model.n_dof, **{**model_kwargs, **overrides})
    own, fresh = model.state_dict(), controller.model.state_dict()
    model.load_state_dict({**own, **{k: v for k, v in fresh.items() if k in own and own[k].shape == v.shape}})
    controller.model = model
    return controller


def parse_model(spec: str) -> tuple[str, dict]:
    """``LABEL=KEY:VALUE,...`` -> (label, overrides); values read as YAML scalars (``null``, numbers, names)."""
    import yaml

    label, _, rest = spec.partition("=")
    pairs = [p.partition(":") for p in rest.split(",") if p]
    if not label or not pairs or any(not key or not sep for key, sep, _ in pairs):
        raise ValueError(f"--model: expected LABEL=KEY:VALUE[,KEY:VALUE...], got {spec!r}.")
    return label, {key: yaml.safe_load(value) for key, _, value in pairs}


def diagnose(run: Path, updates: list[int], seeds: list[int], spline_duration: float = 15.0,
             compile: bool = False, models: dict[str, dict] | None = None, keep: list[str] | None = None) -> list[dict]:
    state = torch.load(run / "state.pt", weights_only=False, map_location="cpu")
    trainer, config = state["trainer"], state["config"]
    env_cfg = config["env"]
    task = make_task(env_cfg["name"], {k: v for k, v in env_cfg["task"].items() if k != "_target_"})
    kept, meta = load_controller(run / "checkpoint.pt")
    sets = slices(trainer, config)
    if keep is None or TRUE_LOOP in keep:
        sets[TRUE_LOOP] = true_loop(task, len(sets["whole buffer"]), env_cfg["train_trajectory"],
                                    float(config["algo"]["noise_fraction"]))
    if keep is not None:
        unknown = sorted(set(keep) - set(sets))
        if unknown:
            raise ValueError(f"--sets: unknown {unknown}, expected some of {sorted(sets)}.")
        sets = {name: data for name, data in sets.items() if name in keep}
    references = {f"spline_{s}": task.reference("spline", spline_seed=s, spline_duration=spline_duration)
                  for s in seeds}
    gains, true = kept.gains(), task.true_model()
    oracle = _score(task, references, true, gains)
    states = [torch.cat(parts) for parts in zip(*(
        [x.reshape(-1, kept.model.n_dof) for x in ref(torch.arange(0.0, ref.duration, kept.control_dt,
                                                                     dtype=torch.float64).unsqueeze(-1))]
        for ref in references.values()))]

    def row(label, model, rows, budget, wall, controller=None):
        """``model``'s figures; the force errors where ``controller`` (on a DeLaN, which the loss reads) is given."""
        rmse = _score(task, references, model, gains)
        ratios = {name: rmse[name] / oracle[name] for name in references}
        out = {"run": str(run), "env": env_cfg["name"], "model": label, "rows": rows, "updates": budget, "ratios": ratios,
               "geomean": geomean(ratios.values()), "wall_s": wall,
               "reference_error": reference_error(model, true, states),
               "gravity_error": _gravity_error(model, true, states[0]),
               "force_error": {name: None if controller is None else _force_error(controller, data, trainer)
                               for name, data in sets.items()}}
        print(f"{run.name}: {label}: ratio {out['geomean']:.3g}, along the splines {out['reference_error']:.4f}, "
              f"force errors {out['force_error']}", flush=True)
        return out

    untrained = fresh_copy(kept)
    rows = [row(MODEL_FREE, ModelFree(kept.model.n_dof), None, 0, 0.0),
            row("untrained (the run's DeLaN as its first round started it)", untrained.model, None, 0, 0.0, untrained),
            row("kept (the run's own fit)", kept.model, None, int(trainer["updates"]), 0.0, kept)]
    for budget in updates:
        for name, data in sets.items():
            for label, overrides in {"": {}, **(models or {})}.items():
                controller, started = fresh_copy(kept), time.perf_counter()
                if overrides:
                    controller = variant(controller, meta["model_kwargs"], overrides)
                _fit(controller, data, trainer, config["algo"], budget, seed=0, compile=compile)
                rows.append(row(f"fresh fit on {name}" + (f", {label}" if label else ""), controller.model, len(data),
                                budget, time.perf_counter() - started, controller))
    return rows


def render(rows: list[dict], seeds: list[int]) -> str:
    names = [f"spline_{s}" for s in seeds]
    sets = list(rows[0]["force_error"])
    model_free = [r for r in rows if r["model"] == MODEL_FREE]
    discriminating = [n for n in names if all(r["ratios"][n] >= 3.0 for r in model_free)]
    lines = [
        "## Which data limit a run's fit? Its buffer's slices and the true model's own data (issue 8)", "",
        f"Command: `{command()}` — {stamp()} — {machine()}. Finished runs (their directories named in the command, "
        "scratch space not kept). Each *fresh fit* row is the run's DeLaN as its first round started it, fitted "
        "with the trainer's loss, as many updates as the row says, on one data set: the run's whole replay buffer, "
        "the buffer without the identification's open-loop excitation, without that and iteration 1, or the true "
        "model's closed loop on the run's training family with inertia-shaped noise at the run's noise fraction, as "
        "many rows (a diagnosis's data source only). Force error: the loss's relative RMS force error on 20 random "
        "batches of each data set. Along the splines: the model's `D qddot + C qdot + G` at the splines' reference "
        "states minus the true model's, RMS over the true torque's RMS; G-hat error: the RMS of G-hat - G at those "
        "positions, per joint (N m). Ratio: RMSE over the true model's under the "
        f"run's final gains on fresh splines drawn like the suite's `spline` (seeds {seeds}; no test reference is "
        "read). The model-free and untrained rows are the same law and gains on no model and on the run's DeLaN as "
        "initialised; the black-box MLP ablation is not in a checkpoint, so it is not here (the run's own protocol "
        "table has it on the test suite). A row `fresh fit on SET, LABEL` fits the command's `--model LABEL=...`: the "
        "run's DeLaN built with those arguments replaced, from the same fresh network weights.", "",
        f"| run | model | rows | updates | {' | '.join(f'force error: {s}' for s in sets)} | along the splines | "
        f"G-hat error | {' | '.join(names)} | geo. mean |",
        "|---|---|---|---|" + "---|" * (len(sets) + len(names) + 3),
    ]
    for r in rows:
        lines.append(f"| `{run_label(r['run'])}` ({r['env']}) | {r['model']} | {r['rows'] or '-'} | {r['updates']} | "
                     f"{' | '.join('-' if r['force_error'][s] is None else format(r['force_error'][s], '.3g') for s in sets)}"
                     f" | {r['reference_error']:.3g} | {', '.join(f'{e:.3g}' for e in r['gravity_error'])} | "
                     f"{' | '.join(format(r['ratios'][n], '.3g') for n in names)} | {r['geomean']:.3g} |")
    lines += ["", f"Discriminating splines (the true model >= 3x better than no model under every run's gains): "
              f"{discriminating}; not discriminating: {[n for n in names if n not in discriminating] or 'none'}."]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+")
    parser.add_argument("--updates", type=int, nargs="+", default=[4000], help="the fits' budgets, one row each")
    parser.add_argument("--compile", action="store_true",
                        help="run the fits' loss under torch.compile (DeLaNLoss(compile=True)): long fits")
    parser.add_argument("--seeds", type=int, nargs="+", default=[201, 202, 203, 204, 205])
    parser.add_argument("--duration", type=float, default=15.0, help="each spline's length (s), the suite's 15")
    parser.add_argument("--write", action="store_true", help="write the table to docs/results.md")
    parser.add_argument("--section", default="buffer-fit", help="the section --write fills")
    parser.add_argument("--sets", nargs="+", default=None, help="the data sets to fit on (default: all four)")
    parser.add_argument("--model", action="append", default=[], metavar="LABEL=KEY:VALUE,...",
                        help="a variant of the run's DeLaN, fitted beside it (repeatable)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    models = dict(parse_model(spec) for spec in args.model)
    rows = [row for run in args.runs for row in diagnose(run, args.updates, args.seeds, args.duration, args.compile,
                                                         models, args.sets)]
    text = render(rows, args.seeds)
    print(text)
    if args.write:
        write_section(args.section, text, {"rows": rows, "updates": args.updates, "seeds": args.seeds,
                                           "date": stamp(), "machine": machine()})


if __name__ == "__main__":
    main()
