"""Issue 17's peer tables: every method's test RMSE against its plant-step budget, and the steps to reach 1.1x oracle.

Each (method, budget, seed) is one real run of ``python -m llearn_torchrl.train`` under protocol=split, in this
process; its eval.json is cached as ``benchmarks/results/peers/ENV/METHOD-T-sS.json`` (T: the requested
``collector.total_frames``), so a sweep is resumable: a rerun skips the cached runs (``--rerun`` forces them). The
oracle row is ``algo=oracle``: the same eq. (19) law with its own gain rule on the true model. L-Learning at the
protocol budget is read from ``protocol.py``'s ``protocol-ENV.json`` at render time instead of being run again (planar:
``protocol-planar3.json``). The untrained-DeLaN and black-box-MLP rows are the ablations those L-Learning runs carry
(scored with their final gains); a reference discriminates when the oracle is >= 3x better than the model-free row.

    python benchmarks/peers.py --env arm2dof             # the sweep of PLANS["arm2dof"], 3 seeds
    python benchmarks/peers.py --env crazyflie
    python benchmarks/peers.py --env planar --seeds 0    # the planar 3-link arm (env.n_links=3), seed 0 only
    python benchmarks/peers.py --env arm2dof --render-only   # the tables and the figure from the cache
    python benchmarks/peers.py --env arm2dof --extra-run "levelled SAC=runs/sac/eval.json"  # a finished run elsewhere
    python benchmarks/peers.py --env arm2dof --quick     # 1 seed, tiny budgets, fast methods: a smoke check
"""
from __future__ import annotations

import argparse
import json
import math
import re
import shutil
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import _report
import sweep
import torch
from _report import command, geomean, machine, run_training, stamp, validation_fitted, write_section

TOLERANCE = 1.1  # "within 1.1x the oracle": a method's median RMSE over the oracle's median RMSE


@dataclass(frozen=True)
class Method:
    """One line of the figure: ``algo`` overrides run at each budget (``collector.total_frames``)."""

    key: str  # the cache file's prefix
    label: str
    overrides: tuple[str, ...]
    budgets: tuple[int, ...]
    one_seed: bool = False  # slow methods: seed 0 only (marked in the tables)
    quick: bool = True  # part of --quick
    per_budget: dict = field(default_factory=dict)  # budget -> extra overrides at that budget only


# llearn at 2,000 plant steps: five iterations would leave 144 collected steps each after the five validation
# rollouts of 240 steps, so that budget runs two iterations (1,440 collected). No ablation rows at the smaller budgets:
# this table's oracle and model-free rows are runs of their own, and its untrained / MLP rows are those of the
# protocol runs at the full budget.
_LLEARN = ("algo=llearn", "algo.ablations=[]")
# L-Learning with a larger fitting budget (issue 8: the planar 3-link fit was under-trained at 1,000 updates per
# iteration and lr 0.003, the default then); the same plant steps, not the default recipe: a fixed 4000 per round (no
# fit tolerance), force noise and one energy unit, the recipe when its runs were made
# SysID's budgets run up to L-Learning's own (issue 9: every method at L-Learning's budget), though it reaches the
# oracle in far fewer plant steps
_FIT4X = Method("llearn-fit4x", "L-Learning, 4x updates (4000 per iteration, lr 0.01; force noise, one energy unit)",
                ("algo=llearn", "algo.optim.lr=0.01", "algo.updates_per_iteration=4000", "algo.fit_tolerance=null",
                 "algo.noise_shape=force", "algo.potential_unit=energy"),
                (10000,), quick=False)
