import json

import numpy as np
import pytest
import torch

from llearn_torchrl.data import (
    FORMAT_VERSION,
    RobotDataset,
    dataset_from_rollout,
    estimate_derivatives,
    load_dataset,
    save_dataset,
    split_episodes,
    time_steps,
)
from llearn_torchrl.envs import Arm2DOFEnv, SineTrajectory, TwoLinkArm


def _dataset(episodes=3, samples=50, n=2, dt=0.01, names=True, **extra):
    t = np.tile(np.arange(samples) * dt, episodes)
    rng = np.random.default_rng(0)
    arrays = dict(
        episode=np.repeat(np.arange(episodes) * 10, samples), t=t, q=rng.normal(size=(len(t), n)),
        qdot=rng.normal(size=(len(t), n)), tau=rng.normal(size=(len(t), n)), qddot=rng.normal(size=(len(t), n)),
        inertial_force=rng.normal(size=(len(t), n)), coriolis_force=rng.normal(size=(len(t), n)),
        gravity_force=rng.normal(size=(len(t), n)), mass_matrix=rng.normal(size=(len(t), n, n)),
    )
    if names:
        arrays["episode_names"] = np.array([f"run_{i}" for i in range(episodes)])
    arrays.update(extra)
    return RobotDataset(**arrays, metadata={"coordinate_names": ["a", "b"][:n], "robot": "test"})


def _write_npz(path, **arrays):
    np.savez(path, **arrays)
    return path


# ------------------------------------------------------------------ format
def test_npz_and_csv_read_the_same_data(tmp_path):
    data = _dataset()
    a = load_dataset(save_dataset(data, tmp_path / "log.npz"))
    b = load_dataset(save_dataset(data, tmp_path / "log.csv"))
    for back in (a, b):
        assert back.fields().keys() == data.fields().keys()
        for k, v in data.fields().items():
            np.testing.assert_array_equal(getattr(back, k), v, err_msg=k)
        assert back.episode_names.tolist() == data.episode_names.tolist()
        assert back.metadata == data.metadata
        assert back.episode.dtype == np.int64
    header = [line for line in (tmp_path / "log.csv").read_text().splitlines() if not line.startswith("#")][0]
    assert header.split(",")[:7] == ["episode", "t", "q_0", "q_1", "qdot_0", "qdot_1", "tau_0"]
    assert "mass_matrix_1_0" in header
    with np.load(tmp_path / "log.npz") as f:
        assert int(f["format_version"]) == FORMAT_VERSION


def test_minimal_csv_without_header_lines(tmp_path):
    path = tmp_path / "robot.csv"
    path.write_text("t,episode,q_0,tau_0\n0.0,1,0.5,2.0\n0.1,1,0.6,2.5\n")  # column order is free
    data = load_dataset(path)
    assert data.n_dof == 1 and data.qdot is None and data.tau[:, 0].tolist() == [2.0, 2.5]
    assert data.episode.tolist() == [1, 1]


def test_missing_field_is_named(tmp_path):
    path = _write_npz(tmp_path / "a.npz", episode=np.zeros(3, int), t=np.arange(3.0), q=np.zeros((3, 2)))
    with pytest.raises(ValueError, match=r"missing required field\(s\) \['tau'\]"):
        load_dataset(path)
    (tmp_path / "b.csv").write_text("episode,t,q_0,q_1,tau_0\n0,0,0,0,0\n")
    with pytest.raises(ValueError, match="missing column tau_1"):
        load_dataset(tmp_path / "b.csv")


