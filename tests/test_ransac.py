import numpy as np
import pytest

from scrpriors.geometry import Intrinsics, invert_pose, pose_errors, quaternion_to_rotation
from scrpriors.localize.ransac import RansacConfig, estimate_pose


def synthetic_correspondences(outlier_fraction, rng):
    k = Intrinsics.from_focal(525.0, 640, 480)
    cam_to_world = np.eye(4)
    cam_to_world[:3, :3] = quaternion_to_rotation([0.95, 0.1, 0.2, -0.1])
    cam_to_world[:3, 3] = [0.4, -0.3, 1.2]
    v, u = np.mgrid[4:480:8, 4:640:8]
    pixels = np.stack([u.ravel(), v.ravel()], 1).astype(float)
    depth = rng.uniform(1.0, 4.0, len(pixels))
    cam = np.stack([(pixels[:, 0] - 320) / 525 * depth, (pixels[:, 1] - 240) / 525 * depth, depth], 1)
    world = cam @ cam_to_world[:3, :3].T + cam_to_world[:3, 3]
    outliers = rng.random(len(world)) < outlier_fraction
    world[outliers] += rng.normal(scale=1.0, size=(outliers.sum(), 3))
    world[~outliers] += rng.normal(scale=0.003, size=((~outliers).sum(), 3))
    return pixels, world, k, cam_to_world, int((~outliers).sum())


@pytest.mark.parametrize("solver", ["poselib", "dsac"])
def test_solvers_recover_the_pose_among_outliers(solver):
    rng = np.random.default_rng(0)
    pixels, world, k, cam_to_world, true_inliers = synthetic_correspondences(0.7, rng)
    estimate = estimate_pose(pixels, world, k, RansacConfig(solver=solver))
    rotation_deg, translation_m = pose_errors(estimate.cam_to_world, cam_to_world)
    assert rotation_deg < 0.25 and translation_m < 0.01
    assert abs(estimate.inliers - true_inliers) < 0.05 * true_inliers
    np.testing.assert_allclose(invert_pose(invert_pose(estimate.cam_to_world)), estimate.cam_to_world)


def test_poselib_scored_on_a_subset_counts_inliers_among_all_points():
    rng = np.random.default_rng(1)
    pixels, world, k, cam_to_world, true_inliers = synthetic_correspondences(0.7, rng)
    estimate = estimate_pose(pixels, world, k, RansacConfig(scored_points=1000))
    rotation_deg, translation_m = pose_errors(estimate.cam_to_world, cam_to_world)
    assert rotation_deg < 0.25 and translation_m < 0.01
    assert len(pixels) > 4 * 1000 and abs(estimate.inliers - true_inliers) < 0.05 * true_inliers
