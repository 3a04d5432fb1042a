"""Shared bits of the benchmark scripts: running a configured training in-process, machine facts, results.md."""
from __future__ import annotations

import datetime
import json
import math
import os
import platform
import re
import shlex
import statistics
import sys
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run from a checkout without installing
RESULTS_MD = ROOT / "docs" / "results.md"
RESULTS_DIR = ROOT / "benchmarks" / "results"


#: the methods that fit a model on the plant steps they collect; the others choose among fixed candidates (or, the RL
#: rows, never put a validation step in their replay buffer)
_FITTING = ("llearn", "mppi")


def validation_fitted(run: dict) -> bool:
    """Whether a run fitted on its validation rollouts: its ``validation_fitted``; runs made before that key existed
    (``algo.store_validation``) always did when their method fits a model."""
    return bool(run.get("validation_fitted", run.get("algo") in _FITTING))


def compose_config(overrides: list[str]):
    """The package's training config composed with ``overrides``, as ``python -m llearn_torchrl.train`` composes it."""
    import llearn_torchrl

    config_dir = str(Path(llearn_torchrl.__file__).parent / "configs")
    with initialize_config_dir(config_dir=config_dir, version_base="1.3"):
        return compose("config", overrides=list(overrides))


def run_training(overrides: list[str], out_dir: Path) -> dict:
    """``python -m llearn_torchrl.train <overrides>`` in this process, writing into ``out_dir``."""
    from llearn_torchrl.train import run

    out_dir.mkdir(parents=True, exist_ok=True)
    return run(compose_config(overrides), out_dir)


def geomean(values) -> float:
    """The geometric mean of positive finite ``values``; ``inf`` when any is not (a diverged run) or there are none."""
    values = list(values)
    if not values or not all(0 < v < math.inf for v in values):
        return math.inf
    return math.exp(sum(math.log(v) for v in values) / len(values))


def machine() -> str:
    cpu = platform.processor() or ""
    try:
        text = Path("/proc/cpuinfo").read_text()
        cpu = re.search(r"model name\s*:\s*(.*)", text).group(1)
    except (OSError, AttributeError):
        pass
    threads = torch.get_num_threads()
    return f"{cpu}, {os.cpu_count()} cores, torch {torch.__version__}, {threads} threads, Python {platform.python_version()}"


def stamp() -> str:
    return datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")


def command() -> str:
    """The command line as run, quoted so that it can be pasted back (``--sets "whole buffer"``)."""
    return "python " + shlex.join([os.path.relpath(sys.argv[0], ROOT), *sys.argv[1:]])


def run_label(run: str | Path) -> str:
    """A finished run's directory as a table names it: its last two parts (``planar5/seed0``), so that runs of two
    plants' protocol folders stay apart."""
    return "/".join(Path(run).parts[-2:])


def mean_std(values: list[float]) -> str:
    """``mean ± std`` of the finite values; diverged runs (inf) are counted, not averaged."""
    finite = [v for v in values if math.isfinite(v)]
    diverged = f" ({len(values) - len(finite)} of {len(values)} diverged)" if len(finite) < len(values) else ""
    if not finite:
        return "inf" + diverged
    if len(finite) == 1:
        return f"{finite[0]:.4g}{diverged}"
    return f"{statistics.mean(finite):.4g} ± {statistics.stdev(finite):.2g}{diverged}"


def write_section(name: str, markdown: str, data: dict) -> None:
    """Replace the ``name`` section of docs/results.md (between its markers) and save the raw figures as JSON."""
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    (RESULTS_DIR / f"{name}.json").write_text(json.dumps(data, indent=2))
    begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
    text = RESULTS_MD.read_text() if RESULTS_MD.exists() else "# Results\n"
    block = f"{begin}\n{markdown.strip()}\n{end}"
    if begin in text:
        text = re.sub(re.escape(begin) + ".*?" + re.escape(end), lambda _: block, text, flags=re.S)
    else:
        text = text.rstrip() + "\n\n" + block + "\n"
    RESULTS_MD.write_text(text)