def test_wrong_shape_names_field_and_expected_shape(tmp_path):
    path = _write_npz(tmp_path / "a.npz", episode=np.zeros(4, int), t=np.arange(4.0), q=np.zeros((4, 2)),
                      tau=np.zeros((4, 3)))
    with pytest.raises(ValueError, match=r"'tau'.*shape \(4, 3\), expected \[N, n\] = \(4, 2\)"):
        load_dataset(path)
    with pytest.raises(ValueError, match=r"'q' has shape \(4,\), expected \[N, n\]"):
        RobotDataset(episode=np.zeros(4, int), t=np.arange(4.0), q=np.zeros(4), tau=np.zeros((4, 1)))
    with pytest.raises(ValueError, match=r"'mass_matrix'.*expected \[N, n, n\] = \(4, 2, 2\)"):
        RobotDataset(episode=np.zeros(4, int), t=np.arange(4.0), q=np.zeros((4, 2)), tau=np.zeros((4, 2)),
                     mass_matrix=np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"'episode_names'.*expected \[E\] = \(1,\)"):
        RobotDataset(episode=np.zeros(4, int), t=np.arange(4.0), q=np.zeros((4, 2)), tau=np.zeros((4, 2)),
                     episode_names=np.array(["a", "b"]))


def test_non_finite_and_unsorted_time_are_rejected(tmp_path):
    q = np.zeros((4, 1))
    q[2] = np.nan
    path = _write_npz(tmp_path / "a.npz", episode=np.zeros(4, int), t=np.arange(4.0), q=q, tau=np.zeros((4, 1)))
    with pytest.raises(ValueError, match=r"'q' has 1 samples with NaN or Inf values \(first at row 2"):
        load_dataset(path)
    path = _write_npz(tmp_path / "b.npz", episode=np.array([0, 0, 1, 1]), t=np.array([0.0, 1.0, 1.0, 0.5]),
                      q=np.zeros((4, 1)), tau=np.zeros((4, 1)))
    with pytest.raises(ValueError, match=r"episode 1: 't' is not strictly increasing at row 3"):
        load_dataset(path)
    with pytest.raises(ValueError, match="integer ids"):
        RobotDataset(episode=np.array([0.5, 1.0]), t=np.arange(2.0), q=np.zeros((2, 1)), tau=np.zeros((2, 1)))


def test_bad_files_say_what_was_expected(tmp_path):
    with pytest.raises(ValueError, match=r"expected a \.npz or \.csv"):
        load_dataset(tmp_path / "log.txt")
    with pytest.raises(FileNotFoundError, match="No dataset"):
        load_dataset(tmp_path / "none.npz")
    path = _write_npz(tmp_path / "a.npz", episode=np.zeros(2, int), t=np.arange(2.0), q=np.zeros((2, 1)),
                      tau=np.zeros((2, 1)), qd=np.zeros((2, 1)))
    with pytest.raises(ValueError, match=r"unknown field\(s\) \['qd'\]"):
        load_dataset(path)
    path = _write_npz(tmp_path / "v.npz", episode=np.zeros(2, int), t=np.arange(2.0), q=np.zeros((2, 1)),
                      tau=np.zeros((2, 1)), format_version=np.array(99))
    with pytest.raises(ValueError, match="format_version 99 is not supported"):
        load_dataset(path)
    (tmp_path / "c.csv").write_text("episode,t,q_0,torque_0\n0,0,0,0\n")
    with pytest.raises(ValueError, match="unknown column 'torque_0'"):
        load_dataset(tmp_path / "c.csv")


# ------------------------------------------------------------------ derivatives
def test_savitzky_golay_on_a_sine():
    dt, w = 0.01, 2.0
    t = np.arange(300) * dt
    q = np.stack([np.sin(w * t), np.cos(0.5 * w * t)], -1)
    qdot = np.stack([w * np.cos(w * t), -0.5 * w * np.sin(0.5 * w * t)], -1)
    qddot = np.stack([-(w**2) * np.sin(w * t), -((0.5 * w) ** 2) * np.cos(0.5 * w * t)], -1)
    data = RobotDataset(episode=np.zeros(300, int), t=t, q=q, qdot=qdot, tau=np.zeros_like(q))
    from_qdot = estimate_derivatives(data)
    np.testing.assert_array_equal(from_qdot.qdot, qdot)  # logged velocities are kept
    assert np.abs(from_qdot.qddot - qddot).max() < 1e-4
    from_q = estimate_derivatives(data.replace(qdot=None))
    assert np.abs(from_q.qdot - qdot).max() < 1e-5 and np.abs(from_q.qddot - qddot).max() < 1e-3
    assert from_q.metadata["derivatives"] == {"window": 9, "polyorder": 4, "from": "q", "velocities_estimated": True,
                                              "trim": False}
    noisy = data.replace(qdot=qdot + np.random.default_rng(0).normal(scale=0.05, size=qdot.shape))
    smoothed = estimate_derivatives(noisy, window=21, polyorder=3, smooth_velocities=True)
    assert np.abs(smoothed.qdot - qdot).std() < 0.2 * 0.05