PLANS = {
    "arm2dof": {
        "protocol_budget": 10000,  # L-Learning's runs of protocol-arm2dof.json
        "methods": [
            Method("oracle", "oracle (true model, its own gains)", ("algo=oracle",), (10000,)),
            Method("modelfree", "model-free (D = C = G = 0)", ("algo=modelfree",), (10000,)),
            Method("sysid", "least-squares SysID (structure known)",
                   ("algo=sysid", "algo.build.identification_fraction=1.0"), (8, 25, 50, 100, 250, 500, 1000, 10000)),
            Method("adaptive", "Slotine-Li adaptive (structure known)", ("algo=adaptive",), (10000,)),
            Method("llearn", "**L-Learning**", _LLEARN, (2000, 5000, 10000),
                   per_budget={2000: ("collector.iterations=2",)}),
            _FIT4X,
            Method("mppi-delan", "MPPI on DeLaN", ("algo=mppi", "algo.build.world_model=delan"), (10000,),
                   quick=False),
            Method("mppi-mlp", "MPPI on MLP (PETS-like)", ("algo=mppi", "algo.build.world_model=mlp"), (10000,),
                   quick=False),
            # the levelled RL rows with their shipped settings, at L-Learning's budget (the tuned ones: TUNED)
            Method("sac", "levelled SAC", ("algo=sac", "algo.level=true"), (10000,), quick=False),
            Method("residual_sac", "residual SAC", ("algo=residual_sac",), (10000,), quick=False),
            Method("td3", "levelled TD3", ("algo=td3", "algo.level=true"), (10000,), quick=False),
        ],
    },
    "crazyflie": {
        "protocol_budget": 100000,
        "methods": [
            Method("oracle", "oracle (true model, its own gains)", ("algo=oracle",), (100000,)),
            Method("modelfree", "model-free (D = C = G = 0)", ("algo=modelfree",), (100000,)),
            Method("sysid", "least-squares SysID (structure known)",
                   ("algo=sysid", "algo.build.identification_fraction=1.0"), (8, 25, 100, 250, 1000, 10000, 100000)),
            Method("adaptive", "Slotine-Li adaptive (structure known)", ("algo=adaptive",), (100000,)),
            Method("llearn", "**L-Learning**", _LLEARN, (100000,)),
            # the arm's budget and L-Learning's (about 10 min a run here at 100,000: a planner step per plant step)
            Method("mppi-delan", "MPPI on DeLaN", ("algo=mppi", "algo.build.world_model=delan"), (10000, 100000),
                   quick=False),
            Method("mppi-mlp", "MPPI on MLP (PETS-like)", ("algo=mppi", "algo.build.world_model=mlp"), (10000, 100000),
                   quick=False),
            # levelled TD3 with its shipped settings (the arm's tuned ones lost to them there, so none are borrowed)
            Method("td3", "levelled TD3", ("algo=td3", "algo.level=true"), (100000,), quick=False),
        ],
    },
    # The planar 3-link arm: L-Learning's runs at 10,000 steps, with their ablation rows, are protocol-planar3.json's
    "planar": {
        "protocol_budget": 10000,
        "protocol_env": "planar3",
        "env_overrides": ("env.n_links=3",),
        "methods": [
            Method("oracle", "oracle (true model, its own gains)", ("algo=oracle",), (10000,)),
            Method("modelfree", "model-free (D = C = G = 0)", ("algo=modelfree",), (10000,)),
            Method("sysid", "least-squares SysID (structure known)",
                   ("algo=sysid", "algo.build.identification_fraction=1.0"), (25, 100, 1000, 10000)),
            Method("adaptive", "Slotine-Li adaptive (structure known)", ("algo=adaptive",), (10000,)),
            Method("llearn", "**L-Learning**", _LLEARN, (10000,)),
            _FIT4X,
            Method("llearn-fit4x-mix", "L-Learning, 4x updates, trained on random_mix (force noise, one energy unit)",
                   (*_FIT4X.overrides, "env.train_trajectory=random_mix"), (10000,), quick=False),
            Method("mppi-delan", "MPPI on DeLaN", ("algo=mppi", "algo.build.world_model=delan"), (10000,),
                   quick=False),
            Method("mppi-mlp", "MPPI on MLP (PETS-like)", ("algo=mppi", "algo.build.world_model=mlp"), (10000,),
                   quick=False),
        ],
    },
}
# the methods that get a "tuned" row once benchmarks/sweep.py has exported their study on the env: the row runs the
# method's base overrides plus the study's best settings, at the sweep's trial budget. Tuned L-Learning keeps its
# ablations: its swept gain rates change what the oracle achieves with its gains, so it carries its own same-gains
# oracle (and model-free law) to be read against
TUNED = {"llearn": ("algo=llearn",), "sac": ("algo=sac", "algo.level=true"), "residual_sac": ("algo=residual_sac",),
         "td3": ("algo=td3", "algo.level=true")}
# the budgets of a tuned row (default: the sweep's trial budget alone). The RL rows also run at the largest budget
# this machine allows them (issue 9), the paper-protocol SAC / TD3 table's largest: settings chosen at 10,000 steps
TUNED_BUDGETS = {"arm2dof": {"sac": (10000, 50000), "residual_sac": (10000, 50000), "td3": (10000, 50000)}}
# issue 9: where a full sweep would not fit this machine, an env reuses another env's choices (the arm's, swept on its
# validation references): env -> method -> (the swept env, the budgets). The Crazyflie's RL rows run at L-Learning's
# budget there, 100,000 plant steps; L-Learning borrows its tuned settings the same way (the same tuning budget)
BORROWED = {"crazyflie": {"llearn": ("arm2dof", (100000,)), "sac": ("arm2dof", (100000,)),
                          "residual_sac": ("arm2dof", (100000,))}}


def plan_methods(env: str) -> list[Method]:
    """PLANS[env]'s methods, then a tuned row per exported study (benchmarks/results/sweeps/ENV_METHOD.json), then a
    row per study borrowed from another env (``BORROWED``)."""
    methods = list(PLANS[env]["methods"])
    rows = [(key, env, TUNED_BUDGETS.get(env, {}).get(key, (10000,))) for key in TUNED]
    rows += [(key, swept, budgets) for key, (swept, budgets) in BORROWED.get(env, {}).items()]
    for key, swept, budgets in rows:
        best = sweep.best_overrides(swept, key)
        if best is None:
            continue
        trials = len(json.loads(sweep.sweep_path(swept, key).read_text())["trials"])
        own = swept == env
        label = sweep.LABELS[key] + (", tuned" if own else f", {swept}'s tuned settings")
        methods.append(Method(f"{key}-tuned" if own else f"{key}-{swept}-tuned",
                              f"{label} ({trials}-trial sweep, sweeps-{swept})", (*TUNED[key], *best), budgets,
                              quick=False))
    return methods


# the rows of L-Learning's own ablations (train.py's algo.ablations), scored with each run's final gains
ABLATIONS = {"untrained": "untrained DeLaN (L-Learning's gains)", "mlp": "black-box MLP model (L-Learning's gains)"}
DISCRIMINATES = 3.0  # a test reference discriminates when the oracle's median RMSE is >= 3x lower than model-free's
# --quick: one seed, these budgets (the first of each method's list is replaced), the methods marked quick
QUICK = {"arm2dof": {"sysid": (100,), "llearn": (2000,), "adaptive": (2000,), "modelfree": (2000,), "oracle": (2000,)},
         "crazyflie": {"sysid": (500,), "llearn": (20000,), "adaptive": (5000,), "modelfree": (5000,),
                       "oracle": (5000,)},
         "planar": {"sysid": (100,), "llearn": (2000,), "adaptive": (2000,), "modelfree": (2000,), "oracle": (2000,)}}
_QUICK_LLEARN = ("collector.iterations=2", "algo.updates_per_iteration=20")


def cache_dir(env: str, quick: bool = False) -> Path:
    return _report.RESULTS_DIR / ("peers-quick" if quick else "peers") / env


def cache_path(env: str, key: str, budget: int, seed: int, quick: bool = False) -> Path:
    return cache_dir(env, quick) / f"{key}-{budget}-s{seed}.json"


