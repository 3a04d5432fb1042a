import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]


def test_quick_table_renders_into_a_runs_folder_not_yet_made(tmp_path):
    runs = tmp_path / "not" / "made"
    proc = subprocess.run([sys.executable, "benchmarks/tables.py", "--env", "crazyflie", "--quick", "--render-only",
                           "--runs", str(runs)], cwd=ROOT, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stderr[-3000:]
    table = (runs / "table.md").read_text()
    assert "QUICK MODE" in table
    assert "| PID (DE) | step | - | 0/1 (one seed) | not run yet | not run yet | not run yet | 0.098 / 2.195 / - |" in table
    assert "| SAC (TorchRL) | sine | 2000 | 0/1 (one seed) | not run yet |" in table


def test_gain_grid_quick_prints_its_table():
    proc = subprocess.run([sys.executable, "benchmarks/gains.py", "--quick"], cwd=ROOT, capture_output=True, text=True,
                          timeout=300, env={**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = [line for line in proc.stdout.splitlines() if line.startswith("| 25 |")]
    assert [row.split(" | ")[1] for row in rows] == ["0.0002", "0.0003"]
    assert all(0.03 < float(row.split(" | ")[3].strip("*")) < 0.1 for row in rows), rows  # step RMSE of a stable loop


def _fake_run(runs: Path, key: str, rmse: float, rollout: bool) -> None:
    algo, traj, frames, seed = key.rsplit("-", 3)
    (runs / key).mkdir(parents=True)
    (runs / key / "eval.json").write_text(json.dumps({"env": "arm2dof", "trajectory": traj, "algo": algo,
                                                      "seed": int(seed[1:]), "rmse": rmse, "itae": 10 * rmse,
                                                      "train_time_s": 1.0}))
    if rollout:
        t = torch.linspace(0, 1, 50).unsqueeze(-1)
        torch.save({"next": {"q": torch.sin(t).expand(50, 2) + rmse, "q_ref": torch.sin(t).expand(50, 2), "time": t}},
                   runs / key / "rollout.pt")


def test_table_keeps_recorded_runs_and_rollouts_when_the_run_directories_are_gone(tmp_path, monkeypatch, capsys):
    """A fresh checkout has no benchmarks/runs: rendering it must not wipe the rows and curves recorded before."""
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    import _report
    import tables

    monkeypatch.setattr(_report, "RESULTS_DIR", tmp_path / "results")
    monkeypatch.setattr(_report, "RESULTS_MD", tmp_path / "docs" / "results.md")
    (tmp_path / "docs").mkdir()
    rows, runs = tables.TABLES["arm2dof"]["rows"], tmp_path / "runs"
    _fake_run(runs, "oracle-sine-na-s0", 0.001, rollout=True)
    _fake_run(runs, "llearn-sine-10000-s0", 0.002, rollout=True)
    _fake_run(runs, "sac-sine-10000-s0", 0.2, rollout=True)
    tables.render("arm2dof", runs, rows, quick=False)
    figure = tmp_path / "docs" / "overlay_arm2dof_sine.png"
    first = (tmp_path / "docs" / "results.md").read_text()
    assert figure.exists() and sorted(p.name for p in (tmp_path / "results" / "rollouts" / "arm2dof").iterdir()) == [
        "llearn-sine-10000-s0.pt", "oracle-sine-na-s0.pt", "sac-sine-10000-s0.pt"]

    shutil.rmtree(runs)  # a fresh clone: only what is committed is left
    _fake_run(runs, "llearn-sine-10000-s1", 0.004, rollout=False)
    tables.render("arm2dof", runs, rows, quick=False)
    page = (tmp_path / "docs" / "results.md").read_text()
    assert "| **L-Learning** | sine | 10000 | 2/3 | 0.003 ± 0.0014 |" in page  # recorded seed 0 + the new seed 1
    assert "| SAC (TorchRL) | sine | 10000 | 1/3 | 0.2 |" in page and "| SAC (TorchRL) | sine | 10000 | 1/3 | 0.2 |" in first
    assert "not reached within 10000 samples (L-Learning 0.003)" in page
    assert "overlay_arm2dof_sine.png" in page

    drawn = figure.stat().st_mtime_ns
    _fake_run(runs, "pid-sine-na-s0", 0.01, rollout=False)  # a finished method whose curve is not at hand
    tables.render("arm2dof", runs, rows, quick=False)
    assert figure.stat().st_mtime_ns == drawn, "redrawing would have dropped PID from the figure"
    assert "no seed-0 rollout at hand for ['pid']" in capsys.readouterr().err

    # --only-missing finishes the table on this checkout: the recorded runs are not run again
    todo = tables._todo(rows, 10_000, ["llearn", "oracle"], tables._recorded("arm2dof"))
    assert ("llearn", "sine", 10_000, 0) not in todo and ("llearn", "sine", 10_000, 1) not in todo
    assert ("llearn", "sine", 10_000, 2) in todo and ("oracle", "quintic", None, 0) in todo
    assert ("oracle", "sine", None, 0) not in todo and len(todo) == 5  # llearn sine s2, quintic s0-2, oracle quintic
