import numpy as np
import pytest

from scrpriors.geometry import (
    PoseError,
    check_rigid,
    invert_pose,
    pose_errors,
    quaternion_to_rotation,
    rotation_to_quaternion,
)


def random_rotation(rng):
    q = rng.normal(size=4)
    return quaternion_to_rotation(q / np.linalg.norm(q))


def test_quaternion_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(50):
        rotation = random_rotation(rng)
        q = rotation_to_quaternion(rotation)
        assert q[0] >= 0
        np.testing.assert_allclose(quaternion_to_rotation(q), rotation, atol=1e-10)


def test_check_rigid_accepts_small_deviation_and_orthonormalises():
    rng = np.random.default_rng(1)
    pose = np.eye(4)
    pose[:3, :3] = random_rotation(rng) + rng.normal(scale=1e-4, size=(3, 3))
    fixed = check_rigid(pose, "x.txt")
    np.testing.assert_allclose(fixed[:3, :3].T @ fixed[:3, :3], np.eye(3), atol=1e-12)


@pytest.mark.parametrize("scale", [1.1, -1.0])
def test_check_rigid_rejects_scale_and_reflection_naming_the_file(scale):
    pose = np.eye(4)
    pose[0, 0] = scale
    with pytest.raises(PoseError, match="frame-7.pose.txt"):
        check_rigid(pose, "frame-7.pose.txt")


def test_pose_errors_of_known_offset():
    gt = np.eye(4)
    est = np.eye(4)
    est[:3, :3] = quaternion_to_rotation([np.cos(np.radians(2.5)), 0, 0, np.sin(np.radians(2.5))])
    est[:3, 3] = [0.03, 0.04, 0.0]
    rotation_deg, translation_m = pose_errors(est, gt)
    assert rotation_deg == pytest.approx(5.0)
    assert translation_m == pytest.approx(0.05)
    np.testing.assert_allclose(invert_pose(est) @ est, np.eye(4), atol=1e-12)
