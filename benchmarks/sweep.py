"""Issue 9's one tuning budget: an Optuna sweep per learned method, scored on validation only, its best settings saved.

    python benchmarks/sweep.py --env arm2dof --method llearn --storage-dir /path/to/studies
    python benchmarks/sweep.py --env arm2dof --method sac --storage-dir /path/to/studies
    python benchmarks/sweep.py --env arm2dof --method residual_sac --storage-dir /path/to/studies
    python benchmarks/sweep.py --env arm2dof --method td3 --storage-dir /path/to/studies
    python benchmarks/sweep.py --env arm2dof --render-only

Each method gets the same study (configs/sweep/base.yaml: ``--trials`` trials of 10,000 plant steps, TPE after 8
random ones, the objective eval.json's ``validation.rmse``) over its own settings (configs/sweep/rl.yaml for the RL
rows, configs/sweep/llearn.yaml for L-Learning). Every trial runs seed ``--seed`` (3: not one of the scored seeds
0-2), so the trials differ by their settings only. The study lives in a sqlite file (``STORAGE/<env>_<method>.db``):
an interrupted sweep continues where it stopped, running only the missing trials. What the study found is written to
``benchmarks/results/sweeps/<env>_<method>.json`` (every trial's settings and validation RMSE, the best ones);
``benchmarks/peers.py`` reads the best settings from there for its "tuned" rows, which are scored on the test
references at seeds 0-2. No test reference is read here.
"""
from __future__ import annotations

import argparse
import json
import math
import statistics
import subprocess
import sys
from pathlib import Path

import _report
import torch

SWEEPS_DIR = _report.RESULTS_DIR / "sweeps"
#: method -> (its algo overrides, its search space in configs/sweep/)
METHODS = {
    "llearn": (("algo=llearn",), "llearn"),
    "sac": (("algo=sac", "algo.level=true"), "rl"),
    "residual_sac": (("algo=residual_sac",), "rl"),
    "td3": (("algo=td3", "algo.level=true"), "rl"),
}
LABELS = {"llearn": "L-Learning", "sac": "levelled SAC", "residual_sac": "residual SAC", "td3": "levelled TD3"}


def study_name(env: str, method: str) -> str:
    return f"{env}_{method}"


def sweep_path(env: str, method: str) -> Path:
    return SWEEPS_DIR / f"{study_name(env, method)}.json"


def _load(storage: str, name: str):
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    try:
        return optuna.load_study(study_name=name, storage=storage)
    except KeyError:  # no such study yet
        return None


def _complete(study) -> list:
    return [t for t in study.trials if t.state.name == "COMPLETE"] if study is not None else []


def _storage(storage_dir: Path, env: str, method: str) -> str:
    return f"sqlite:///{(storage_dir / (study_name(env, method) + '.db')).resolve()}"


def run_study(env: str, method: str, trials: int, seed: int, storage_dir: Path) -> None:
    """Run the study's missing trials (none when ``trials`` have completed), one Hydra multirun."""
    storage_dir.mkdir(parents=True, exist_ok=True)
    storage = _storage(storage_dir, env, method)
    done = len(_complete(_load(storage, study_name(env, method))))
    if done >= trials:
        print(f"[sweep] {study_name(env, method)}: {done} trials done, nothing to run", flush=True)
        return
    overrides, space = METHODS[method]
    command = [sys.executable, "-m", "llearn_torchrl.train", "--multirun", f"+env={env}", *overrides,
               f"+sweep={space}", f"seed={seed}", "logger=none", f"hydra.sweeper.storage={storage}",
               f"hydra.sweeper.study_name={study_name(env, method)}", f"hydra.sweeper.n_trials={trials - done}",
               f"hydra.sweep.dir={storage_dir / study_name(env, method)}/" + "${now:%Y-%m-%d_%H-%M-%S}"]
    print(f"[sweep] {study_name(env, method)}: {done} trials done, running {trials - done}: {' '.join(command)}",
          flush=True)
    subprocess.run(command, check=True, cwd=_report.ROOT)


def export(env: str, method: str, storage_dir: Path, seed: int) -> dict:
    """The study's trials and best settings, written to ``sweeps/<env>_<method>.json``."""
    storage = _storage(storage_dir, env, method)
    study = _load(storage, study_name(env, method))
    trials = _complete(study)
    if not trials:
        raise SystemExit(f"[sweep] no finished trial of {study_name(env, method)!r} in {storage}: run the sweep first.")
    rows = [{"number": t.number, "params": t.params, "validation_rmse": float(t.value),
             "wall_s": (t.datetime_complete - t.datetime_start).total_seconds()} for t in trials]
    finite = [r for r in rows if math.isfinite(r["validation_rmse"])]
    best = min(finite, key=lambda r: r["validation_rmse"]) if finite else None
    data = {"env": env, "method": method, "algo_overrides": list(METHODS[method][0]), "space": METHODS[method][1],
            "seed": seed, "trials": rows, "best": best, "date": _report.stamp(), "machine": _report.machine(),
            "command": _report.command()}
    SWEEPS_DIR.mkdir(parents=True, exist_ok=True)
    sweep_path(env, method).write_text(json.dumps(data, indent=1))
    return data


