"""evaluate-poses: robust alignment, ATE / RPE checked against evo, registration by confidence."""

import numpy as np
import pytest
from evo.core import metrics
from evo.core.trajectory import PosePath3D

from scrpriors.data.scene import Frame, Scene
from scrpriors.eval.alignment import robust_similarity, umeyama
from scrpriors.eval.pose_evaluation import align_registered, evaluate_poses
from scrpriors.geometry import Intrinsics
from scrpriors.sfm.poses_file import PoseEntry, read_poses_file, write_poses_file


def _rotation(rng, degrees):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = np.radians(degrees)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def _trajectory(count, rng):
    poses = []
    for i in range(count):
        pose = np.eye(4)
        pose[:3, :3] = _rotation(rng, 30 * np.sin(i / 5))
        pose[:3, 3] = [np.cos(i / 6) * 2, np.sin(i / 6) * 2, 1.5 + 0.1 * np.sin(i / 3)]
        poses.append(pose)
    return poses


def _similar(poses, scale, rotation, translation, rng, noise_m=0.0, noise_deg=0.0):
    """The poses seen in another frame: x_other = (R^T (x - t)) / s, plus noise."""
    moved = []
    for pose in poses:
        other = np.eye(4)
        other[:3, :3] = rotation.T @ _rotation(rng, noise_deg) @ pose[:3, :3]
        other[:3, 3] = rotation.T @ (pose[:3, 3] + rng.normal(scale=noise_m, size=3) - translation) / scale
        moved.append(other)
    return moved


def _scene(poses, focal=525.0):
    k = Intrinsics.from_focal(focal, 640, 480)
    frames = tuple(Frame(f"img-{i:03d}.png", None, k, p) for i, p in enumerate(poses))
    return Scene(None, frames)


def test_umeyama_recovers_a_similarity_and_ransac_ignores_wild_cameras():
    rng = np.random.default_rng(0)
    truth = _trajectory(40, rng)
    rotation, translation = _rotation(rng, 70), np.array([3.0, -1.0, 0.5])
    estimate = _similar(truth, 2.5, rotation, translation, rng)
    centres_est = np.stack([p[:3, 3] for p in estimate])
    centres_true = np.stack([p[:3, 3] for p in truth])
    fitted = umeyama(centres_est, centres_true)
    assert fitted.scale == pytest.approx(2.5)
    np.testing.assert_allclose(fitted.rotation, rotation, atol=1e-9)
    wild = centres_est.copy()
    wild[:5] += rng.normal(scale=3.0, size=(5, 3))
    tilted = umeyama(wild, centres_true)
    robust, inliers = robust_similarity(wild, centres_true, 0.1)
    assert not inliers[:5].any() and inliers[5:].all()
    assert abs(tilted.scale - 2.5) > 0.05, "the test needs outliers that tilt a plain fit"
    assert robust.scale == pytest.approx(2.5, abs=1e-9)


def test_ate_and_rpe_agree_with_evo():
    rng = np.random.default_rng(1)
    truth = _trajectory(60, rng)
    estimate = _similar(truth, 0.4, _rotation(rng, 120), np.array([1.0, 2.0, -3.0]), rng, 0.03, 1.0)
    entries = [PoseEntry(f"img-{i:03d}.png", p, 500.0, 3000) for i, p in enumerate(estimate)]
    result = evaluate_poses(entries, _scene(truth), inlier_threshold_m=10.0)

    reference = PosePath3D(poses_se3=truth)
    similarity, _ = align_registered(estimate, truth, 10.0)
    estimated = PosePath3D(poses_se3=[similarity.apply_pose(p) for p in estimate])
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((reference, estimated))
    rpe_t = metrics.RPE(metrics.PoseRelation.translation_part, 1, metrics.Unit.frames, all_pairs=False)
    rpe_t.process_data((reference, estimated))
    rpe_r = metrics.RPE(metrics.PoseRelation.rotation_angle_deg, 1, metrics.Unit.frames, all_pairs=False)
    rpe_r.process_data((reference, estimated))
    assert result.ate_rmse_m == pytest.approx(ape.get_statistic(metrics.StatisticsType.rmse), rel=1e-6)
    assert result.rpe_translation_rmse_m == pytest.approx(rpe_t.get_statistic(metrics.StatisticsType.rmse), rel=1e-6)
    assert result.rpe_rotation_rmse_deg == pytest.approx(rpe_r.get_statistic(metrics.StatisticsType.rmse), rel=1e-6)
    assert result.focal_error_percent == pytest.approx(100 * 25 / 525)

    umeyama_aligned = PosePath3D(poses_se3=[p.copy() for p in estimate])
    umeyama_aligned.align(reference, correct_scale=True)
    ape.process_data((reference, umeyama_aligned))
    positions_only = ape.get_statistic(metrics.StatisticsType.rmse)
    assert result.ate_rmse_m == pytest.approx(positions_only, rel=0.05), "the axes barely move a well-spread fit"


def test_registration_counts_confidence_above_the_threshold_and_failures_count_in_accuracy(tmp_path):
    rng = np.random.default_rng(2)
    truth = _trajectory(20, rng)
    estimate = _similar(truth, 1.0, np.eye(3), np.zeros(3), rng)
    confidences = [5000] * 15 + [1000] * 5
    entries = [PoseEntry(f"img-{i:03d}.png", p, 525.0, c) for i, (p, c) in enumerate(zip(estimate, confidences))]
    path = write_poses_file(tmp_path / "poses_final.txt", entries)
    read = read_poses_file(path)
    assert [e.name for e in read] == [e.name for e in entries] and read[3].confidence == 5000
    np.testing.assert_allclose(read[3].cam_to_world, estimate[3], atol=1e-6)
    result = evaluate_poses(read, _scene(truth))
    assert result.registered == 15 and result.registration_percent == 75.0
    assert result.percent_within["5cm/5deg"] == 75.0, "unregistered images count as failures"
    assert result.ate_rmse_m < 1e-5 and result.focal_error_percent == pytest.approx(0.0)


def test_unknown_image_names_are_refused():
    rng = np.random.default_rng(3)
    truth = _trajectory(5, rng)
    entries = [PoseEntry("other.png", truth[0], 525.0, 5000)]
    with pytest.raises(ValueError, match="other.png"):
        evaluate_poses(entries, _scene(truth))