def test_trimming_drops_the_off_centre_edges_of_each_episode():
    """trim=True: each episode loses window // 2 samples at both ends, where the estimate is the worst."""
    dt, w = 0.02, 3.0
    t = np.arange(100) * dt
    q = np.sin(w * t)[:, None]
    data = RobotDataset(episode=np.repeat([0, 1], 50), t=np.concatenate([t[:50], t[:50]]), q=np.concatenate([q[:50]] * 2),
                        tau=np.zeros((100, 1)))
    full, trimmed = estimate_derivatives(data), estimate_derivatives(data, trim=True)
    assert len(trimmed) == 100 - 2 * 2 * 4 and trimmed.episode_ids.tolist() == [0, 1]
    truth = -(w**2) * np.sin(w * t[:50])
    interior = np.abs(trimmed.qddot[:42, 0] - truth[4:46]).max()
    edges = np.abs(full.qddot[:50, 0] - truth)[[0, 1, 2, 3, 46, 47, 48, 49]].max()
    assert interior < edges  # what trimming drops is where the error was


def test_derivative_errors():
    data = _dataset(episodes=2, samples=20, qddot=None)
    with pytest.raises(ValueError, match=r"episode 0 \('run_0'\) has 20 samples, fewer than window=21"):
        estimate_derivatives(data, window=21)
    with pytest.raises(ValueError, match="odd number"):
        estimate_derivatives(data, window=8)
    with pytest.raises(ValueError, match="2 <= polyorder"):
        estimate_derivatives(data.replace(qdot=None), polyorder=1)
    t = data.t.copy()
    t[25] += 0.004  # one jittered stamp in episode 10
    with pytest.raises(ValueError, match="episode 10: time steps range from 0.006 to 0.014 s"):
        estimate_derivatives(data.replace(t=t))
    assert time_steps(data.replace(t=t), tolerance=0.5)[10] == pytest.approx(0.01)


# ------------------------------------------------------------------ splits
def test_split_by_id_and_by_name():
    data = _dataset(episodes=5)
    train, test = split_episodes(data, test_episodes=[10, 30])
    assert test.episode_ids.tolist() == [10, 30] and train.episode_ids.tolist() == [0, 20, 40]
    assert test.episode_names.tolist() == ["run_1", "run_3"]
    train2, test2 = split_episodes(data, test_episodes=["run_1", "run_3"])
    np.testing.assert_array_equal(test2.q, test.q)
    assert len(train2) + len(test2) == len(data)
    with pytest.raises(ValueError, match="'run_9' is neither an episode id"):
        split_episodes(data, test_episodes=["run_9"])
    with pytest.raises(ValueError, match="leave at least one"):
        split_episodes(data, test_episodes=[0, 10, 20, 30, 40])
    a, b = split_episodes(data, test_fraction=0.4, seed=3), split_episodes(data, test_fraction=0.4, seed=3)
    assert a[1].episode_ids.tolist() == b[1].episode_ids.tolist() and len(a[1].episode_ids) == 2
    assert not set(a[0].episode_ids.tolist()) & set(a[1].episode_ids.tolist())