def best_overrides(env: str, method: str) -> tuple[str, ...] | None:
    """The best trial's settings as command-line overrides, or None when that study has not been exported."""
    path = sweep_path(env, method)
    if not path.exists():
        return None
    best = json.loads(path.read_text())["best"]
    return None if best is None else tuple(f"{key}={value}" for key, value in sorted(best["params"].items()))


def defaults(env: str, method: str, keys) -> dict:
    """The shipped config's value of each swept key, for this env and method (what an untuned run uses), and the
    trials' plant-step budget (``collector.total_frames`` of the sweep config)."""
    from omegaconf import OmegaConf

    cfg = _report.compose_config([f"+env={env}", *METHODS[method][0]])
    swept = _report.compose_config([f"+env={env}", *METHODS[method][0], f"+sweep={METHODS[method][1]}"])
    return {key: OmegaConf.select(cfg, key) for key in keys}, int(swept.collector.total_frames)


def _fmt(value) -> str:
    return f"{value:.3g}" if isinstance(value, float) else str(value)


def _settings(values: dict) -> str:
    return ", ".join(f"`{key}={_fmt(value)}`" for key, value in sorted(values.items()))


def render(env: str) -> str:
    studies = [json.loads(sweep_path(env, m).read_text()) for m in METHODS if sweep_path(env, m).exists()]
    lines = [
        f"## One tuning budget: the Optuna sweeps on {env} (issue 9)", "",
        f"Command: `python benchmarks/sweep.py --env {env} --method METHOD --storage-dir DIR` per method, then "
        f"`{_report.command()}` — rendered {_report.stamp()} — {_report.machine()}. Each method's study is the same: "
        "configs/sweep/base.yaml (TPE, 8 random trials first, sampler seed 0), every trial one full run of 10,000 "
        "plant steps under protocol=split at seed 3 (not a scored seed), its objective the run's validation RMSE "
        "(eval.json's `validation.rmse`: the kept model's or actor's mean RMSE over the validation references). No "
        "trial reads a test reference; the best settings are scored on the test references at seeds 0-2 by "
        "`benchmarks/peers.py` (its \"tuned\" rows).", "",
        "| method | search space | trials (plant steps) | best validation RMSE | median trial | the shipped settings "
        "| best settings | wall per trial (median) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for data in studies:
        values = [r["validation_rmse"] for r in data["trials"]]
        walls = [r["wall_s"] for r in data["trials"]]
        best = data["best"]
        shipped, frames = defaults(data["env"], data["method"], sorted(data["trials"][0]["params"]))
        lines.append(
            f"| {LABELS[data['method']]} | configs/sweep/{data['space']}.yaml | {len(values)} "
            f"({len(values) * frames:,}) | "
            f"{_fmt(best['validation_rmse']) if best else 'inf'} (trial {best['number'] if best else '-'}) | "
            f"{_fmt(statistics.median(values))} | {_settings(shipped)} | "
            f"{_settings(best['params']) if best else '-'} | "
            f"{statistics.median(walls):.0f} s |")
    if not studies:
        lines.append("| (no study exported yet) | | | | | | | |")
    missing = [LABELS[m] for m in METHODS if not sweep_path(env, m).exists()]
    if missing:
        lines += ["", f"Not swept yet on {env}: {', '.join(missing)} (no exported study; its peers row has no tuned "
                  "twin)."]
    lines += ["", "Generated from the figures above:", ""]
    for data in studies:
        values = [r["validation_rmse"] for r in data["trials"]]
        lines.append(f"- {LABELS[data['method']]}: {len(values)} trials, "
                     f"{sum(not math.isfinite(v) for v in values)} with a diverged validation rollout; validation "
                     f"RMSE from {_fmt(min(values))} to {_fmt(max(values))} rad.")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="arm2dof")
    parser.add_argument("--method", choices=sorted(METHODS))
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--storage-dir", type=Path, default=_report.ROOT / "multirun" / "studies")
    parser.add_argument("--render-only", action="store_true", help="render the exported studies, run nothing")
    args = parser.parse_args()
    torch.set_num_threads(1)  # what every trial sets (configs/sweep/base.yaml), so the header states it
    if not args.render_only:
        if args.method is None:
            parser.error("--method is needed unless --render-only")
        run_study(args.env, args.method, args.trials, args.seed, args.storage_dir)
        export(args.env, args.method, args.storage_dir, args.seed)
    text = render(args.env)
    _report.write_section(f"sweeps-{args.env}", text, {
        m: json.loads(sweep_path(args.env, m).read_text()) for m in METHODS if sweep_path(args.env, m).exists()})
    print(text)


if __name__ == "__main__":
    main()
