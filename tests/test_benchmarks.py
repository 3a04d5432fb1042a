import os
import subprocess
import sys
from pathlib import Path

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
