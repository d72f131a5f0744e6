import numpy as np
import pytest

from scrpriors.data import DatasetError, load_scene
from scrpriors.data.ace_format import write_ace_split
from scrpriors.data.loader import select_frames
from scrpriors.data.poses_io import read_matrix
from scrpriors.data.seven_scenes import DEPTH_TO_RGB
from scrpriors.geometry import PoseError, invert_pose


def test_seven_scenes_original_layout_splits(data_dir):
    stairs = data_dir / "7scenes-stairs-mini" / "stairs"
    train = load_scene(stairs, split="train")
    test = load_scene(stairs, split="test")
    assert [f.name.split("/")[0] for f in train.frames] == ["seq-02"] * 3 + ["seq-03"] * 3
    assert [f.name.split("/")[0] for f in test.frames] == ["seq-01"] * 3 + ["seq-04"] * 3
    frame = train.frames[0]
    assert (frame.intrinsics.fx, frame.intrinsics.cx, frame.intrinsics.cy) == (525.0, 320.0, 240.0)
    depth_pose = read_matrix(stairs / "seq-02" / "frame-000000.pose.txt").reshape(4, 4)
    np.testing.assert_allclose(frame.cam_to_world, depth_pose @ invert_pose(DEPTH_TO_RGB), atol=1e-3)


def test_depth_registration_moves_a_patch_where_the_extrinsic_puts_it():
    """A near square (1 m) before a wall (3 m) in the depth image must appear in the RGB
    image where projecting its 3D points with d_to_rgb and f = 525 puts them."""
    from scrpriors.data.registration import DepthRegistration, register_depth
    from scrpriors.geometry import Intrinsics

    depth_k, rgb_k = Intrinsics.from_focal(585, 640, 480), Intrinsics.from_focal(525, 640, 480)
    depth = np.full((480, 640), 3.0, np.float32)
    depth[200:280, 400:480] = 1.0
    depth[0:10, 0:10] = 0.0
    registered = register_depth(depth, DepthRegistration(depth_k, DEPTH_TO_RGB), rgb_k)
    centre_d = np.array([(440 - 320) / 585, (240 - 240) / 585, 1.0])
    centre_rgb = DEPTH_TO_RGB[:3, :3] @ centre_d + DEPTH_TO_RGB[:3, 3]
    u = int(round(centre_rgb[0] / centre_rgb[2] * 525 + 320))
    v = int(round(centre_rgb[1] / centre_rgb[2] * 525 + 240))
    assert registered[v, u] == pytest.approx(centre_rgb[2], abs=1e-3)
    assert registered[240, 160] == pytest.approx(3.0, abs=0.02)
    assert abs(u - (320 + 120 * 525 / 585)) > 5, "the 2.5 cm baseline shifts the near patch visibly"


def test_seven_scenes_depth_reads_65535_as_invalid(data_dir):
    import cv2

    frame = load_scene(data_dir / "7scenes-stairs-mini" / "stairs").frames[0]
    raw_mm = cv2.imread(str(frame.depth.path), cv2.IMREAD_UNCHANGED)
    assert (raw_mm == 65535).any(), "fixture marks invalid depth with 65535"
    depth = frame.load_depth_m()
    assert depth.shape == (480, 640)
    assert 0 < depth.max() < 10.0, "65535 must be read as invalid, not 65 m"


def test_flat_kinect_folder_and_b100_split(data_dir):
    kitchen = data_dir / "7scenes-redkitchen"
    mapping = load_scene(kitchen, frames="blocks:100:even")
    query = load_scene(kitchen, frames="blocks:100:odd")
    assert len(mapping) == len(query) == 500
    assert mapping.frames[100].name == "frame-000200.color.jpg"
    assert query.frames[0].name == "frame-000100.color.jpg"
    depth = mapping.frames[0].load_depth_m()
    valid = depth[depth > 0]
    assert 0.5 < np.median(valid) < 4.0


def test_select_frames_specs():
    assert select_frames(10, "every:3") == [0, 3, 6, 9]
    assert select_frames(10, "every:3:1") == [1, 4, 7]
    assert select_frames(10, "blocks:2:odd") == [2, 3, 6, 7]
    assert select_frames(10, "range:8:20") == [8, 9]
    with pytest.raises(ValueError, match="unknown frame selection"):
        select_frames(10, "evens")


def test_ace_split_round_trip(data_dir, tmp_path):
    scene = load_scene(data_dir / "7scenes-stairs-mini" / "stairs", split="train")
    out = write_ace_split(scene, tmp_path / "train")
    back = load_scene(out)
    assert len(back) == len(scene) and back.has_depth
    for original, copy in zip(scene.frames, back.frames, strict=True):
        np.testing.assert_allclose(copy.cam_to_world, original.cam_to_world, atol=1e-8)
        assert copy.intrinsics == original.intrinsics
        assert np.abs(copy.load_depth_m() - original.load_depth_m()).max() <= 0.0005 + 1e-6
    assert not list(tmp_path.glob(".train*")), "no staging folder may be left behind"
    with pytest.raises(FileExistsError):
        write_ace_split(scene, out)


def _ace_split(root, count=2, pose_text=None):
    import cv2

    for sub in ("rgb", "poses", "calibration"):
        (root / sub).mkdir(parents=True)
    for i in range(count):
        cv2.imwrite(str(root / "rgb" / f"{i}.png"), np.zeros((48, 64, 3), np.uint8))
        (root / "poses" / f"{i}.txt").write_text(pose_text or "1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
        (root / "calibration" / f"{i}.txt").write_text("50\n")
    return root


def test_bad_pose_error_names_file(tmp_path):
    root = _ace_split(tmp_path / "s", pose_text="2 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    with pytest.raises(PoseError, match=r"poses/0\.txt.*not a rotation"):
        load_scene(root)


def test_empty_and_mismatched_folders_are_explained(tmp_path):
    root = _ace_split(tmp_path / "s")
    (root / "poses" / "1.txt").unlink()
    with pytest.raises(DatasetError, match=r"poses: no file for 1\.png"):
        load_scene(root)
    empty = _ace_split(tmp_path / "e", count=0)
    with pytest.raises(DatasetError, match="no images found"):
        load_scene(empty)
    with pytest.raises(DatasetError, match="not a readable scene folder"):
        load_scene(tmp_path)


def test_scannet_export_is_read_with_registered_depth_skipping_untracked_frames(scannet_export):
    from conftest import TILTED_PLANE

    root = scannet_export()
    scene = load_scene(root)
    assert [f.name for f in scene.frames] == ["0.jpg", "1.jpg", "3.jpg", "4.jpg", "5.jpg"]
    frame = scene.frames[2]
    k = frame.intrinsics
    assert (k.width, k.height, k.fx, k.cx) == (320, 240, 300.0, 176.0)
    depth_m = frame.load_depth_m()
    assert depth_m.shape == (240, 320) and (depth_m > 0).mean() > 0.2
    v, u = np.nonzero(depth_m)
    cam = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u, float)], 1) * depth_m[v, u, None]
    world = cam @ frame.cam_to_world[:3, :3].T + frame.cam_to_world[:3, 3]
    normal, offset = TILTED_PLANE
    assert np.percentile(np.abs(world @ normal - offset), 95) < 0.03
