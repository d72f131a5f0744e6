"""Exports round-trip: COLMAP through pycolmap, transforms.json back to the same poses and
images wherever the folders move, the PLY through plyfile; `reconstruct`'s outputs hold only
the images registered by the paper's criterion, with the intrinsics of the stored images."""

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pycolmap
import pytest
import torch
from PIL import Image
from plyfile import PlyData

from scrpriors.data.image_folder import read_image_folder
from scrpriors.data.synthetic.pointcloud import read_points
from scrpriors.data.synthetic.trajectory import look_at_pose
from scrpriors.export.colmap import ColmapImage, write_colmap_text
from scrpriors.export.nerfstudio import NerfstudioFrame, write_transforms
from scrpriors.export.ply import write_ply
from scrpriors.geometry import Intrinsics, invert_pose
from scrpriors.nets.encoder import EncoderIdentity
from scrpriors.nets.head import Head
from scrpriors.sfm.config import ReconstructConfig
from scrpriors.sfm.inputs import prepare_input
from scrpriors.sfm.outputs import write_outputs
from scrpriors.sfm.poses_file import PAPER_MIN_CONFIDENCE, read_poses_file
from scrpriors.sfm.registration import ImagePoints, Registration
from scrpriors.sfm.rounds import RoundRecord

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


def test_transforms_json_paths_stay_valid_when_the_folders_move(tmp_path):
    project = tmp_path / "project"
    (project / "photos").mkdir(parents=True)
    rng = np.random.default_rng(0)
    frames = []
    for i, pose in enumerate(_poses(3)):
        image = project / "photos" / f"{i:03d}.png"
        cv2.imwrite(str(image), rng.integers(0, 255, (48, 64, 3), dtype=np.uint8))
        frames.append(NerfstudioFrame(i, image, pose, K))
    write_transforms(project / "out" / "transforms.json", frames, None)
    moved = tmp_path / "elsewhere" / "project"
    shutil.copytree(project, moved)
    shutil.rmtree(project)
    transforms = json.loads((moved / "out" / "transforms.json").read_text())
    for frame, entry in zip(frames, transforms["frames"], strict=True):
        assert entry["file_path"] == f"../photos/{frame.image_path.name}"
        # nerfstudio reads the image at the folder of transforms.json joined with file_path.
        found = moved / "out" / entry["file_path"]
        assert found.read_bytes() == (moved / "photos" / frame.image_path.name).read_bytes()
    assert transforms["train_filenames"] == [e["file_path"] for e in transforms["frames"]]


def test_point_cloud_ply_holds_exactly_xyz_and_uchar_rgb(tmp_path):
    rng = np.random.default_rng(0)
    points = rng.normal(size=(50, 3)).astype(np.float32)
    colours = rng.integers(0, 256, (50, 3), dtype=np.uint8)
    path = write_ply(tmp_path / "cloud.ply", points, colours)
    vertex = PlyData.read(str(path))["vertex"]
    assert [p.name for p in vertex.properties] == ["x", "y", "z", "red", "green", "blue"]
    assert [vertex[n].dtype for n in ("x", "red")] == [np.dtype("float32"), np.dtype("uint8")]
    np.testing.assert_array_equal(np.stack([vertex[n] for n in "xyz"], 1), points)
    np.testing.assert_array_equal(np.stack([vertex[n] for n in ("red", "green", "blue")], 1), colours)
    np.testing.assert_array_equal(read_points(path), points)  # as the diffusion prior reads synth's points.ply
    with pytest.raises(TypeError, match="uint8"):
        write_ply(tmp_path / "floats.ply", points, colours / 255.0)


def _portrait_reconstruction(tmp_path: Path, inliers: list[int], focal: float, focal_factor: float) -> Path:
    """`write_outputs` of images stored at 1080x1920 (mapping works on smaller copies), one pose
    and 20 confident points per image, with the given inlier counts."""
    photos = tmp_path / "photos"
    photos.mkdir()
    for i in range(len(inliers)):
        Image.new("RGB", (1080, 1920), (40 * i, 90, 200)).save(photos / f"{i:03d}.png")
    inputs = prepare_input(read_image_folder(photos), focal=focal)
    rng = np.random.default_rng(1)
    poses = _poses(len(inliers))
    points = []
    for pose in poses:
        local = np.stack([rng.uniform(-1, 1, 20), rng.uniform(-1, 1, 20), rng.uniform(2, 4, 20)], 1)
        points.append(ImagePoints(rng.uniform(0, 1080, (20, 2)), local @ pose[:3, :3].T + pose[:3, 3],
                                  rng.integers(0, 256, (20, 3), dtype=np.uint8)))
    registration = Registration(np.stack([invert_pose(p) for p in poses]), np.array(inliers), points)
    config = ReconstructConfig(registration_confidence=500)
    history = [RoundRecord(0, 1, 3, focal, 10, 1.0), RoundRecord(1, 3, 3, focal * focal_factor, 10, 1.0)]
    out = tmp_path / "out"
    write_outputs(out, inputs, registration, focal_factor, Head(torch.zeros(3)),
                  EncoderIdentity("random:0", "0" * 64), config, history, np.zeros(len(inliers), bool))
    return out


def test_outputs_hold_the_papers_registered_images_with_the_stored_images_intrinsics(tmp_path):
    # 700 inliers pass the rounds' selection (500) but not the paper's registration (1000).
    out = _portrait_reconstruction(tmp_path, [5000, 700, 1500, 1000], focal=1400.0, focal_factor=1.1)
    assert PAPER_MIN_CONFIDENCE == 1000
    assert [e.confidence for e in read_poses_file(out / "poses_final.txt")] == [5000, 700, 1500, 1000]
    transforms = json.loads((out / "transforms.json").read_text())
    assert [Path(f["file_path"]).name for f in transforms["frames"]] == ["000.png", "002.png"]
    for entry in [transforms, *transforms["frames"]]:
        assert (entry["w"], entry["h"]) == (1080, 1920)
        assert entry["fl_x"] == entry["fl_y"] == pytest.approx(1540.0)
        assert (entry["cx"], entry["cy"]) == (540.0, 960.0)
    for entry in transforms["frames"]:
        assert Image.open(out / entry["file_path"]).size == (entry["w"], entry["h"])
    model = pycolmap.Reconstruction(str(out / "colmap"))
    assert sorted(i.name for i in model.images.values()) == ["000.png", "002.png"]
    camera = next(iter(model.cameras.values()))
    assert (camera.width, camera.height) == (1080, 1920)
    np.testing.assert_allclose(camera.params, [1540.0, 1540.0, 540.0, 960.0])
    assert PlyData.read(str(out / "point_cloud.ply"))["vertex"].count == 40
    assert json.loads((out / "reconstruction.json").read_text())["registered"] == 2
    summary = (out / "summary.md").read_text()
    assert "2 of 4 images registered" in summary and "more than 1000 inliers" in summary
    assert "above 500 inliers after" in summary, "the rounds' own selection is named as such"