def _slim(result: dict) -> dict:
    """The eval.json fields the tables read (small enough to commit): no gains matrices or scales; the ablations' test
    scores (the ablation rows) are kept."""
    keep = ("env", "algo", "seed", "samples", "test", "test_trajectories", "train_trajectory", "validation_trajectory",
            "train_time_s", "wall_s", "world_model", "identification_steps", "validation_steps", "validation_fitted",
            "ablations")
    return {k: result[k] for k in keep if k in result}


def _rows_by(runs: dict, labels: dict, describe, joiner: str) -> dict[str, list[str]]:
    """The rows' labels grouped by what ``describe(run)`` says of their runs (the distinct answers, joined)."""
    groups: dict[str, list[str]] = {}
    for key, budgets in runs.items():
        said = sorted({describe(r) for seeds in budgets.values() for r in seeds})
        groups.setdefault(joiner.join(said), []).append(labels[key])
    return groups


def validation_note(runs: dict, labels: dict) -> str:
    """One generated line: which rows fitted their models on the validation rollouts (the validation references
    then are training references too) and which held them out."""
    fitted, held = [], []
    for key, budgets in runs.items():
        flags = {validation_fitted(r) for seeds in budgets.values() for r in seeds}
        (fitted if True in flags else held).append(labels[key] + (" (some of its runs)" if len(flags) > 1 else ""))
    return ("Validation rollouts (counted by every row): fitted on, so also training data, by "
            + (", ".join(fitted) if fitted else "no row") + "; held out of any fit by "
            + (", ".join(held) if held else "no row") + ".")


def run_sweep(env: str, seeds: list[int], methods: list[Method], *, rerun: bool, quick: bool) -> None:
    """Run every missing (method, budget, seed) in turn, caching each eval.json as soon as it is written."""
    tmp = Path(tempfile.mkdtemp(prefix=f"peers-{env}-"))
    for method in methods:
        budgets = QUICK[env].get(method.key, method.budgets[:1]) if quick else method.budgets
        for budget in budgets:
            if method.key == "llearn" and budget == PLANS[env]["protocol_budget"] and not quick:
                continue  # read from protocol-ENV.json at render time
            for seed in ([seeds[0]] if method.one_seed else seeds):
                path = cache_path(env, method.key, budget, seed, quick)
                extra = list(method.per_budget.get(budget, ()))
                if quick and method.key == "llearn":
                    extra += list(_QUICK_LLEARN)
                overrides = [f"+env={env}", *PLANS[env].get("env_overrides", ()), *method.overrides,
                             f"collector.total_frames={budget}", f"seed={seed}", "logger=none", "progress=false",
                             "plot=false", *extra]
                # a tuned row whose study has found other settings since it ran is run again
                stale = method.key.endswith("-tuned") and path.exists() and (
                    json.loads(path.read_text()).get("overrides") != overrides)
                if path.exists() and not rerun and not stale:
                    continue
                started = time.perf_counter()
                print(f"[peers] {env} {method.key} T={budget} seed={seed}: {' '.join(overrides)}", flush=True)
                result = run_training(overrides, tmp / f"{method.key}-{budget}-s{seed}")
                result = {**_slim(result), "overrides": overrides}
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(json.dumps(result, indent=1))
                print(f"[peers]   done in {time.perf_counter() - started:.0f} s: {result['samples']} samples, "
                      f"test RMSE {[round(v['rmse'], 6) for v in result['test'].values()]}", flush=True)
    shutil.rmtree(tmp, ignore_errors=True)


def add_extra_runs(env: str, extra: list[str], quick: bool) -> None:
    """Copy finished runs (``LABEL=PATH``, PATH an eval.json or its run directory) into the cache under LABEL."""
    for item in extra:
        label, sep, where = item.partition("=")
        if not sep or not label:
            raise ValueError(f"--extra-run: expected LABEL=PATH/eval.json, got {item!r}.")
        path = Path(where)
        path = path / "eval.json" if path.is_dir() else path
        if not path.exists():
            print(f"[peers] --extra-run {label}: {path} does not exist (yet); skipped", file=sys.stderr)
            continue
        result = json.loads(path.read_text())
        if result.get("env") != env:
            raise ValueError(f"--extra-run {label}: {path} is a run on {result.get('env')!r}, expected {env!r}.")
        key = "extra-" + re.sub(r"[^A-Za-z0-9_.]+", "_", label)
        target = cache_path(env, key, int(result["samples"]), int(result["seed"]), quick)
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(json.dumps({**_slim(result), "label": label, "source": str(path)}, indent=1))


def load_cache(env: str, quick: bool) -> dict[str, dict[int, list[dict]]]:
    """``{method key: {budget: [eval dicts, by seed]}}`` of the cached runs."""
    out: dict[str, dict[int, list[dict]]] = {}
    folder = cache_dir(env, quick)
    for path in sorted(folder.glob("*.json")) if folder.exists() else []:
        match = re.fullmatch(r"(.+)-(\d+)-s(\d+)\.json", path.name)
        if match is None:
            continue
        out.setdefault(match.group(1), {}).setdefault(int(match.group(2)), []).append(json.loads(path.read_text()))
    for runs in out.values():
        for seeds in runs.values():
            seeds.sort(key=lambda r: r["seed"])
    return out


def ablation_runs(llearn: dict[int, list[dict]]) -> tuple[int | None, dict[str, list[dict]]]:
    """The ablation rows of L-Learning's largest budget whose every run carries them: each run's ``ablations[key]``
    (its test scores with that run's final gains) as a run of its own, at that run's plant steps."""
    carried = [b for b, seeds in llearn.items() if all(set(ABLATIONS) <= set(r.get("ablations", {})) for r in seeds)]
    if not carried:
        return None, {}
    budget = max(carried)
    return budget, {key: [{"seed": r["seed"], "samples": r["samples"], "test": r["ablations"][key]}
                          for r in llearn[budget]] for key in ABLATIONS}