# ------------------------------------------------------------------ rollouts
def test_dataset_from_rollout_with_true_model(tmp_path):
    env = Arm2DOFEnv("sine", batch_size=3)
    rollout = env.rollout(12, lambda td: td.set("action", 20 * torch.randn(3, 2)))
    data = dataset_from_rollout(rollout, env.control_dt, system=TwoLinkArm(), coordinate_names=env.coordinate_names)
    assert len(data) == 36 and data.episode_ids.tolist() == [0, 1, 2] and data.has_ground_truth
    np.testing.assert_allclose(data.q[:12], rollout[0]["q"].double().numpy())
    np.testing.assert_allclose(data.tau[:12], rollout[0]["next", "u_applied"].double().numpy())
    assert np.abs(data.tau).max() <= 30.0  # the applied (clipped) force, not the raw action
    np.testing.assert_allclose(data.t[:3], [0.0, env.control_dt, 2 * env.control_dt], rtol=1e-6)
    # the rows satisfy eq. (4) with the true model: tau = D qddot + C qdot + G
    residual = data.tau - data.inertial_force - data.coriolis_force - data.gravity_force
    assert np.abs(residual).max() < 1e-3
    assert data.metadata["control_dt"] == env.control_dt and data.metadata["coordinate_names"] == ["alpha", "beta"]
    back = load_dataset(save_dataset(data, tmp_path / "rollout.npz"))
    np.testing.assert_array_equal(back.mass_matrix, data.mass_matrix)


def test_dataset_from_rollout_splits_at_resets():
    ref = SineTrajectory(amplitude=[0.3, 0.2], frequency=1.0, duration=5 / 48)  # 5 steps, then truncated and reset
    env = Arm2DOFEnv(ref, batch_size=2)
    rollout = env.rollout(12, break_when_any_done=False)
    data = dataset_from_rollout(rollout, env.control_dt, first_episode=7)
    assert data.episode_ids.tolist() == list(range(7, 13))  # 5 + 5 + 2 steps per arm
    assert np.bincount(data.episode - 7).tolist() == [5, 5, 2, 5, 5, 2]
    assert data.qddot is not None and data.inertial_force is None
    rollout["is_init"] = torch.zeros(2, 12, 1, dtype=torch.bool)
    rollout["is_init"][0, 3] = True
    assert len(dataset_from_rollout(rollout, env.control_dt).episode_ids) == 7
    with pytest.raises(KeyError, match="'qdot'"):
        dataset_from_rollout(rollout.exclude("qdot"), env.control_dt)


def test_metadata_is_json(tmp_path):
    data = _dataset(names=False)
    save_dataset(data, tmp_path / "x.npz")
    with np.load(tmp_path / "x.npz") as f:
        assert json.loads(str(f["metadata"])) == data.metadata
        assert "episode_names" not in f.files
    assert load_dataset(tmp_path / "x.npz").name_of(20) == "20"


def test_noisy_sensors_exercise_the_derivative_estimate():
    """The envs' sensor noise (observation_noise) on a logged run: Savitzky-Golay of the noisy log recovers the
    acceleration better than differencing the noisy velocities does. Both envs get the same smooth open-loop
    torque, so the noise-free one's velocities give the true acceleration."""
    import torch

    from llearn_torchrl.envs import Arm2DOFEnv

    logs = {}
    for label, noise in (("clean", (0.0, 0.0)), ("noisy", (2e-4, 2e-3))):
        env = Arm2DOFEnv("quintic", observation_noise=noise)

        def open_loop(td):
            t = td["time"]
            return td.set("action", torch.cat([2.0 * torch.sin(1.5 * t), 0.3 * torch.sin(2 * t)], -1))

        logs[label] = dataset_from_rollout(env.rollout(480, open_loop), env.control_dt)
    dt = 1 / 48
    truth = np.gradient(logs["clean"].qdot, dt, axis=0)
    noisy = logs["noisy"].replace(qddot=None)
    differenced = np.gradient(noisy.qdot, dt, axis=0)
    smoothed = estimate_derivatives(noisy, window=15, polyorder=3, smooth_velocities=True, trim=True)
    rows = np.arange(7, 480 - 7)
    err_sg = np.sqrt(((smoothed.qddot - truth[rows]) ** 2).mean())
    err_fd = np.sqrt(((differenced[rows] - truth[rows]) ** 2).mean())
    assert err_sg < 0.5 * err_fd, (err_sg, err_fd)  # measured: 0.025 against 0.067 rad/s^2
