"""The identification's gravity-like share on every shipped plant, and where ``algo.basis_min_share`` drops the basis.

For each plant and seed, the samples a default run's identification phase fits (as ``benchmarks/inertia_fit.py``:
the excitation of ``benchmarks/excitation.py``), and ``estimate_scales``' ``potential_share`` per coordinate: the RMS
of the fitted gravity-like part ``P phi(q)`` about its mean over the RMS of the applied force. No true model is read.
``basis``: what ``algo.model.potential_basis`` builds on the plant (``auto`` builds none above
``basis_max_functions``); ``kept``: whether the basis survives ``algo.basis_min_share`` (the largest share at or
above it).

``--write`` puts the table into section ``potential-share`` of docs/results.md (``--section``: another);
``--pairs FILE`` writes one JSON line per (plant, seed), ``same`` where the threshold leaves the run as it is without
one (no basis built, or the basis kept), for ``benchmarks/select_setting.py --same-pairs FILE``: decided before any
run, from the identification alone.

    python benchmarks/potential_share.py [--seeds 15 16 17] [--threshold 0.12] [--write] [--pairs FILE]
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from _report import command, machine, stamp, write_section
from excitation import PLANTS, SELECTION_LABELS, config_model, identification_samples

from llearn_torchrl.trainers.identification import estimate_scales


def probe(label: str, seed: int, threshold: float | None) -> dict:
    cfg, task, samples = identification_samples(label, seed)
    model = config_model(cfg, task)
    share = estimate_scales(*samples, task.angular)["potential_share"]
    threshold = float(cfg.algo.basis_min_share) if threshold is None else threshold
    built = model.potential_basis is not None
    kept = built and not (model.basis_auto and max(share) < threshold)
    return {"plant": label, "seed": seed, "kept_samples": len(samples[0]), "share": share, "threshold": threshold,
            "basis_built": built, "basis_kept": kept, "same": kept or not built}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[15, 16, 17])
    parser.add_argument("--plants", nargs="+", default=list(PLANTS), choices=list(PLANTS))
    parser.add_argument("--threshold", type=float, default=None, help="default: the config's algo.basis_min_share")
    parser.add_argument("--write", action="store_true")
    parser.add_argument("--section", default="potential-share", help="the section --write fills")
    parser.add_argument("--pairs", type=Path, default=None, help="write the threshold's decision per (plant, seed)")
    args = parser.parse_args()
    rows = [probe(label, seed, args.threshold) for label in args.plants for seed in args.seeds]
    threshold = rows[0]["threshold"]
    lines = [
        "## The identification's gravity-like share, plant by plant (issue 8)", "",
        f"Command: `{command()}` — {stamp()} — {machine()}. Each default run's identification samples (the script's "
        "docstring); share: the RMS of the fitted gravity-like force `P phi(q)` about its mean over the applied "
        f"force's RMS, per coordinate (no true model). Basis: built by `potential_basis=auto`; kept: the largest "
        f"share is at least `basis_min_share` = {threshold:g}.", "",
        "| plant | seed | samples | share per coordinate | largest | basis | kept |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r['plant']} | {r['seed']} | {r['kept_samples']} | {', '.join(f'{x:.3f}' for x in r['share'])} "
                     f"| {max(r['share']):.3f} | {'yes' if r['basis_built'] else 'none'} | "
                     f"{'yes' if r['basis_kept'] else '-'} |")
    spread = {label: [max(r["share"]) for r in rows if r["plant"] == label] for label in args.plants}
    lines += ["", "Generated from the figures above: the largest share per plant, "
              + "; ".join(f"{label} {min(v):.3f}-{max(v):.3f}" for label, v in spread.items())
              + f"; the basis dropped on {sum(r['basis_built'] and not r['basis_kept'] for r in rows)} of "
                f"{sum(r['basis_built'] for r in rows)} (plant, seed) pairs that build one."]
    text = "\n".join(lines)
    print(text)
    if args.pairs is not None:
        args.pairs.write_text("".join(json.dumps({"env": SELECTION_LABELS.get(r["plant"], r["plant"]), "seed": r["seed"],
                                                  "same": r["same"], "largest_share": max(r["share"])}) + "\n"
                                      for r in rows))
    if args.write:
        write_section(args.section, text, {"machine": machine(), "date": stamp(), "command": command(), "rows": rows})


if __name__ == "__main__":
    main()
