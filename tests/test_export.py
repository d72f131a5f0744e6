"""Exports round-trip: COLMAP through pycolmap, transforms.json back to the same poses."""

import json

import numpy as np
import pycolmap

from scrpriors.data.synthetic.trajectory import look_at_pose
from scrpriors.export.colmap import ColmapImage, write_colmap_text
from scrpriors.export.nerfstudio import NerfstudioFrame, write_transforms
from scrpriors.geometry import Intrinsics, invert_pose

K = Intrinsics(500.0, 505.0, 321.0, 239.0, 640, 480)


def _poses(count):
    return [look_at_pose(np.array([np.cos(i), np.sin(i), 1.4]), i + 2.0, -0.2, 0.05 * i) for i in range(count)]


def _projected(cam_to_world, points_k3):
    cam = (points_k3 - cam_to_world[:3, 3]) @ cam_to_world[:3, :3]
    return np.stack([cam[:, 0] / cam[:, 2] * K.fx + K.cx, cam[:, 1] / cam[:, 2] * K.fy + K.cy], 1)


def test_colmap_model_loads_in_pycolmap_with_our_poses_and_points(tmp_path):
    rng = np.random.default_rng(0)
    images = []
    for i, pose in enumerate(_poses(4)):
        local = np.stack([rng.uniform(-1, 1, 30), rng.uniform(-0.7, 0.7, 30), rng.uniform(2, 4, 30)], 1)
        coords = local @ pose[:3, :3].T + pose[:3, 3]
        colours = rng.integers(0, 256, (30, 3), dtype=np.uint8)
        images.append(ColmapImage(f"frame-{i:06d}.color.jpg", pose, K, _projected(pose, coords), coords, colours))
    folder = write_colmap_text(tmp_path / "colmap", images)
    model = pycolmap.Reconstruction(str(folder))
    assert model.num_images() == 4 and model.num_cameras() == 1 and model.num_points3D() == 120
    camera = next(iter(model.cameras.values()))
    np.testing.assert_allclose(camera.params, [K.fx, K.fy, K.cx, K.cy])
    for image in model.images.values():
        ours = next(x for x in images if x.name == image.name)
        world_to_cam = np.eye(4)
        world_to_cam[:3] = image.cam_from_world().matrix()
        np.testing.assert_allclose(world_to_cam, invert_pose(ours.cam_to_world), atol=1e-6)
        for point2d in image.points2D:
            point = model.points3D[point2d.point3D_id]
            projected = camera.img_from_cam(image.cam_from_world() * point.xyz)
            np.testing.assert_allclose(projected, point2d.xy, atol=0.02)


def test_transforms_json_holds_opengl_poses_and_acezero_split(tmp_path):
    poses = _poses(10)
    frames = [NerfstudioFrame(i, tmp_path / f"{i:03d}.png", pose, K) for i, pose in enumerate(poses) if i != 7]
    path = write_transforms(tmp_path / "transforms.json", frames, "point_cloud.ply")
    transforms = json.loads(path.read_text())
    assert transforms["ply_file_path"] == "point_cloud.ply" and len(transforms["frames"]) == 9
    flip = np.diag([1.0, -1.0, -1.0, 1.0])
    for frame, entry in zip(frames, transforms["frames"], strict=True):
        opengl = np.array(entry["transform_matrix"])
        np.testing.assert_allclose(opengl @ flip, frame.cam_to_world, atol=1e-12)
        forward_opengl = -opengl[:3, 2]
        np.testing.assert_allclose(forward_opengl, frame.cam_to_world[:3, 2], atol=1e-12)
    assert [p.endswith("004.png") for p in transforms["test_filenames"]] == [True]
    assert len(transforms["train_filenames"]) == 8
