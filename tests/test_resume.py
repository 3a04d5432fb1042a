"""Interrupted training continues from its last checkpoint and collects exactly the configured budget."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from _cli import ONE_VALIDATION, run_in_process

from llearn_torchrl import LLearningTrainer

ROOT = Path(__file__).resolve().parents[1]
# 48 identification + 3 x 144 collected + 3 x 240 validation (one reference) = 1200 plant steps (the split protocol)
ARGS = ["+env=arm2dof", ONE_VALIDATION, "env.test_trajectories=[quintic]", "collector.total_frames=1200",
        "collector.iterations=3", "algo.updates_per_iteration=20", "algo.ablations=[]", "logger=none", "progress=false",
        "plot=false", "env.num_envs=8",
        # a fixed count of updates and no final fit: what is resumed is under test, not the fit
        "algo.fit_tolerance=null", "algo.final_fit.chunks=0"]


def _cmd(run_dir):
    return [sys.executable, "-m", "llearn_torchrl.train", *ARGS, f"hydra.run.dir={run_dir}"]


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM, signal.SIGINT], ids=["KILL", "TERM", "INT"])
@pytest.mark.slow
def test_killed_run_resumes_with_exact_sample_count(tmp_path, sig, monkeypatch):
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
    assert state.stat().st_size < 5e6  # the buffer's filled rows: its 10^6-row storage would be 48 MB
    proc.send_signal(sig)
    proc.communicate(timeout=60)
    assert not (tmp_path / "eval.json").exists(), "the run finished before it could be interrupted"
    killed_at = torch.load(state, weights_only=False)["trainer"]["iteration"]
    validated = []  # the iterations the resumed run validates: only those after the saved one
    validate = LLearningTrainer._validate
    monkeypatch.setattr(LLearningTrainer, "_validate", lambda self: validated.append(self.iteration) or validate(self))
    # the signal needs the process; the resume does not (the command's resume is the same execute, here in-process)
    run_in_process(tmp_path, *ARGS, "resume=true")
    assert 1 <= killed_at < 3 and validated == list(range(killed_at + 1, 4)), (killed_at, validated)
    result = json.loads((tmp_path / "eval.json").read_text())
    assert result["samples"] == 1200 and result["collected"] == 432 and result["validation_steps"] == 720
    assert result["transitions_stored"] + result["diverged_transitions"] == 1200 - 720  # validation held out
    assert result["iterations"] == 3


def test_resume_without_state_is_a_clear_error(tmp_path):
    with pytest.raises(SystemExit, match="Invalid configuration: resume=true but there is no state.pt"):
        run_in_process(tmp_path, *ARGS, "resume=true")


def test_the_saved_buffer_holds_its_filled_rows_and_loads_back_exactly():
    """A checkpoint stores the replay buffer's filled rows, not the lazy storage's whole capacity; loaded into a
    buffer of the same capacity it samples and grows as the saved one does. A wrapped buffer is saved whole."""
    from tensordict import TensorDict

    from llearn_torchrl.trainers.factories import (
        load_replay_buffer_state,
        make_replay_buffer,
        replay_buffer_rows,
        replay_buffer_state,
    )

    def rows(n):
        return TensorDict({"q": torch.randn(n, 2), ("next", "q"): torch.randn(n, 2)}, [n])

    saved = make_replay_buffer(1000, 4)
    saved.extend(rows(10))
    state = replay_buffer_state(saved)
    assert state["_storage"]["_storage"].batch_size == (10,) and state["_storage"]["filled_rows"] == 10
    loaded = make_replay_buffer(1000, 4)
    load_replay_buffer_state(loaded, state)
    more = rows(3)
    saved.extend(more.clone())
    loaded.extend(more.clone())
    assert len(loaded) == 13 and (loaded[:13].exclude("index") == saved[:13].exclude("index")).all()
    torch.manual_seed(0)
    expected = saved.sample()
    torch.manual_seed(0)
    assert (loaded.sample().exclude("index") == expected.exclude("index")).all()
    with pytest.raises(ValueError, match="more than this buffer's capacity 5: resume with the same algo.buffer_size"):
        load_replay_buffer_state(make_replay_buffer(5, 4), replay_buffer_state(saved))
    wrapped = make_replay_buffer(5, 4)
    wrapped.extend(rows(7))
    assert "filled_rows" not in replay_buffer_state(wrapped)["_storage"]
    # what a reader of a checkpoint gets, from either form
    for form in (replay_buffer_state(saved), saved.state_dict()):
        read = replay_buffer_rows(form)
        assert read.batch_size == (13,) and (read["next", "q"] == saved[:13]["next", "q"]).all()
