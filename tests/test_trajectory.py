"""ATE and relative error: our figures against evo's own library, pairing, the real log."""

import numpy as np
import pytest

from diktiometric.evaluation.trajectory import (
    align_se2,
    associate,
    relative_errors,
    trajectory_errors,
)
from sensors.errors import ConfigError
from sensors.geometry import between, compose


def _walk(rng: np.random.Generator, n: int) -> np.ndarray:
    poses = [np.zeros(3)]
    for _ in range(n - 1):
        step = np.array([rng.uniform(0.1, 0.5), rng.normal(0, 0.05), rng.normal(0, 0.3)])
        poses.append(compose(poses[-1], step))
    return np.array(poses)


def _evo_traj(stamps, poses):
    from evo.core.trajectory import PoseTrajectory3D

    half = poses[:, 2] / 2
    xyz = np.column_stack([poses[:, 0], poses[:, 1], np.zeros(len(poses))])
    quat_wxyz = np.column_stack([np.cos(half), np.zeros((len(poses), 2)), np.sin(half)])
    return PoseTrajectory3D(positions_xyz=xyz, orientations_quat_wxyz=quat_wxyz, timestamps=stamps)


def _estimate(rng, ref):
    """A drifting estimate of ``ref`` in another world frame."""
    est = [ref[0]]
    for i in range(1, len(ref)):
        rel = between(ref[i - 1], ref[i]) + rng.normal(0, [0.03, 0.02, 0.01])
        est.append(compose(est[-1], rel))
    offset = np.array([3.0, -2.0, 0.7])
    return np.array([compose(offset, p) for p in est])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_figures_agree_with_evo(seed):
    from evo.core import metrics, sync

    rng = np.random.default_rng(seed)
    ref = _walk(rng, 60)
    est = _estimate(rng, ref)
    stamps = np.arange(60) * 0.2
    # the estimate holds extra poses between the reference's, and misses two of them
    keep = np.ones(60, bool)
    keep[[7, 30]] = False
    est_stamps = np.concatenate([stamps[keep], stamps[:-1] + 0.1])
    est_poses = np.concatenate([est[keep], est[:-1]])
    ours = trajectory_errors(est_stamps, est_poses, stamps, ref)

    order = np.argsort(est_stamps)
    t_ref = _evo_traj(stamps, ref)
    t_est = _evo_traj(est_stamps[order], est_poses[order])
    t_ref, t_est = sync.associate_trajectories(t_ref, t_est, max_diff=0.01)
    t_est.align(t_ref, correct_scale=False)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((t_ref, t_est))
    rpe_t = metrics.RPE(metrics.PoseRelation.translation_part, 1.0, metrics.Unit.frames)
    rpe_t.process_data((t_ref, t_est))
    rpe_r = metrics.RPE(metrics.PoseRelation.rotation_angle_deg, 1.0, metrics.Unit.frames)
    rpe_r.process_data((t_ref, t_est))

    assert ours.n_poses == 58 and ours.n_pairs == 57
    assert ours.ate_rmse_m == pytest.approx(ape.get_statistic(metrics.StatisticsType.rmse), 1e-9)
    st = metrics.StatisticsType
    assert ours.rpe_trans_mean_m == pytest.approx(rpe_t.get_statistic(st.mean), 1e-9)
    assert ours.rpe_trans_std_m == pytest.approx(rpe_t.get_statistic(st.std), 1e-9)
    assert ours.rpe_rot_mean_deg == pytest.approx(rpe_r.get_statistic(st.mean), 1e-7)
    assert ours.rpe_rot_std_deg == pytest.approx(rpe_r.get_statistic(st.std), 1e-7)
    assert ours.ate_rmse_m > 0.01  # the noise is there: a test that can fail


def test_alignment_recovers_a_known_motion():
    rng = np.random.default_rng(5)
    ref = _walk(rng, 30)
    T = np.array([1.5, -4.0, 2.5])
    est = np.array([compose(T, p) for p in ref])
    T_ref_est = align_se2(est[:, :2], ref[:, :2])
    back = np.array([compose(T_ref_est, p) for p in est])
    np.testing.assert_allclose(back[:, :2], ref[:, :2], atol=1e-9)
    errors = trajectory_errors(np.arange(30.0), est, np.arange(30.0), ref)
    assert errors.ate_rmse_m < 1e-9 and errors.rpe_trans_mean_m < 1e-9
    assert errors.rpe_rot_mean_deg < 1e-7


def test_relative_error_of_one_known_pair():
    ref = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    est = np.array([[0.0, 0.0, 0.0], [1.0, 0.1, np.deg2rad(2.0)]])
    t, r = relative_errors(est, ref)
    assert t[0] == pytest.approx(0.1) and r[0] == pytest.approx(2.0)


def test_association_by_nearest_stamp_within_tolerance():
    i_est, i_ref = associate(np.array([0.0, 1.004, 5.0, 2.0]), np.array([0.0, 1.0, 2.0, 3.0]))
    assert i_est.tolist() == [0, 1, 3] and i_ref.tolist() == [0, 1, 2]
    with pytest.raises(ConfigError, match="reference poses have an estimate"):
        trajectory_errors(
            np.array([10.0, 11.0]), np.zeros((2, 3)), np.array([0.0, 1.0]), np.zeros((2, 3))
        )


@pytest.mark.realdata
def test_raw_odometry_of_intel_gives_the_issue_figures(shared_data):
    from sensors.logs import read_carmen, read_tum

    log = read_carmen(shared_data / "intel-raw.clf")
    stamps = np.array([o.stamp_s for o in log])
    odom = np.array([o.odom_pose for o in log])
    ref_stamps, ref = read_tum(shared_data / "intel-raw.reference.tum")
    e = trajectory_errors(stamps, odom, ref_stamps, ref)
    assert e.n_pairs == 173
    assert e.rpe_trans_mean_m == pytest.approx(0.451, abs=0.001)
    assert e.rpe_rot_mean_deg == pytest.approx(10.2, abs=0.05)
    assert e.ate_rmse_m == pytest.approx(23.7, abs=0.05)