def discriminates(summary: dict, refs: list[str]) -> dict[str, dict] | None:
    """Per test reference, whether the oracle is >= DISCRIMINATES x better (lower median RMSE) than the model-free
    row of this table (its largest budget), with that ratio; None without a model-free row."""
    rows = summary["methods"].get("modelfree")
    if not rows:
        return None
    row = rows[max(rows)]
    return {ref: {"ratio": row["ratio"][ref], "discriminates": row["ratio"][ref] >= DISCRIMINATES} for ref in refs}


def protocol_runs(env: str, budget: int) -> tuple[list[dict], str]:
    """L-Learning's runs of issue 7's protocol-ENV.json, when they are full runs at ``budget`` plant steps."""
    path = _report.RESULTS_DIR / f"protocol-{env}.json"
    if not path.exists():
        return [], f"{path.name} is missing"
    data = json.loads(path.read_text())
    runs = [_slim(r) for r in data.get("runs", []) if int(r["samples"]) == budget]
    if "--quick" in data.get("command", "") or not runs:
        return [], f"{path.name} ({data.get('command')}) holds no full runs at {budget} plant steps"
    return runs, f"`{data['command']}` ({data['date']})"


# ---- the figures: pure functions of the eval dicts, so the test can feed them synthetic runs


def median(values: list[float]) -> float:
    """The median, with a diverged run (inf or nan) counted as inf: it can only push the median up."""
    return statistics.median([v if math.isfinite(v) else math.inf for v in values])


def summarise(runs: dict[str, dict[int, list[dict]]], refs: list[str]) -> dict:
    """Per method and budget: the seeds' RMSE per reference, their medians, the ratio to the oracle's median and the
    geometric mean of those ratios over the references (per seed too, for the figure's spread)."""
    oracle = {ref: median([r["test"][ref]["rmse"] for seeds in runs["oracle"].values() for r in seeds]) for ref in refs}
    out = {}
    for key, budgets in runs.items():
        rows = {}
        for budget, seeds in sorted(budgets.items()):
            rmse = {ref: [r["test"][ref]["rmse"] for r in seeds] for ref in refs}
            med = {ref: median(v) for ref, v in rmse.items()}
            per_seed = [geomean([r["test"][ref]["rmse"] / oracle[ref] for ref in refs]) for r in seeds]
            rows[budget] = {
                "seeds": [r["seed"] for r in seeds], "samples": median([r["samples"] for r in seeds]),
                "rmse": rmse, "median": med, "ratio": {ref: med[ref] / oracle[ref] for ref in refs},
                "diverged": sum(any(r["test"][ref]["diverged"] for ref in refs) for r in seeds),
                "geomean_ratio": median(per_seed), "geomean_ratio_range": [min(per_seed), max(per_seed)],
                "wall_s": median([r["wall_s"] for r in seeds]) if all("wall_s" in r for r in seeds) else None,
            }
        out[key] = rows
    return {"oracle": oracle, "methods": out}


def steps_to_oracle(rows: dict, refs: list[str], tolerance: float = TOLERANCE) -> dict:
    """The smallest budget (and its median plant steps) whose median RMSE is within ``tolerance`` x the oracle's on
    every reference, and on each reference alone; None = not within the budgets run."""
    def first(ok) -> dict | None:
        hit = next((b for b in sorted(rows) if ok(rows[b])), None)
        return None if hit is None else {"budget": hit, "samples": rows[hit]["samples"]}
    return {"all": first(lambda row: all(row["ratio"][ref] <= tolerance for ref in refs)),
            **{ref: first(lambda row, ref=ref: row["ratio"][ref] <= tolerance) for ref in refs}}


def _fmt(value: float) -> str:
    return f"{value:.3g}" if math.isfinite(value) else "inf"


def _spread(values: list[float]) -> str:
    finite = [v for v in values if math.isfinite(v)]
    if len(values) == 1:
        return ""
    lo, hi = (min(values), max(values)) if len(finite) == len(values) else (min(values), math.inf)
    return f" [{_fmt(lo)}, {_fmt(hi)}]"


def _steps(hit: dict | None, smallest: int) -> str:
    """A hit at the smallest budget run is an upper bound: fewer steps were not tried."""
    if hit is None:
        return "not within budget"
    bound = "<= " if hit["budget"] == smallest else ""
    return f"{bound}{hit['samples']:.0f} (T = {hit['budget']})"


def tuned_rows(names, key: str) -> list[str]:
    """The tuned rows of method ``key`` among ``names``: its own study's (``KEY-tuned``) and those borrowed from another
    env's study (``KEY-ENV-tuned``, ``BORROWED``)."""
    return [name for name in names if re.fullmatch(rf"{re.escape(key)}(-[a-z0-9]+)?-tuned", name)]


def same_gains_ratios(runs: dict, refs: list[str], table_oracle: dict) -> dict:
    """For each tuned row whose runs carry the ``oracle`` and ``modelfree`` ablations (the same law with the run's
    final gains on the true model and on none): the row over that oracle, that oracle over the table's, and the
    model-free law over that oracle (geometric means over the references of the median ratios)."""
    out = {}
    for name in (name for key in TUNED for name in tuned_rows(runs, key)):
        for budget, seeds in runs[name].items():
            if not all({"oracle", "modelfree"} <= set(r.get("ablations", {})) for r in seeds):
                continue
            med = lambda rows: {ref: median([r["test"][ref]["rmse"] for r in rows]) for ref in refs}  # noqa: E731
            own, oracle = med(seeds), med([{"test": r["ablations"]["oracle"]} for r in seeds])
            free = med([{"test": r["ablations"]["modelfree"]} for r in seeds])
            out.setdefault(name, {})[budget] = {
                "tuned_over_oracle": geomean([own[ref] / oracle[ref] for ref in refs]),
                "oracle_over_table": geomean([oracle[ref] / table_oracle[ref] for ref in refs]),
                "modelfree_over_oracle": geomean([free[ref] / oracle[ref] for ref in refs])}
    return out


