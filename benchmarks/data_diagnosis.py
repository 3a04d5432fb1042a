"""A run's collected data against the true model, and what the fitted DeLaN learned from them.

It found issue 7's Crazyflie gap: the collection workers drove the plant with an energy unit of 1.0 (a DeLaN
attribute no weight sync carried), so their controller saturated and chattered, and those data taught the model a
spurious potential. The figures below tell such data from a healthy closed loop's.

For each finished L-Learning run directory (``python -m llearn_torchrl.train ... save_dataset=true``: its
``dataset.npz``, ``checkpoint.pt`` and ``eval.json``), from every recorded plant step:

* the applied force's RMS and its lag-1 autocorrelation within episodes (near -1: the closed loop chatters at the
  control rate), and the median change of ``qdot`` over one control step;
* the error of the loss's finite-difference target (the step's midpoint state and mean acceleration, as
  :class:`~llearn_torchrl.objectives.DeLaNLoss` forms it) against the true model's torque, over all steps and over
  the steps whose ``qdot`` changes by less than ``--calm`` (rad/s);
* along each test reference (its desired states), the RMS of the selected DeLaN's potential force ``G-hat`` against
  the true ``G``; and the run's test RMSE over the same-gains oracle's.

The true model appears here as a diagnosis only (what the data and the fit carry), never as a method's input.
``--write`` puts the table into section ``data-diagnosis`` of docs/results.md.

    python benchmarks/data_diagnosis.py RUN_DIR [RUN_DIR ...] [--write]
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from _report import command, machine, stamp, write_section
from hydra.utils import instantiate
from omegaconf import OmegaConf
from tensordict import TensorDict

from llearn_torchrl.data import load_dataset
from llearn_torchrl.models import DeLaN
from llearn_torchrl.objectives import DeLaNLoss


def _fmt(values) -> str:
    return ", ".join(f"{v:.2g}" for v in values)


@torch.no_grad()
def diagnose(run: Path, calm: float = 2.0) -> dict:
    """The figures above for one run directory."""
    ckpt = torch.load(run / "checkpoint.pt", weights_only=False)
    ev = json.loads((run / "eval.json").read_text())
    cfg = OmegaConf.create(ckpt["config"])
    task = instantiate(cfg.env.task)
    true = task.true_model()
    data = load_dataset(run / "dataset.npz")
    same = data.episode[1:] == data.episode[:-1]
    dt = float(data.metadata["control_dt"])
    t64 = lambda x: torch.as_tensor(x, dtype=torch.float64)  # noqa: E731
    tau = t64(data.tau)
    u, u_next = tau[:-1][same], tau[1:][same]
    autocorr = ((u - u.mean(0)) * (u_next - u_next.mean(0))).mean(0) / u.var(0).clamp_min(1e-300)
    model = DeLaN(n_dof=ckpt["n_dof"], **ckpt["model_kwargs"])
    model.load_state_dict(ckpt["model_state"])
    # the loss's own target: the step's midpoint state and mean acceleration
    step = TensorDict({"q": t64(data.q[:-1][same]), "qdot": t64(data.qdot[:-1][same]), "action": u,
                       "next": {"q": t64(data.q[1:][same]), "qdot": t64(data.qdot[1:][same])}}, batch_size=[len(u)])
    qm, vm, acc, _ = DeLaNLoss(model, control_dt=dt).samples(step)
    D, C, G = (x.double() for x in true.terms(qm.float(), vm.float()))
    target_err = u - ((D @ acc.unsqueeze(-1) + C @ vm.unsqueeze(-1)).squeeze(-1) + G)
    jump = (step["next", "qdot"] - step["qdot"]).norm(dim=-1)
    quiet = jump < calm
    potential = {}
    for name in ev["test_trajectories"]:
        ref = task.reference(name)
        t = torch.arange(0.0, ref.duration, dt, dtype=torch.float64).unsqueeze(-1)
        qd = ref(t)[0].float()
        d_hat, _, g_hat = model.terms(qd, torch.zeros_like(qd))
        d_true, _, g_true = true.terms(qd, torch.zeros_like(qd))
        trace = lambda d: d.double().diagonal(dim1=-2, dim2=-1).sum(-1).mean().item()  # noqa: E731
        potential[name] = {"g_hat_rms": g_hat.double().pow(2).mean().sqrt().item(),
                           "g_true_rms": g_true.double().pow(2).mean().sqrt().item(),
                           "d_hat_trace": trace(d_hat), "d_true_trace": trace(d_true)}
    oracle = ev.get("ablations", {}).get("oracle", {})
    ratios = {k: ev["test"][k]["rmse"] / oracle[k]["rmse"] for k in ev["test"] if k in oracle}
    overrides = run / ".hydra" / "overrides.yaml"
    return {
        "run": run.name, "env": ev["env"], "seed": ev["seed"],
        "overrides": OmegaConf.to_container(OmegaConf.load(overrides)) if overrides.exists() else [],
        "noise_sigma_final": ev.get("noise_sigma_init"), "steps": int(same.sum()),
        "force_rms": u.pow(2).mean(0).sqrt().tolist(), "force_limit": ckpt["controller_kwargs"]["action_high"],
        "force_autocorr": autocorr.tolist(), "median_qdot_change": float(jump.median()),
        "target_error_rms": target_err.pow(2).mean(0).sqrt().tolist(),
        "calm_share": float(quiet.double().mean()), "calm": calm,
        "target_error_rms_calm": target_err[quiet].pow(2).mean(0).sqrt().tolist() if quiet.any() else None,
        "potential": potential, "ratio_to_oracle": ratios,
    }


TITLE = "issue 7's Crazyflie gap"  # the first diagnosis, section data-diagnosis


def render(rows: list[dict], title: str = TITLE) -> str:
    calm = rows[0]["calm"]
    lines = [
        f"## What the collected data carry ({title})",
        "",
        f"Command: `{command()}` — {stamp()} — {machine()}.",
        "Per run: its overrides, the applied force's RMS (and the limit) and lag-1 autocorrelation over the recorded "
        "plant steps, the median change of qdot over a step, the error of the loss's finite-difference target "
        f"against the true model's torque (all steps, and steps changing qdot by < {calm:g} rad/s), and along the "
        "test references the selected DeLaN's potential force G-hat (RMS, all coordinates) against the true G; "
        "then the run's test RMSE over the same-gains oracle's. The true model is the diagnosis's yardstick only.",
        "",
        "| run | overrides | force RMS (limit) | lag-1 autocorr. | median qdot change | target error: all (calm share) "
        "| target error: calm steps |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        over = " ".join(o for o in r["overrides"] if not o.startswith(("logger", "progress", "plot", "threads",
                                                                        "hydra", "save_dataset")))
        calm_err = _fmt(r["target_error_rms_calm"]) if r["target_error_rms_calm"] else "-"
        lines.append(f"| {r['run']} | `{over}` | {_fmt(r['force_rms'])} ({_fmt(r['force_limit'])}) | "
                     f"{_fmt(r['force_autocorr'])} | {r['median_qdot_change']:.3g} | "
                     f"{_fmt(r['target_error_rms'])} ({r['calm_share']:.0%}) | {calm_err} |")
    names = list(dict.fromkeys(k for r in rows for k in r["potential"]))  # the union, in order: envs may differ
    lines += ["", "Along each test reference, the G-hat RMS and the mean trace of D-hat (the true model's in brackets), "
              "and the test RMSE / oracle (- where the run scored no oracle; each run's own env's references: a name two "
              "envs share, such as sine, is a different reference in each):", "",
              "| run | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]

    def cell(r: dict, k: str) -> str:
        p, ratio = r["potential"][k], r["ratio_to_oracle"].get(k)
        trace = f", tr D {p['d_hat_trace']:.2g} [{p['d_true_trace']:.2g}]" if "d_hat_trace" in p else ""
        return (f"G {p['g_hat_rms']:.2g} [{p['g_true_rms']:.2g}]{trace}; "
                + ("-" if ratio is None else f"{ratio:.3g}x"))

    for r in rows:
        cells = [cell(r, k) if k in r["potential"] else "-" for k in names]
        lines.append(f"| {r['run']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--calm", type=float, default=2.0, help="qdot change (rad/s) below which a step is calm")
    parser.add_argument("--write", action="store_true")
    parser.add_argument("--section", default="data-diagnosis", help="docs/results.md section (and JSON) to write")
    parser.add_argument("--title", default=TITLE, help="what the diagnosis is of (the heading)")
    args = parser.parse_args()
    rows = [diagnose(run, args.calm) for run in args.runs]
    markdown = render(rows, args.title)
    print(markdown)
    if args.write:
        write_section(args.section, markdown, {"rows": rows})


if __name__ == "__main__":
    main()
