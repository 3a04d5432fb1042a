"""A default-recipe setting chosen on validation alone: a baseline value against a candidate, on unused seeds.

The rule is fixed before the runs: on seeds the tables never use (3, 4, 5), run ``algo=llearn`` on the 2-DOF arm and
the Crazyflie with ``KEY=BASELINE`` and ``KEY=CANDIDATE`` (``algo.ablations=[]``, ``--fixed`` overrides, the rest
default); the candidate becomes the default when the geometric mean, over the six (env, seed) pairs, of validation
RMSE(candidate) / validation RMSE(baseline) is below 1. No test figure enters the choice, and none is reported here.

    python benchmarks/select_setting.py --override algo.noise_shape --values force inertia --section noise-shape-selection
    python benchmarks/select_setting.py --override algo.optim.lr --values 0.003 0.01 --labels force lr0.01 \\
        --fixed algo.noise_shape=force --section lr-selection --from DIR   # runs already made: DIR/{env}-{label}-s{seed}/
    python benchmarks/select_setting.py --override algo.updates_per_iteration --values 1000 4000 \
        --candidate-extra algo.optim.lr=0.01 --section fit-budget-selection   # a candidate of two settings
    python benchmarks/select_setting.py --override algo.fit_tolerance --values null 0.05 --labels default tol0.05 \
        --envs planar3=planar:env.n_links=3 iiwa --max-env-ratio 1.05 --from DIR   # other plants, a per-plant guard

``--envs NAME[=ENV:OVERRIDE,...]`` replaces the two shipped envs (a label, the ``+env`` name and its overrides);
``--max-env-ratio`` adds a second condition: no env's own geometric mean above it. ``--same-when FIELD``: where the
candidate's eval.json has FIELD == 0 the candidate ran as the baseline would, by construction (e.g.
``fallback_refits`` of ``algo.refit=fallback``: no round fell back), so the baseline is not run and the ratio is 1.
``--same-model`` (an ``algo.model.*`` override): where both values build the same DeLaN on an env (resolved from
the env's config alone), neither is run and the ratio is 1.
``--same-pairs FILE`` (JSON lines ``{"env": LABEL, "seed": S, "same": true|false}``, e.g. from
``benchmarks/inertia_fit.py --pairs``): where ``same`` is true the candidate's run is the baseline's by construction,
decided before any run, so neither is made and the ratio is 1.
With ``--from DIR`` a missing run is made in DIR/{env}-{label}-s{seed}/, so an interrupted selection goes on.
"""
from __future__ import annotations

import argparse
import json
import math
import tempfile
from pathlib import Path

from _report import command, compose_config, machine, run_training, stamp, write_section
from excitation import config_model
from hydra.utils import instantiate

ENVS = ("arm2dof", "crazyflie")


def parse_env(spec: str) -> tuple[str, str, list[str]]:
    """``NAME[=ENV:OVERRIDE,...]`` -> (label, env, overrides); a bare name is its own env with no overrides."""
    label, _, rest = spec.partition("=")
    env, _, overrides = (rest or label).partition(":")
    return label, env, [o for o in overrides.split(",") if o]


def same_model(spec: str, override: str, values, fixed: list[str], candidate_extra: list[str] = ()) -> bool:
    """Whether the two values of an ``algo.model.*`` override (the candidate's with ``candidate_extra``) build the
    same DeLaN on the env of ``spec``: the resolved bases, the potential's scale, whether the potential network is
    used, and every parameter's and buffer's shape (no run, no plant step)."""
    _, env, env_overrides = parse_env(spec)
    built = []
    for value, extra in zip(values, ([], list(candidate_extra))):
        cfg = compose_config([f"+env={env}", *env_overrides, *fixed, f"{override}={value}", *extra])
        model = config_model(cfg, instantiate(cfg.env.task))
        built.append((model.potential_basis, model.basis_scale, model.inertia_basis, model.potential_network_used,
                      {k: tuple(v.shape) for k, v in model.state_dict().items()}))
    return built[0] == built[1]