def paper_rl(env: str) -> dict[tuple[str, str, int], list[float]]:
    """Today's RL: the paper-protocol SAC / TD3 runs of ``table-ENV.json`` (benchmarks/tables.py), each trained, selected
    and scored on one reference; ``{(algo, reference, budget): [RMSE by seed]}``, empty where the table has none."""
    path = _report.RESULTS_DIR / f"table-{env}.json"
    out = {}
    for key, rows in (json.loads(path.read_text())["runs"] if path.exists() else {}).items():
        match = re.fullmatch(r"(sac|td3)-(\w+)-(\d+)-sall", key)
        if match:
            out[(match.group(1), match.group(2), int(match.group(3)))] = [r["rmse"] for r in rows]
    return out


def against_paper_rl(env: str, summary: dict, labels: dict[str, str], refs: list[str], paper: dict) -> list[str]:
    """Each levelled SAC / TD3 row against the paper-protocol run of the same algorithm at the same budget, on the
    reference that run trained on (which the levelled row never saw: it trains on its family and selects on
    validation)."""
    lines = []
    for key in ("sac", "sac-tuned", "td3", "td3-tuned"):
        rows = summary["methods"].get(key, {})
        for (algo, ref, budget), rmse in sorted(paper.items()):
            if algo != key.split("-")[0] or ref not in refs or budget not in rows:
                continue
            levelled, today = rows[budget]["median"][ref], median(rmse)
            lines.append(f"- At T = {budget} on the {ref}: {labels[key].strip('*')} {_fmt(levelled)} rad (median of "
                         f"{len(rows[budget]['seeds'])} seeds; it never trained on the {ref}) against today's "
                         f"paper-protocol {algo.upper()} {_fmt(today)} (median of {len(rmse)}; trained, selected and "
                         f"scored on the {ref}, table-{env}): {_fmt(levelled / today)}x.")
    return lines


def commentary(summary: dict, labels: dict[str, str], refs: list[str], reach: dict,
               same_gains: dict | None = None) -> list[str]:
    """Sentences computed from the figures: who is best where, SysID against L-Learning, the two world models."""
    same_gains = same_gains or {}
    methods = {k: v for k, v in summary["methods"].items() if k != "oracle"}
    labels = {k: v.strip("*") for k, v in labels.items()}
    lines = []
    for ref in refs:
        cells = [(row["median"][ref], key, budget) for key, rows in methods.items() for budget, row in rows.items()]
        value, key, budget = min(cells)
        close = sorted({k for v, k, _ in cells if v <= 1.05 * value} - {key})
        lines.append(f"- {ref}: the lowest median RMSE of any method at any budget is {labels[key]}'s at T = {budget} "
                     f"({_fmt(value)}, {_fmt(value / summary['oracle'][ref])}x the oracle's); within 5% of it: "
                     + (", ".join(labels[k] for k in close) or "no other method") + ".")
    reached = sorted((hit["samples"], key) for key, hit in ((k, reach[k]["all"]) for k in methods) if hit is not None)
    if reached:
        lines.append("- Within 1.1x the oracle on every test reference: "
                     + ", ".join(f"{labels[k]} from {s:.0f} plant steps"
                                 + (" (its smallest budget run)" if reach[k]["all"]["budget"] == min(methods[k]) else "")
                                 for s, k in reached)
                     + "; the others not within the budgets run: "
                     + (", ".join(labels[k] for k in methods if reach[k]["all"] is None) or "none") + ".")
    else:
        lines.append("- No method comes within 1.1x the oracle on every test reference within the budgets run.")
    if "sysid" in methods and "llearn" in methods:
        s_rows, l_rows = methods["sysid"], methods["llearn"]
        s_best = {ref: min(row["median"][ref] for row in s_rows.values()) for ref in refs}
        l_best = {ref: min(row["median"][ref] for row in l_rows.values()) for ref in refs}
        s_min, l_max = min(s_rows), max(l_rows)
        wins = [ref for ref in refs if s_rows[s_min]["median"][ref] < l_rows[l_max]["median"][ref]]
        lines.append(f"- SysID at its smallest budget ({s_rows[s_min]['samples']:.0f} plant steps) is lower than L-Learning "
                     f"at its largest ({l_rows[l_max]['samples']:.0f}) on {wins or 'no reference'}; each method's best budget: "
                     f"SysID is lower on {[ref for ref in refs if s_best[ref] < l_best[ref]] or 'no reference'}, "
                     f"L-Learning on {[ref for ref in refs if l_best[ref] < s_best[ref]] or 'no reference'}.")
        s_hit, l_hit = reach["sysid"]["all"], reach["llearn"]["all"]
        if s_hit is not None and l_hit is not None:
            lines.append(f"- To reach 1.1x the oracle everywhere SysID needs {s_hit['samples']:.0f} plant steps and "
                         f"L-Learning {l_hit['samples']:.0f}: {l_hit['samples'] / s_hit['samples']:.3g}x as many, the "
                         "price of not knowing the rigid-body structure.")
    if "mppi-delan" in methods and "mppi-mlp" in methods:
        d_rows, m_rows = methods["mppi-delan"], methods["mppi-mlp"]
        common = sorted(set(d_rows) & set(m_rows))
        for budget in common:
            mlp_better = [ref for ref in refs if m_rows[budget]["median"][ref] < d_rows[budget]["median"][ref]]
            delan_better = [ref for ref in refs if d_rows[budget]["median"][ref] < m_rows[budget]["median"][ref]]
            seeds = min(len(d_rows[budget]["seeds"]), len(m_rows[budget]["seeds"]))
            lines.append(f"- MPPI at T = {budget} ({seeds} seed{'s' if seeds > 1 else ''}, medians): the MLP world "
                         "model is lower than the DeLaN on "
                         f"{mlp_better or 'no reference'}, the DeLaN on {delan_better or 'no reference'} (geometric "
                         f"mean of the ratios to the oracle: DeLaN {_fmt(d_rows[budget]['geomean_ratio'])}, MLP "
                         f"{_fmt(m_rows[budget]['geomean_ratio'])}).")
        if "llearn" in methods and common:
            budget = common[-1]
            if budget in methods["llearn"]:
                lines.append(f"- At T = {budget}, L-Learning's geometric-mean ratio is "
                             f"{_fmt(methods['llearn'][budget]['geomean_ratio'])} against MPPI-DeLaN's "
                             f"{_fmt(d_rows[budget]['geomean_ratio'])}: the same model family used by eq. (19) instead "
                             "of a planner.")
    for variant in ("llearn-fit4x", "llearn-fit4x-mix"):
        if "llearn" not in methods or variant not in methods:
            continue
        for budget in sorted(set(methods["llearn"]) & set(methods[variant])):
            base, more = methods["llearn"][budget], methods[variant][budget]
            lower = [ref for ref in refs if more["median"][ref] < base["median"][ref]]
            lines.append(f"- At T = {budget}, {labels[variant]} (the same plant steps): geometric-mean ratio "
                         f"{_fmt(more['geomean_ratio'])} against {_fmt(base['geomean_ratio'])} with the default "
                         f"recipe; lower median RMSE on {lower or 'no reference'}"
                         + (f"; median wall time per run {more['wall_s']:.0f} s against {base['wall_s']:.0f} s (runs at "
                            "different times and machine loads: an indication only)" if more["wall_s"] and base["wall_s"] else "")
                         + ".")
    # each tuned row (its own env's study or a borrowed one) against its method's shipped settings, same budget
    for key, name in [(method, row) for method in TUNED for row in tuned_rows(methods, method)]:
        for budget in sorted(set(methods.get(key, {})) & set(methods[name])):
            base, tuned = methods[key][budget], methods[name][budget]
            lower = [ref for ref in refs if tuned["median"][ref] < base["median"][ref]]
            lines.append(f"- At T = {budget}, {labels[name]}: geometric-mean ratio to the oracle "
                         f"{_fmt(tuned['geomean_ratio'])} against {_fmt(base['geomean_ratio'])} with the shipped "
                         f"settings; lower median RMSE on {lower or 'no reference'}.")
            own = same_gains.get(name, {}).get(budget)
            if own:
                lines.append(f"  Against its own same-gains ablations (the true model, and no model, with the tuned run's "
                             f"final gains; geometric mean over the references of the median ratio): "
                             f"{_fmt(own['tuned_over_oracle'])}x its oracle, whose ratio to this table's oracle is "
                             f"{_fmt(own['oracle_over_table'])}; "
                             + ("the model-free law with those gains diverged." if own["modelfree_over_oracle"] == math.inf
                                else f"model-free {_fmt(own['modelfree_over_oracle'])}x that oracle."))
    if "modelfree" in methods:
        mf = next(iter(methods["modelfree"].values()))
        lines.append(f"- The model-free law's geometric-mean ratio to the oracle is {_fmt(mf['geomean_ratio'])} "
                     f"({mf['samples']:.0f} plant steps of identification for its gains).")
    return lines


