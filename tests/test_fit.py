import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from _cli import CONFIGS

from llearn_torchrl.data import arm_dataset, save_dataset
from llearn_torchrl.fit import estimate_scales, fit_model, load_model, predict, prepare_accelerations, save_model
from llearn_torchrl.models import DeLaN

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def arm():
    return arm_dataset(episodes=16, samples=125, seed=1)  # 2000 samples, 2.6 s per episode


def test_fit_improves_test_torque_mse_tenfold(arm):
    torch.set_num_threads(1)
    result = fit_model(arm, test_episodes=["arm3", "arm11"], updates=300, seed=0)
    m = result.metrics
    assert m["train_samples"] == 1750 and m["test_samples"] == 250 and m["test_episodes"] == ["arm3", "arm11"]
    assert m["torque_mse"] * 10 < m["untrained_torque_mse"], m
    assert {"inertial_mse", "coriolis_mse", "gravity_mse", "mass_matrix_mse"} <= m.keys()
    assert m["acceleration"] == "given" and m["updates"] == 300 and m["wall_s"] > 0
    assert result.history[-1]["update"] == 300 and result.history[-1]["loss"] < result.history[0]["loss"]


def test_estimated_accelerations_and_hessian_path(arm):
    small = arm.select_episodes(arm.episode_ids[:4].tolist()).replace(qddot=None)
    result = fit_model(small, test_episodes=[0], updates=10, batch_size=64, method="hessian")
    m = result.metrics
    assert m["acceleration"] == "estimated" and m["derivatives"]["from"] == "qdot" and m["method"] == "hessian"
    assert np.isfinite(m["torque_mse"])
    with pytest.raises(ValueError, match="acceleration='given' but the dataset has no 'qddot'"):
        prepare_accelerations(small, "given")


def test_scales_follow_the_data(arm):
    scales = estimate_scales(arm)
    rms = np.sqrt(np.mean(arm.tau**2, 0))
    np.testing.assert_allclose(scales["force_scale"], rms)
    # the arm's mass matrix diagonal is ~1.7-3.7 and 0.33 kg m^2: a typical inertia of order one
    assert 0.5 < scales["energy_scale"] < 2.0
    scaled = arm.replace(tau=1e-4 * arm.tau)  # a lighter robot, same motion
    assert estimate_scales(scaled)["energy_scale"] == pytest.approx(1e-4 * scales["energy_scale"], rel=1e-6)


def test_model_round_trip(tmp_path, arm):
    model = DeLaN(2, hidden_sizes=(16,), energy_scale=0.5)
    kwargs = {"hidden_sizes": [16], "energy_scale": 0.5}
    save_model(tmp_path / "model.pt", model, kwargs, metadata={"robot": "arm"})
    back = load_model(tmp_path / "model.pt")
    data = arm.select_episodes([0])
    np.testing.assert_array_equal(predict(back, data)["tau"], predict(model, data)["tau"])
    assert torch.load(tmp_path / "model.pt", weights_only=False)["dataset_metadata"] == {"robot": "arm"}
    with pytest.raises(FileNotFoundError, match="No model"):
        load_model(tmp_path / "none.pt")
    torch.save({"something": 1}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a fitted DeLaN"):
        load_model(tmp_path / "other.pt")


def _fit_cli(tmp_path, *overrides):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "llearn_torchrl.fit", *overrides, f"hydra.run.dir={tmp_path / 'run'}", "progress=false"]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)


def test_cli_writes_fit_json_png_and_model(tmp_path, arm, monkeypatch, capsys):
    from llearn_torchrl import fit

    save_dataset(arm.select_episodes(arm.episode_ids[:5].tolist()), tmp_path / "arm.csv")
    # the command's entry point and Hydra's parsing in this process (the one below runs it in its own); --config-path:
    # the package's configs by file, as `python -m` finds them; no logging setup in this process
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", ["fit", f"--config-path={CONFIGS}", "data=arm.csv", "updates=50",
                                      "test_episodes=[arm0,arm2]", "model.hidden_sizes=[32,32]",
                                      f"hydra.run.dir={tmp_path / 'run'}", "progress=false", "hydra/job_logging=disabled",
                                      "hydra/hydra_logging=disabled"])
    fit.main()
    run = tmp_path / "run"
    metrics = json.loads((run / "fit.json").read_text())
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["train_samples"] == metrics["train_samples"] > 0
    assert {"torque_mse", "untrained_torque_mse", "inertial_mse", "coriolis_mse", "gravity_mse", "train_samples",
            "test_samples", "updates", "wall_s"} <= metrics.keys()
    assert metrics["test_episodes"] == ["arm0", "arm2"] and metrics["updates"] == 50
    assert (run / "fit.png").stat().st_size > 10_000
    model = load_model(run / "model.pt")
    assert model.hidden_sizes == (32, 32)
    assert torch.load(run / "model.pt", weights_only=False)["dataset_metadata"]["source"] == "arm_dataset"


def test_cli_errors_are_one_clear_message(tmp_path):
    proc = _fit_cli(tmp_path, "data=missing.npz")
    assert proc.returncode != 0 and "Invalid configuration: No dataset at 'missing.npz'" in proc.stderr
    assert "Traceback" not in proc.stderr
