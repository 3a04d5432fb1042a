"""The identification's constant-inertia fit, forward against inverse, on every shipped plant's own excitation.

For each plant and seed, the excitation exactly as a default run's identification phase makes it (as
``benchmarks/excitation.py``: the training references, ``env.num_envs`` systems, ``algo.noise_fraction`` of the limits,
env seed ``seed + 2``, forces seed ``seed + 3``), then ``estimate_scales`` both ways: ``forward`` (force on
acceleration, the default) and ``inverse`` (acceleration on force). Each inertia scale (the geometric mean of the
fitted matrix's positive eigenvalues, the DeLaN's energy unit) and diagonal is divided by the true mean D's over the
visited states: a yardstick no method reads. ``pd``: whether the inverse fit's matrix came out positive definite.
``inverse / forward``: the ratio of the two fits' scales, which reads no true model; ``algo.inertia_prior=auto`` sets
the prior where the inverse fit is positive definite and this ratio is above ``algo.inertia_prior_ratio``.

``--write`` puts the table into section ``inertia-fit`` of docs/results.md; ``--pairs FILE`` writes one JSON line per
(plant, seed) with auto's decision, which ``benchmarks/select_setting.py --same-pairs FILE`` reads (where auto sets
no prior the candidate's run is the default's, so neither is run).

    python benchmarks/inertia_fit.py [--seeds 3 4 5] [--write] [--pairs FILE]
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from _report import command, machine, stamp, write_section
from excitation import PLANTS, SELECTION_LABELS, identification_samples

from llearn_torchrl.trainers.identification import INERTIA_FITS, estimate_scales


def _scale(M: torch.Tensor) -> float:
    eig = torch.linalg.eigvalsh(0.5 * (M + M.T))
    return float(eig[eig > 0].log().mean().exp())


@torch.no_grad()
def probe(label: str, seed: int) -> dict:
    cfg, task, samples = identification_samples(label, seed)
    truth = task.true_model().mass_matrix(samples[0]).double().mean(0)
    row = {"plant": label, "seed": seed, "kept": len(samples[0])}
    scale = {}
    for fit in INERTIA_FITS:
        scales = estimate_scales(*samples, task.angular, inertia_fit=fit)
        M = torch.tensor(scales["inertia_matrix"], dtype=torch.float64)
        scale[fit] = scales["inertia_scale"]
        row[fit] = {"scale_ratio": scales["inertia_scale"] / _scale(truth),
                    "diagonal_ratio": (M.diagonal() / truth.diagonal()).tolist(),
                    "pd": bool((torch.linalg.eigvalsh(0.5 * (M + M.T)) > 0).all())}
    # algo.inertia_prior=auto's decision, from the two fits alone (trainers.LLearningTrainer._identify)
    row["inverse_over_forward"] = scale["inverse"] / scale["forward"]
    row["auto_threshold"] = float(cfg.algo.inertia_prior_ratio)
    row["auto_sets_prior"] = row["inverse"]["pd"] and row["inverse_over_forward"] > row["auto_threshold"]
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[3, 4, 5])
    parser.add_argument("--write", action="store_true")
    parser.add_argument("--pairs", type=Path, default=None, help="write auto's decision per (plant, seed) here")
    args = parser.parse_args()
    rows = [probe(label, seed) for label in PLANTS for seed in args.seeds]
    fmt = lambda xs: ", ".join(f"{x:.2g}" for x in xs)  # noqa: E731
    lines = [
        "## The identification's inertia fit, forward against inverse (issue 8)", "",
        f"Command: `{command()}` — {stamp()} — {machine()}. Each default run's identification excitation (the "
        "script's docstring), fitted both ways by `estimate_scales`; every figure is the fit's over the true mean D's "
        "over the visited states (1 = exact), a yardstick no method reads. Scale: the geometric mean of the positive "
        "eigenvalues (the DeLaN's energy unit).", "",
        f"`inverse / forward` is the ratio of the two fits' scales (no true model); `auto` says whether "
        f"`algo.inertia_prior=auto` starts D-hat from the inverse fit (positive definite and the ratio above "
        f"{rows[0]['auto_threshold']:g}).", "",
        "| plant | seed | kept | scale, forward | scale, inverse | diagonal, forward | diagonal, inverse | inverse PD "
        "| inverse / forward | auto |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        f, i = r["forward"], r["inverse"]
        lines.append(f"| {r['plant']} | {r['seed']} | {r['kept']} | {f['scale_ratio']:.2f} | {i['scale_ratio']:.2f} | "
                     f"{fmt(f['diagonal_ratio'])} | {fmt(i['diagonal_ratio'])} | {'yes' if i['pd'] else 'no'} | "
                     f"{r['inverse_over_forward']:.2f} | {'prior' if r['auto_sets_prior'] else '-'} |")
    spread = {fit: [r[fit]["scale_ratio"] for r in rows] for fit in INERTIA_FITS}
    fired = [f"{r['plant']} seed {r['seed']}" for r in rows if r["auto_sets_prior"]]
    lines += ["", "Generated from the figures above: scale over the truth's, forward "
                  f"{min(spread['forward']):.2f}-{max(spread['forward']):.2f}, inverse "
                  f"{min(spread['inverse']):.2f}-{max(spread['inverse']):.2f}; the inverse fit not positive definite "
                  f"on {sum(not r['inverse']['pd'] for r in rows)} of {len(rows)} (plant, seed) pairs; auto sets the "
                  f"prior on {', '.join(fired) or 'none'}."]
    text = "\n".join(lines)
    print(text)
    if args.pairs is not None:
        args.pairs.write_text("".join(json.dumps({"env": SELECTION_LABELS.get(r["plant"], r["plant"]), "seed": r["seed"],
                                                  "same": not r["auto_sets_prior"],
                                                  "inverse_over_forward": r["inverse_over_forward"]}) + "\n"
                                      for r in rows))
    if args.write:
        write_section("inertia-fit", text, {"machine": machine(), "date": stamp(), "command": command(), "rows": rows})


if __name__ == "__main__":
    main()
