import numpy as np

from scrpriors.geometry import Intrinsics, invert_pose, quaternion_to_rotation
from scrpriors.mapping.augment import augment_view
from scrpriors.mapping.config import MappingConfig


def project(k: Intrinsics, cam_to_world, point_w):
    point_c = invert_pose(cam_to_world)[:3] @ np.append(point_w, 1.0)
    return np.array([k.fx * point_c[0] / point_c[2] + k.cx, k.fy * point_c[1] / point_c[2] + k.cy])


def test_augmented_pose_and_intrinsics_see_the_pixel_where_the_warped_image_put_it():
    """A bright dot drawn where a world point projects must land, after augmentation, where
    the augmented pose and intrinsics project that point."""
    rng = np.random.default_rng(3)
    k = Intrinsics.from_focal(525.0, 640, 480)
    cam_to_world = np.eye(4)
    cam_to_world[:3, :3] = quaternion_to_rotation([0.9, 0.1, -0.2, 0.3])
    cam_to_world[:3, 3] = [0.5, -0.2, 1.0]
    point_w = cam_to_world[:3] @ np.array([0.3, -0.2, 2.0, 1.0])
    u, v = np.round(project(k, cam_to_world, point_w)).astype(int)
    gray = np.zeros((480, 640), np.float32)
    gray[v - 2 : v + 3, u - 2 : u + 3] = 1.0
    config = MappingConfig(aug_brightness=0.0, aug_contrast=0.0)
    for _ in range(5):
        view = augment_view(gray, None, k, cam_to_world, config, rng)
        expected = project(view.intrinsics, view.cam_to_world, point_w)
        rows, cols = np.nonzero(view.gray_hw > 0.5)
        found = np.array([cols.mean(), rows.mean()])
        assert np.linalg.norm(found - expected) < 2.0
        assert view.gray_hw.shape[0] % 8 == 0 and view.gray_hw.shape[1] % 8 == 0
