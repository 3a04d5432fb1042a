"""Interrupted training continues from its last checkpoint and collects exactly the configured budget."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# 48 identification + 3 x 144 collected + 3 x 240 validation = 1200 plant steps (the split protocol)
ARGS = ["+env=arm2dof", "env.test_trajectories=[quintic]", "collector.total_frames=1200", "collector.iterations=3",
        "algo.updates_per_iteration=20", "algo.ablations=[]", "logger=none", "progress=false", "plot=false",
        "env.num_envs=8"]


def _cmd(run_dir, *extra):
    return [sys.executable, "-m", "llearn_torchrl.train", *ARGS, f"hydra.run.dir={run_dir}", *extra]


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM, signal.SIGINT], ids=["KILL", "TERM", "INT"])
def test_killed_run_resumes_with_exact_sample_count(tmp_path, sig):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    # A shell that starts pytest in the background ignores SIGINT, and a child inherits that; Python installs its
    # KeyboardInterrupt handler only where SIGINT is at its default, so the child gets the default back first.
    proc = subprocess.Popen(_cmd(tmp_path), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    state = tmp_path / "state.pt"
    deadline = time.time() + 240
    while not state.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.2)
    assert state.exists(), proc.communicate()[1][-2000:]
    proc.send_signal(sig)
    proc.communicate(timeout=60)
    assert not (tmp_path / "eval.json").exists(), "the run finished before it could be interrupted"
    done = subprocess.run(_cmd(tmp_path, "resume=true"), env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads((tmp_path / "eval.json").read_text())
    assert result["samples"] == 1200 and result["collected"] == 432 and result["validation_steps"] == 720
    assert result["transitions_stored"] + result["diverged_transitions"] == 1200
    assert result["iterations"] == 3


def test_resume_without_state_is_a_clear_error(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(_cmd(tmp_path, "resume=true"), env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0 and "no state.pt" in proc.stderr
