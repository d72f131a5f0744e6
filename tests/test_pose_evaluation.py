"""evaluate-poses: robust alignment, ATE / RPE checked against evo's alignment, registration
by the paper's confidence, and the printed and JSON figures of poses perturbed by known errors."""

import json

import cv2
import numpy as np
import pytest
from evo.core import metrics
from evo.core.trajectory import PosePath3D

from scrpriors.cli import main
from scrpriors.data import load_scene
from scrpriors.data.scene import Frame, Scene
from scrpriors.eval.alignment import robust_similarity, umeyama
from scrpriors.eval.pose_evaluation import evaluate_poses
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


def test_ate_and_rpe_agree_with_evos_own_umeyama_alignment():
    # No outliers: RANSAC keeps every camera, and the final fit (centres and axes) must land
    # where evo's Umeyama on the centres alone does.
    rng = np.random.default_rng(1)
    truth = _trajectory(60, rng)
    estimate = _similar(truth, 0.4, _rotation(rng, 120), np.array([1.0, 2.0, -3.0]), rng, 0.01, 0.5)
    entries = [PoseEntry(f"img-{i:03d}.png", p, 500.0, 3000) for i, p in enumerate(estimate)]
    result = evaluate_poses(entries, _scene(truth))
    assert result.alignment_inliers == 60

    reference = PosePath3D(poses_se3=truth)
    aligned = PosePath3D(poses_se3=[p.copy() for p in estimate])
    _, _, evo_scale = aligned.align(reference, correct_scale=True)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((reference, aligned))
    rpe_t = metrics.RPE(metrics.PoseRelation.translation_part, 1, metrics.Unit.frames, all_pairs=False)
    rpe_t.process_data((reference, aligned))
    rpe_r = metrics.RPE(metrics.PoseRelation.rotation_angle_deg, 1, metrics.Unit.frames, all_pairs=False)
    rpe_r.process_data((reference, aligned))
    evo_ate = ape.get_statistic(metrics.StatisticsType.rmse)
    assert result.scale == pytest.approx(evo_scale, rel=1e-3) and result.scale == pytest.approx(0.4, rel=2e-3)
    # evo's fit minimises exactly this RMSE, so ours can only match it or exceed it slightly.
    assert evo_ate <= result.ate_rmse_m <= evo_ate * 1.005
    assert result.rpe_translation_rmse_m == pytest.approx(rpe_t.get_statistic(metrics.StatisticsType.rmse), rel=2e-3)
    # Relative rotations do not depend on the alignment at all.
    assert result.rpe_rotation_rmse_deg == pytest.approx(rpe_r.get_statistic(metrics.StatisticsType.rmse), rel=1e-9)
    assert result.focal_error_percent == pytest.approx(100 * 25 / 525)


def test_registration_counts_confidence_above_the_threshold_and_failures_count_in_accuracy(tmp_path):
    rng = np.random.default_rng(2)
    truth = _trajectory(20, rng)
    estimate = _similar(truth, 1.0, np.eye(3), np.zeros(3), rng)
    confidences = [5000] * 15 + [1000] * 5
    entries = [PoseEntry(f"img-{i:03d}.png", p, 525.0, c)
               for i, (p, c) in enumerate(zip(estimate, confidences, strict=True))]
    path = write_poses_file(tmp_path / "poses_final.txt", entries)
    read = read_poses_file(path)
    assert [e.name for e in read] == [e.name for e in entries] and read[3].confidence == 5000
    np.testing.assert_allclose(read[3].cam_to_world, estimate[3], atol=1e-6)
    result = evaluate_poses(read, _scene(truth))
    assert result.registered == 15 and result.registration_percent == 75.0
    assert result.percent_within["5cm/5deg"] == 75.0, "unregistered images count as failures"
    assert result.ate_rmse_m < 1e-5 and result.focal_error_percent == pytest.approx(0.0)


def test_poses_held_from_colmap_count_as_registered_whatever_their_confidence(tmp_path):
    """`reconstruct --init colmap` names the images whose pose is COLMAP's in reconstruction.json
    beside the pose file: registered by COLMAP, they count even with few inliers against the map."""
    rng = np.random.default_rng(4)
    truth = _trajectory(10, rng)
    confidences = [5000] * 6 + [40] * 4
    entries = [PoseEntry(f"img-{i:03d}.png", p, 525.0, c)
               for i, (p, c) in enumerate(zip(truth, confidences, strict=True))]
    path = write_poses_file(tmp_path / "poses_final.txt", entries)
    (tmp_path / "reconstruction.json").write_text(json.dumps({"held_from_colmap": ["img-007.png", "img-008.png"]}))
    read = read_poses_file(path)
    assert [e.held for e in read] == [False] * 7 + [True, True, False]
    assert evaluate_poses(read, _scene(truth)).registered == 8


def test_a_broken_reconstruction_record_beside_the_poses_is_named(tmp_path):
    path = write_poses_file(tmp_path / "poses_final.txt", [PoseEntry("img-000.png", np.eye(4), 525.0, 5000)])
    (tmp_path / "reconstruction.json").write_text("{not json")
    with pytest.raises(ValueError, match="reconstruction.json"):
        read_poses_file(path)


def test_unknown_image_names_are_refused():
    rng = np.random.default_rng(3)
    truth = _trajectory(5, rng)
    entries = [PoseEntry("other.png", truth[0], 525.0, 5000)]
    with pytest.raises(ValueError, match="other.png"):
        evaluate_poses(entries, _scene(truth))


