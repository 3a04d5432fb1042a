"""Issue 8's diagnosis of a run that does not train: is it the data, or how the rounds fitted it?

    python benchmarks/refit_diagnosis.py RUN_DIR [RUN_DIR ...] --updates 4000 [--write]

For each finished L-Learning run (its ``checkpoint.pt``, ``state.pt`` with the replay buffer, ``eval.json``), the
same DeLaN architecture and units are fitted again on that run's own replay buffer (its transitions, the trainer's
loss: finite-difference accelerations, the run's force scale, Adam at ``algo.optim.lr`` with its warm-up and a
cosine over ``--updates``), once from the initial weights (``fresh``) and once from the run's kept model (``warm``).
Each model then drives the run's final gains on the run's own validation references (never a test reference). If
the refits validate far better than the kept model, the data allowed a better model than the rounds' fit reached.
``--write`` puts the table into section ``refit-diagnosis`` of docs/results.md.
"""
from __future__ import annotations

import argparse
import copy
import time
from pathlib import Path

import torch
from _report import command, machine, run_label, stamp, write_section
from tensordict import TensorDict

from llearn_torchrl.checkpoint import load_controller
from llearn_torchrl.envs import TrajectoryStack
from llearn_torchrl.envs.registry import make_task
from llearn_torchrl.evaluation import evaluate_suite
from llearn_torchrl.objectives import DeLaNLoss
from llearn_torchrl.trainers.factories import make_lr_scheduler, make_optimizer, replay_buffer_rows


def _buffer(trainer: dict) -> TensorDict:
    """The run's stored transitions, as the trainer's loss reads them."""
    rows = replay_buffer_rows(trainer["replay_buffer"])
    return TensorDict({"q": rows["q"], "qdot": rows["qdot"], "action": rows["next", "u_applied"],
                       "next": {"q": rows["next", "q"], "qdot": rows["next", "qdot"]}}, batch_size=rows.batch_size)


def _loss(controller, trainer: dict, compile: bool = False) -> DeLaNLoss:
    """The trainer's loss on ``controller``'s model: finite-difference accelerations, the run's force scale."""
    return DeLaNLoss(controller.model, control_dt=controller.control_dt,
                     force_scale=torch.tensor(trainer["scales"]["force_scale"]), compile=compile)


def fresh_copy(kept, seed: int = 0):
    """A copy of ``kept`` (a controller on a DeLaN) with its networks' weights drawn afresh and its basis's reset,
    the identification's units and inertia prior kept: the run's model as its first round started it."""
    controller = copy.deepcopy(kept)
    torch.manual_seed(seed)
    for module in controller.model.modules():
        if isinstance(module, torch.nn.Linear):
            module.reset_parameters()
    if hasattr(controller.model, "reset_basis"):  # a DeLaN's basis weights as they started (none: a no-op)
        controller.model.reset_basis()
    return controller


def _fit(controller, data: TensorDict, trainer: dict, algo: dict, updates: int, seed: int,
         compile: bool = False) -> float:
    loss = _loss(controller, trainer, compile)
    optimizer = make_optimizer(controller.model, lr=algo["optim"]["lr"])
    schedule = make_lr_scheduler(optimizer, total_updates=updates, warmup_updates=algo["optim"]["warmup_updates"],
                                 final_fraction=algo["optim"]["final_lr_fraction"])
    generator = torch.Generator().manual_seed(seed)
    relative = []
    for _ in range(updates):
        out = loss(data[torch.randint(len(data), (int(algo["batch_size"]),), generator=generator)])
        optimizer.zero_grad(set_to_none=True)
        out["loss_delan"].backward()
        optimizer.step()
        schedule.step()
        relative.append(float(out["force_relative_error"]))
    return sum(relative[-10:]) / 10


def diagnose(run: Path, updates: int, seed: int = 0) -> list[dict]:
    state = torch.load(run / "state.pt", weights_only=False, map_location="cpu")
    trainer, config = state["trainer"], state["config"]
    kept, _ = load_controller(run / "checkpoint.pt")
    env_cfg = config["env"]
    task = make_task(env_cfg["name"], {k: v for k, v in env_cfg["task"].items() if k != "_target_"})
    refs = list(env_cfg["validation_trajectory"])
    validation = task.env(TrajectoryStack({r: task.reference(r) for r in refs}), batch_size=len(refs),
                          max_tracking_error=None)
    data = _buffer(trainer)
    last = trainer["history"][-1] if trainer["history"] else {}
    rows = [{"run": str(run), "model": "kept (the run's own fit)", "updates": int(trainer["updates"]),
             "force_relative_error": last.get("force_relative_error"),
             "validation_rmse": evaluate_suite(kept.wrap_env(validation), kept).mean("rmse"), "wall_s": 0.0}]
    for start in ("fresh", "warm"):
        controller = fresh_copy(kept, seed) if start == "fresh" else copy.deepcopy(kept)
        started = time.perf_counter()
        relative = _fit(controller, data, trainer, config["algo"], updates, seed)
        rows.append({"run": str(run), "model": f"{start} refit of its buffer", "updates": updates,
                     "force_relative_error": relative,
                     "validation_rmse": evaluate_suite(controller.wrap_env(validation), controller).mean("rmse"),
                     "wall_s": time.perf_counter() - started})
        print(rows[-1], flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+")
    parser.add_argument("--updates", type=int, default=4000)
    parser.add_argument("--write", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = [row for run in args.runs for row in diagnose(run, args.updates)]
    lines = [
        "## Is it the data or the fit? A run's buffer refitted (issue 8)", "",
        f"Command: `{command()}` — {stamp()} — {machine()}. Each run's kept model, then the same DeLaN (architecture, "
        "units) fitted again on that run's own replay buffer with the trainer's loss and learning rate: from the "
        "initial weights (*fresh*) and from the kept model (*warm*); every model drives the run's final gains on the "
        "run's validation references (no test reference is read). Force error: the relative RMS force error over the "
        "last 10 updates, as the trainer logs it.", "",
        "| run | model | updates | force error (training batches) | validation RMSE |", "|---|---|---|---|---|",
    ]
    lines += [f"| `{run_label(r['run'])}` | {r['model']} | {r['updates']} | "
              f"{'-' if r['force_relative_error'] is None else format(r['force_relative_error'], '.3g')} | "
              f"{r['validation_rmse']:.4g} |" for r in rows]
    text = "\n".join(lines)
    print(text)
    if args.write:
        write_section("refit-diagnosis", text, {"rows": rows, "updates": args.updates, "date": stamp(),
                                                "machine": machine()})


if __name__ == "__main__":
    main()