def plot(summary: dict, labels: dict[str, str], path: Path, title: str) -> None:
    """Test RMSE (geometric mean over the test references of the ratio to the oracle) against plant steps, log-log:
    median and min-max over seeds, one line per method; the oracle is the line at 1."""
    from llearn_torchrl.plotting import _pyplot

    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for key, rows in summary["methods"].items():
        if key == "oracle":
            continue
        budgets = sorted(rows)
        x = [max(rows[b]["samples"], 1) for b in budgets]
        y = [rows[b]["geomean_ratio"] for b in budgets]
        lo = [rows[b]["geomean_ratio_range"][0] for b in budgets]
        hi = [rows[b]["geomean_ratio_range"][1] for b in budgets]
        finite = [i for i in range(len(x)) if math.isfinite(y[i])]
        if not finite:  # every budget's median diverged: named in the legend, no point to draw
            ax.plot([], [], linestyle="none", marker="x", label=labels[key].strip("*") + ": diverged, not drawn")
            continue
        one_seed = all(len(rows[b]["seeds"]) == 1 for b in budgets)
        label = labels[key].strip("*") + (" (one seed)" if one_seed else "")
        xs, ys = [x[i] for i in finite], [y[i] for i in finite]
        spread = [[ys[j] - lo[i] for j, i in enumerate(finite)], [min(hi[i], 1e6) - ys[j] for j, i in enumerate(finite)]]
        ax.errorbar(xs, ys, yerr=spread, marker="o", capsize=3, label=label)  # bars: min-max over seeds
    ax.axhline(1.0, color="k", linewidth=1, label="oracle (true model)")
    ax.axhline(TOLERANCE, color="k", linewidth=1, linestyle=":", label=f"{TOLERANCE}x oracle")
    ax.set_xscale("log")
    ax.set_yscale("log")
    plain = plt.FuncFormatter(lambda v, _: f"{v:g}")  # 1.5, not 1.5 x 10^0, on a narrow log range
    ax.yaxis.set_major_formatter(plain)
    ax.yaxis.set_minor_formatter(plain)
    ax.set_xlabel("plant steps (every step counted)")
    ax.set_ylabel("test RMSE / oracle's (geometric mean over references)")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="best", framealpha=0.8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _llearn_settings(plan: dict) -> str:
    """The sentence saying how this plan runs L-Learning (its ablation rows, a budget's own overrides)."""
    method = next((m for m in plan["methods"] if m.key == "llearn"), None)
    if method is None:
        return ""
    text = ("L-Learning runs without its ablation rows (they come from the protocol runs)"
            if "algo.ablations=[]" in method.overrides else "L-Learning runs with its ablation rows")
    for budget, extra in method.per_budget.items():
        text += f"; at T = {budget} with `{' '.join(extra)}`"
        if "collector.iterations=2" in extra:
            text += " (five validation rollouts would take most of that budget)"
    return text + "."