# (translation m, rotation deg, frames) of each group; 40 frames, two unregistered.
PERTURBATIONS = [(0.0, 0.0, 14), (0.03, 2.0, 6), (0.03, 7.0, 6), (0.07, 3.0, 6), (0.07, 12.0, 3), (0.12, 3.0, 3)]


def _write_ace_scene(root, poses, focal):
    for sub in ("rgb", "poses", "calibration"):
        (root / sub).mkdir(parents=True)
    for i, pose in enumerate(poses):
        cv2.imwrite(str(root / "rgb" / f"f{i:03d}.color.png"), np.zeros((48, 64, 3), np.uint8))
        np.savetxt(root / "poses" / f"f{i:03d}.pose.txt", pose)
        (root / "calibration" / f"f{i:03d}.calibration.txt").write_text(f"{focal}\n")
    return load_scene(root)


def test_evaluate_poses_prints_and_writes_the_figures_of_known_errors(tmp_path, capsys):
    rng = np.random.default_rng(4)
    truth = _write_ace_scene(tmp_path / "gt", _trajectory(40, rng), 525.0)
    errors = [(m, d) for m, d, n in PERTURBATIONS for _ in range(n)] + [(0.0, 0.0)] * 2
    order = rng.permutation(40)  # groups interleaved along the trajectory
    perturbed = []
    for frame, index in zip(truth.frames, order, strict=True):
        metres, degrees = errors[index]
        direction = rng.normal(size=3)
        pose = frame.cam_to_world.copy()
        pose[:3, :3] = pose[:3, :3] @ _rotation(rng, degrees)
        pose[:3, 3] += metres * direction / np.linalg.norm(direction)
        perturbed.append(pose)
    # The estimate lives in another frame; the 14 exact cameras fix the alignment, since the
    # inlier threshold (1 cm) leaves out every perturbed one.
    estimate = _similar(perturbed, 0.5, _rotation(rng, 50), np.array([0.3, -2.0, 1.0]), rng)
    confidence = {38: 700, 39: 1000}  # not above the paper's 1000: unregistered, failures
    entries = [PoseEntry(f.name, p, 500.0, confidence.get(int(i), 4000))
               for f, p, i in zip(truth.frames, estimate, order, strict=True)]
    poses = write_poses_file(tmp_path / "poses_final.txt", entries)
    report = tmp_path / "evaluation.json"
    args = ["evaluate-poses", str(poses), str(tmp_path / "gt"), "--inlier-threshold", "0.01", "--json", str(report)]
    assert main(args) == 0

    # By hand over the 38 registered: 14 x 0, 12 x 3 cm, 9 x 7 cm, 3 x 12 cm; rotations
    # 14 x 0, 6 x 2, 9 x 3, 6 x 7, 3 x 12 deg. Within 5cm/5deg: 14 + 6; 10cm/10deg: 14 + 18.
    ate = np.sqrt((12 * 0.03**2 + 9 * 0.07**2 + 3 * 0.12**2) / 38)
    figures = json.loads(report.read_text())
    assert (figures["images"], figures["registered"], figures["registration_percent"]) == (40, 38, 95.0)
    # Tolerances of the pose file's digits (1e-6 in translation, 1e-8 in the quaternion).
    assert figures["alignment_inliers"] == 14 and figures["scale"] == pytest.approx(0.5, rel=1e-5)
    assert figures["ate_rmse_m"] == pytest.approx(ate, abs=1e-5)
    assert figures["median_translation_m"] == pytest.approx(0.03, abs=1e-5)
    assert figures["median_rotation_deg"] == pytest.approx(2.0, abs=1e-4)
    assert figures["percent_within"] == {"5cm/5deg": 50.0, "10cm/10deg": 80.0}
    assert figures["focal_error_percent"] == pytest.approx(100 * 25 / 525)
    header, _, values = capsys.readouterr().out.splitlines()[:3]
    table = dict(zip([c.strip() for c in header.strip("|").split("|")],
                     [v.strip() for v in values.strip("|").split("|")], strict=True))
    assert table["registered"] == "38/40 (95.0 %)" and table["ATE cm"] == f"{100 * ate:.1f}" == "5.1"
    assert table["median cm / deg"] == "3.0 / 2.00"
    assert (table["5cm/5deg"], table["10cm/10deg"], table["focal error %"]) == ("50.0", "80.0", "4.8")


def test_a_scannet_export_scores_every_nth_frame_against_its_own_poses(scannet_export, tmp_path):
    """ScanNet as the paper evaluates reconstructions: the export's (BundleFusion) poses are the
    ground truth, every Nth frame of those it tracked."""
    root = scannet_export(frames=9)
    truth = load_scene(root, frames="every:2")
    assert [f.name for f in truth.frames] == ["0.jpg", "3.jpg", "5.jpg", "7.jpg"], "frame 2 is untracked (inf)"
    rng = np.random.default_rng(2)
    estimate = _similar([f.cam_to_world for f in truth.frames], 2.0, _rotation(rng, 30), np.ones(3), rng)
    entries = [PoseEntry(f.name, pose, 300.0, 5000) for f, pose in zip(truth.frames, estimate, strict=True)]
    poses = write_poses_file(tmp_path / "poses_final.txt", entries)
    report = tmp_path / "evaluation.json"
    assert main(["evaluate-poses", str(poses), str(root), "--frames", "every:2", "--json", str(report)]) == 0
    figures = json.loads(report.read_text())
    assert (figures["images"], figures["registered"]) == (4, 4)
    assert figures["ate_rmse_m"] < 1e-5 and figures["scale"] == pytest.approx(2.0, rel=1e-5)