def run_result(run: Path | None, env: str, seed: int, overrides: list[str]) -> dict:
    """The run's eval.json: read from ``run/eval.json`` when it exists, else a new run in this process (into ``run``
    when given, so that it is kept)."""
    if run is not None and (run / "eval.json").exists():
        return json.loads((run / "eval.json").read_text())
    _, env, env_overrides = parse_env(env)  # (label, +env name, overrides)
    out = run if run is not None else Path(tempfile.mkdtemp(prefix=f"select-{env}-{seed}-"))
    return run_training([f"+env={env}", *env_overrides, "algo=llearn", f"seed={seed}", *overrides, "algo.ablations=[]",
                         "logger=none", "progress=false", "plot=false"], out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--override", required=True, help="the config key, e.g. algo.noise_shape")
    parser.add_argument("--values", nargs=2, required=True, metavar=("BASELINE", "CANDIDATE"))
    parser.add_argument("--labels", nargs=2, default=None, help="the run folders' names for the two values")
    parser.add_argument("--fixed", nargs="*", default=[], help="overrides both runs share")
    parser.add_argument("--candidate-extra", nargs="*", default=[], help="further overrides of the candidate's runs only")
    parser.add_argument("--seeds", type=int, nargs="+", default=[3, 4, 5])
    parser.add_argument("--from", dest="source", type=Path, default=None, help="folder of finished runs")
    parser.add_argument("--envs", nargs="+", default=list(ENVS), help="NAME or NAME=ENV:OVERRIDE,... (see above)")
    parser.add_argument("--max-env-ratio", type=float, default=None, help="no env's geometric mean above this")
    parser.add_argument("--section", default="setting-selection")
    parser.add_argument("--same-when", default=None, metavar="FIELD",
                        help="the candidate's eval.json FIELD == 0 means it ran as the baseline: ratio 1, no baseline run")
    parser.add_argument("--same-pairs", type=Path, default=None, metavar="FILE",
                        help="JSON lines {env, seed, same}: where same, the candidate is the baseline (no run, ratio 1)")
    parser.add_argument("--same-model", action="store_true",
                        help="(an algo.model.* override) where both values build the same DeLaN: ratio 1, no run")
    parser.add_argument("--write", action="store_true")
    args = parser.parse_args()
    labels = args.labels or args.values
    unchanged, reason = set(), {}
    if args.same_pairs is not None:
        pairs = [json.loads(line) for line in args.same_pairs.read_text().splitlines() if line.strip()]
        unchanged = {(p["env"], int(p["seed"])) for p in pairs if p["same"]}
        reason = {pair: args.same_pairs.name for pair in unchanged}
    if args.same_model:
        if not args.override.startswith("algo.model."):
            raise SystemExit(f"--same-model compares the DeLaN the two values build: it needs an algo.model.* "
                             f"override, got {args.override}.")
        for spec in args.envs:
            if same_model(spec, args.override, args.values, args.fixed, args.candidate_extra):
                new = {(parse_env(spec)[0], seed) for seed in args.seeds} - unchanged
                unchanged |= new
                reason.update({pair: "the same model" for pair in new})
    rows, ratios, per_env = [], [], {}
    for spec in args.envs:
        env = parse_env(spec)[0]
        for seed in args.seeds:
            if (env, seed) in unchanged:
                ratios.append(1.0)
                per_env.setdefault(env, []).append(1.0)
                rows.append(f"| {env} | {seed} | = candidate (not run) | = baseline (not run: {reason[env, seed]}) "
                            "| 1.000 |")
                continue
            extras = ([], args.candidate_extra)
            runs = [(None if args.source is None else args.source / f"{env}-{label}-s{seed}", spec, seed,
                     [*args.fixed, f"{args.override}={v}", *extra]) for v, label, extra in zip(args.values, labels, extras)]
            candidate = run_result(*runs[1])  # first: it may make the baseline's run unnecessary
            same = args.same_when is not None and candidate.get(args.same_when) == 0
            value = [float(candidate["validation"]["rmse"]) if same else float(run_result(*runs[0])["validation"]["rmse"]),
                     float(candidate["validation"]["rmse"])]
            ratio = value[1] / value[0]
            ratios.append(ratio)
            per_env.setdefault(env, []).append(ratio)
            baseline = f"= candidate ({args.same_when} 0)" if same else f"{value[0]:.4g}"
            rows.append(f"| {env} | {seed} | {baseline} | {value[1]:.4g} | {ratio:.3f} |")
    geo = lambda xs: math.exp(sum(math.log(r) for r in xs) / len(xs))  # noqa: E731
    mean, env_means = geo(ratios), {env: geo(xs) for env, xs in per_env.items()}
    base, cand = args.values
    guard = args.max_env_ratio is None or max(env_means.values()) <= args.max_env_ratio
    choice = cand if mean < 1 and guard else base
    fixed = f" with `{' '.join(args.fixed)}`" if args.fixed else ""
    extra = f" (the candidate also with `{' '.join(args.candidate_extra)}`)" if args.candidate_extra else ""
    lines = [f"## `{args.override}` chosen on validation: {base} or {cand} (issues 7 and 8)", "",
             f"Command: `{command()}` — {stamp()} — {machine()}.",
             f"The rule, fixed before the runs: on seeds no table uses, `algo=llearn`{fixed} with each value"
             f"{extra} (`algo.ablations=[]`, the rest default); {cand} becomes the default if the geometric mean of the "
             f"validation RMSE ratios {cand} / {base} is below 1"
             + (f" and no env's own geometric mean is above {args.max_env_ratio}" if args.max_env_ratio else "")
             + ". No test figure enters the choice."
             + (f" Where the candidate's `{args.same_when}` is 0 it ran as the baseline would (by construction), so the "
                "baseline was not run and the ratio is 1." if args.same_when else "")
             + (f" Where `{args.same_pairs.name}` says the candidate runs as the baseline (decided before any run) "
                "neither was run and the ratio is 1." if args.same_pairs else "")
             + (" Where both values build the same DeLaN on an env (its resolved bases and scale, whether it uses "
                "the potential network, and every parameter's shape, from the env's config alone) neither was run "
                "and the ratio is 1."
                if args.same_model else ""), "",
             f"| env | seed | validation RMSE, {base} | validation RMSE, {cand} | {cand} / {base} |",
             "|---|---|---|---|---|", *rows, "",
             "Geometric mean of the ratios per env: " + ", ".join(f"{e} {m:.4f}" for e, m in env_means.items()) + ".",
             "",
             f"Geometric mean of the ratios: {mean:.4f}, so the default `{args.override}` is **{choice}**."]
    markdown = "\n".join(lines)
    print(markdown)
    if args.write:
        write_section(args.section, markdown, {"override": args.override, "values": args.values, "seeds": args.seeds,
                                                "fixed": args.fixed, "candidate_extra": args.candidate_extra,
                                                "envs": args.envs, "ratios": ratios, "env_means": env_means,
                                                "geometric_mean": mean, "max_env_ratio": args.max_env_ratio,
                                                "same_when": args.same_when,
                                                "same_pairs": sorted(unchanged),
                                                "choice": choice})


if __name__ == "__main__":
    main()