def render(env: str, quick: bool) -> str:
    """The section ``peers-ENV`` of docs/results.md (and its JSON, and the figure) from the cache."""
    plan = PLANS[env]
    runs = load_cache(env, quick)
    notes = []
    if not quick and plan["protocol_budget"] is not None:
        reused, source = protocol_runs(plan.get("protocol_env", env), plan["protocol_budget"])
        if reused:
            runs.setdefault("llearn", {})[plan["protocol_budget"]] = reused
            notes.append(f"L-Learning at T = {plan['protocol_budget']}: the {len(reused)} runs of {source} "
                         "(the protocol table), not run again here.")
        else:
            notes.append(f"L-Learning at T = {plan['protocol_budget']}: not included ({source}).")
    if "oracle" not in runs:
        raise SystemExit(f"peers: no oracle run cached in {cache_dir(env, quick)}: run the sweep first.")
    methods = plan_methods(env)
    labels = {m.key: m.label for m in methods}
    order = [m.key for m in methods if m.key in runs]
    for key in sorted(k for k in runs if k not in labels):  # --extra-run rows
        first = next(iter(runs[key].values()))[0]
        labels[key] = first.get("label", key)
        order.append(key)
        sources = sorted({r.get("source", "?") for seeds in runs[key].values() for r in seeds})
        notes.append(f"{labels[key]} (`algo={first.get('algo')}`): finished runs added with --extra-run from "
                     + ", ".join(f"`{source}`" for source in sources) + " (not run by this script).")
    runs = {k: runs[k] for k in order}
    # which data each row was trained on and which suite chose it: a default may have changed since a cached row ran
    trained = _rows_by(runs, labels, lambda r: f"`{r.get('train_trajectory', '?')}`", ", ")
    notes.append("Training references (each run's `train_trajectory`): "
                 + "; ".join(f"{names} for {', '.join(keys)}" for names, keys in trained.items()) + ".")
    selected = _rows_by(runs, labels, lambda r: f"`{r.get('validation_trajectory', '?')}`" if r.get("validation_steps")
                        else "none", " and ")
    notes.append("Validation references (each run's `validation_trajectory`; none: the method runs no validation): "
                 + "; ".join(f"{s} for {', '.join(keys)}" for s, keys in selected.items()) + ".")
    notes.append(validation_note(runs, labels))
    refs = list(runs["oracle"][min(runs["oracle"])][0]["test_trajectories"])
    summary = summarise(runs, refs)
    reach = {key: steps_to_oracle(rows, refs) for key, rows in summary["methods"].items() if key != "oracle"}
    ablation_budget, ablated = ablation_runs(runs.get("llearn", {}))
    # the ablation rows: rows of the table (same oracle), not methods of the figure, the steps table or the commentary
    ablations = summarise({"oracle": runs["oracle"], **{k: {ablation_budget: v} for k, v in ablated.items()}},
                          refs)["methods"]
    ablations.pop("oracle")
    if ablated:
        notes.append(f"The rows {', '.join(repr(ABLATIONS[k]) for k in ablated)} are ablations of the "
                     f"{len(ablated['untrained'])} L-Learning runs at T = {ablation_budget} (their `ablations`): the "
                     "same eq. (19) law with each run's final L-Learning gains, on the DeLaN as initialised, and on "
                     "a black-box MLP inverse-dynamics model fit on the same data and updates; no plant steps of "
                     "their own (the plant steps shown are L-Learning's).")
    else:
        notes.append("No L-Learning run here carries its ablations: the untrained-DeLaN and black-box-MLP rows are "
                     "missing.")
    marks = discriminates(summary, refs)
    section = f"peers-{env}"
    # --quick renders beside its cache, never into docs/: a smoke check is not a result
    figure = (cache_dir(env, quick) if quick else _report.RESULTS_MD.parent) / f"{section}.png"
    plot(summary, labels, figure, f"{env}: test RMSE against plant steps (issue 9)")
    planned = {m.key: (m.budgets, m.one_seed) for m in methods}
    missing = []
    for key, (budgets, one_seed) in planned.items():
        for budget in budgets:
            have = len(runs.get(key, {}).get(budget, []))
            want = 1 if (one_seed or quick) else 3
            if have < want and not quick:
                missing.append(f"{key} T={budget} ({have} of {want} seeds)")
    lines = [f"## Peers on {env}: RMSE against plant steps (issue 9)", ""]
    if quick:
        lines += ["**QUICK MODE** (one seed, tiny budgets): a smoke check of the script, not a result.", ""]
    lines += [
        f"Command: `{command()}` — rendered {stamp()} — {machine()}. Every run is one `python -m llearn_torchrl.train` "
        f"under protocol=split (runs cached in `benchmarks/results/{cache_dir(env, quick).relative_to(_report.RESULTS_DIR)}/`, "
        "one eval.json each). T is the requested budget (`collector.total_frames`); *plant steps* are what the run "
        "reports in `samples` (every step: excitation, collection, validation rollouts), the median over seeds. The "
        "oracle is `algo=oracle`: the same eq. (19) law with its own gain rule on the true model (the only row that "
        "sees it). SysID runs with `algo.build.identification_fraction=1.0` (the whole budget is excitation); "
        f"{_llearn_settings(plan)} Rows with one seed ran seed 0 only.",
        "", *[f"- {note}" for note in notes], "",
        f"![learning curves on {env}]({figure.name}): the geometric mean over the test references of the RMSE ratio "
        "to the oracle, median and min-max over seeds.", "",
        "### Test RMSE per reference", "",
        "Median over seeds [min, max]; ratio = the median over the oracle's median. A seed that diverged counts as inf.",
        "",
    ]
    header = "| method | T | plant steps | seeds | " + " | ".join(refs) + " | geo. mean ratio |"
    lines += ["RMSE (ratio to the oracle):", "", header, "|" + "---|" * (len(refs) + 5)]
    table = []  # the ablation rows follow L-Learning's (or end the table where it has none)
    for key, rows in summary["methods"].items():
        table += [(key, rows), *(ablations.items() if key == "llearn" else ())]
    table += [] if "llearn" in summary["methods"] else list(ablations.items())
    for key, rows in table:
        for budget, row in rows.items():
            cells = [f"{_fmt(row['median'][ref])}{_spread(row['rmse'][ref])} ({_fmt(row['ratio'][ref])}x)"
                     for ref in refs]
            seeds = f"{len(row['seeds'])}" + (f", {row['diverged']} diverged" if row["diverged"] else "")
            shown = "-" if key == "oracle" else budget  # the oracle learns nothing: its budget is unused
            lines.append(f"| {labels.get(key, ABLATIONS.get(key))} | {shown} | {row['samples']:.0f} | {seeds} | "
                         + " | ".join(cells) + f" | {_fmt(row['geomean_ratio'])} |")
    if marks is None:
        lines += ["", "No model-free row: the discriminating references are not marked."]
    else:
        mark = f"discriminates (oracle >= {DISCRIMINATES:g}x better than model-free)"
        ratios = {ref: "model-free diverged" if marks[ref]["ratio"] == math.inf else f"{_fmt(marks[ref]['ratio'])}x"
                  for ref in refs}
        lines.append(f"| {mark} | | | | " + " | ".join(
            f"{'yes' if marks[ref]['discriminates'] else 'no'} ({ratios[ref]})" for ref in refs) + " | |")
        yes = [ref for ref in refs if marks[ref]["discriminates"]]
        lines += ["", f"Discriminating test references (the model-free row's median RMSE >= {DISCRIMINATES:g}x the "
                  f"oracle's, both rows of this table: `algo=modelfree`, `algo=oracle`): {', '.join(yes) or 'none'}; "
                  f"not discriminating: {', '.join(ref for ref in refs if ref not in yes) or 'none'}. On a reference "
                  "that does not discriminate a model barely matters: a low ratio there says little."]
    lines += ["", f"### Plant steps to reach {TOLERANCE}x the oracle", "",
              f"The smallest budget run whose median RMSE is <= {TOLERANCE}x the oracle's median: on every test "
              "reference at once, and on each alone (plant steps, with the budget T that gave them; <= where it is "
              "the smallest budget run, so fewer steps may do).", "",
              "| method | budgets run | every reference | " + " | ".join(refs) + " |", "|" + "---|" * (len(refs) + 3)]
    for key, hit in reach.items():
        budgets, smallest = ", ".join(str(b) for b in summary["methods"][key]), min(summary["methods"][key])
        lines.append(f"| {labels[key]} | {budgets} | {_steps(hit['all'], smallest)} | "
                     + " | ".join(_steps(hit[ref], smallest) for ref in refs) + " |")
    own_gains = same_gains_ratios(runs, refs, summary["oracle"])
    lines += ["", "Generated from the figures above:", "", *commentary(summary, labels, refs, reach, own_gains),
              *against_paper_rl(env, summary, labels, refs, paper_rl(env))]
    if ablated and ablation_budget in summary["methods"].get("llearn", {}):
        lines.append(f"- The ablations at T = {ablation_budget} (L-Learning's gains, geometric-mean ratio to the "
                     f"oracle): L-Learning {_fmt(summary['methods']['llearn'][ablation_budget]['geomean_ratio'])}, "
                     + ", ".join(f"{ABLATIONS[k]} {_fmt(ablations[k][ablation_budget]['geomean_ratio'])}"
                                 for k in ablated) + ".")
    if missing:
        lines += ["", "Not run yet (the sweep is resumable: rerun the command): " + "; ".join(missing) + "."]
    data = {"machine": machine(), "date": stamp(), "command": command(), "references": refs, "notes": notes,
            "missing": missing, "summary": summary, "steps_to_oracle": reach, "figure": str(figure.name),
            "ablations": {"budget": ablation_budget, "rows": ablations}, "discriminates": marks}
    markdown = "\n".join(lines)
    if quick:
        (cache_dir(env, quick) / f"{section}.md").write_text(markdown + "\n")
        (cache_dir(env, quick) / f"{section}.json").write_text(json.dumps(data, indent=2))
    else:
        write_section(section, markdown, data)
    return markdown


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", choices=sorted(PLANS), default="arm2dof")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--methods", nargs="+", default=None, help="method keys to run (default: all of the plan)")
    parser.add_argument("--quick", action="store_true", help="1 seed, tiny budgets, fast methods (its own cache)")
    parser.add_argument("--rerun", action="store_true", help="run again the runs already cached")
    parser.add_argument("--render-only", action="store_true", help="render the tables from the cache, run nothing")
    parser.add_argument("--extra-run", action="append", default=[], metavar="LABEL=PATH",
                        help="a finished run's eval.json (or its run directory) to add as a row, cached under LABEL")
    args = parser.parse_args()
    torch.set_num_threads(1)  # what every run sets (threads: 1), so the header states it even when nothing runs
    methods = [m for m in plan_methods(args.env) if (args.methods is None or m.key in args.methods)
               and (m.quick or not args.quick)]
    if args.quick:
        args.seeds = args.seeds[:1]
    add_extra_runs(args.env, args.extra_run, args.quick)
    if not args.render_only:
        run_sweep(args.env, args.seeds, methods, rerun=args.rerun, quick=args.quick)
    print(render(args.env, args.quick))


if __name__ == "__main__":
    main()
