"""The dataset readers that `load_scene` recognises by their published layouts: COLMAP
projects, Cambridge Landmarks, 12-Scenes, videos and Indoor6, each on a small fixture
written in that layout (file names, pose conventions, intrinsics files)."""

from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import TILTED_PLANE, plane_depth_m

from scrpriors.data import DatasetError, load_scene
from scrpriors.data.ace_format import write_ace_split

QUARTER_TURN_ABOUT_Y = np.array([np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0])
"""World-to-camera rotation (qw qx qy qz) of QUARTER_TURN_MATRIX: the camera looks along world -x."""
QUARTER_TURN_MATRIX = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
WORLD_TO_CAM_T = np.array([1.0, 2.0, 3.0])
CENTRE = np.array([3.0, -2.0, -1.0])
"""-R^T t of that rotation and translation, worked out by hand."""
OPTICAL_AXIS = np.array([-1.0, 0.0, 0.0])


def _write_image(path: Path, width: int, height: int, seed: int = 0) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    texture = rng.integers(0, 255, (max(height // 8, 1), max(width // 8, 1), 3), dtype=np.uint8)
    assert cv2.imwrite(str(path), cv2.resize(texture, (width, height), interpolation=cv2.INTER_NEAREST))


def _assert_looks_along_minus_x_from_centre(cam_to_world: np.ndarray) -> None:
    np.testing.assert_allclose(cam_to_world[:3, 3], CENTRE, atol=1e-6)
    np.testing.assert_allclose(cam_to_world[:3, 2], OPTICAL_AXIS, atol=1e-6)


# --- COLMAP -----------------------------------------------------------------------------------


def _write_colmap_text(model: Path, cameras: list[str], images: list[tuple]) -> None:
    """cameras.txt, images.txt and points3D.txt as COLMAP writes them (no observations)."""
    model.mkdir(parents=True)
    (model / "cameras.txt").write_text(
        "# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
        f"# Number of cameras: {len(cameras)}\n" + "".join(f"{line}\n" for line in cameras)
    )
    lines = [
        "# Image list with two lines of data per image:",
        "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
        "#   POINTS2D[] as (X, Y, POINT3D_ID)",
    ]
    for image_id, (quaternion, translation, camera_id, name) in enumerate(images, 1):
        values = " ".join(f"{v:.12g}" for v in (*quaternion, *translation))
        lines += [f"{image_id} {values} {camera_id} {name}", ""]
    (model / "images.txt").write_text("\n".join(lines) + "\n")
    (model / "points3D.txt").write_text(
        "# 3D point list with one line of data per point:\n"
        "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n"
    )


@pytest.fixture
def colmap_project(tmp_path):
    """ROOT/images/ with ROOT/sparse/0/ a text model: a PINHOLE camera (fx != fy, principal
    point off-centre) and a SIMPLE_RADIAL one whose distortion is zero."""
    root = tmp_path / "project"
    _write_image(root / "images" / "a.png", 64, 48, seed=1)
    _write_image(root / "images" / "sub" / "b.png", 64, 48, seed=2)
    _write_colmap_text(
        root / "sparse" / "0",
        ["1 PINHOLE 64 48 50 52 30 25", "2 SIMPLE_RADIAL 64 48 48 32 24 0"],
        [(QUARTER_TURN_ABOUT_Y, WORLD_TO_CAM_T, 2, "sub/b.png"), ((1, 0, 0, 0), (0.1, 0.2, 0.3), 1, "a.png")],
    )
    return root


def test_colmap_text_model_poses_are_inverted_and_intrinsics_kept(colmap_project):
    scene = load_scene(colmap_project)
    assert [frame.name for frame in scene.frames] == ["a.png", "sub/b.png"]
    a, b = scene.frames
    assert (a.intrinsics.fx, a.intrinsics.fy, a.intrinsics.cx, a.intrinsics.cy) == (50, 52, 30, 25)
    np.testing.assert_allclose(a.cam_to_world[:3, 3], [-0.1, -0.2, -0.3], atol=1e-9)
    assert (b.intrinsics.fx, b.intrinsics.fy, b.intrinsics.cx) == (48, 48, 32)
    _assert_looks_along_minus_x_from_centre(b.cam_to_world)
    assert b.image_path == colmap_project / "images" / "sub" / "b.png"


def test_colmap_binary_model_in_sparse_as_image_undistorter_writes_it(colmap_project, tmp_path):
    import pycolmap

    undistorted = tmp_path / "dense"
    (undistorted / "sparse").mkdir(parents=True)
    (colmap_project / "images").rename(undistorted / "images")
    pycolmap.Reconstruction(colmap_project / "sparse" / "0").write_binary(undistorted / "sparse")
    assert not list((undistorted / "sparse").glob("*.txt"))
    scene = load_scene(undistorted, layout="colmap")
    assert [frame.name for frame in scene.frames] == ["a.png", "sub/b.png"]
    _assert_looks_along_minus_x_from_centre(scene.frames[1].cam_to_world)


def test_colmap_distorting_camera_is_refused_with_the_way_to_undistort(tmp_path):
    root = tmp_path / "project"
    _write_image(root / "images" / "a.png", 64, 48)
    camera = "1 OPENCV 64 48 50 50 32 24 0.1 0 0 0"
    _write_colmap_text(root / "sparse" / "0", [camera], [((1, 0, 0, 0), (0, 0, 0), 1, "a.png")])
    with pytest.raises(DatasetError, match=r"camera 1 is OPENCV with parameters.*colmap image_undistorter"):
        load_scene(root)


def test_colmap_images_of_another_size_than_the_camera_are_refused(colmap_project):
    _write_image(colmap_project / "images" / "a.png", 32, 24)
    with pytest.raises(DatasetError, match=r"a\.png: 32x24, but its COLMAP camera 1 .* is 64x48"):
        load_scene(colmap_project)


# --- Cambridge Landmarks ----------------------------------------------------------------------

CAMBRIDGE_HEADER = "Visual Landmark Dataset V1\nImageFile, Camera Position [X Y Z W P Q R]\n\n"


@pytest.fixture
def cambridge_scene(tmp_path):
    """A scene as its zip unpacks: dataset_train.txt / dataset_test.txt (3 header lines,
    `seqN/frameXXXXX.png X Y Z W P Q R`) and reconstruction.nvm naming the images .jpg.
    frame00003 is missing from the NVM and frame00004 is an SfM outlier (100 km away)."""
    root = tmp_path / "KingsCollege"
    wpqr = " ".join(map(str, QUARTER_TURN_ABOUT_Y))
    identity = "1 0 0 0"
    train = {
        "seq1/frame00001.png": f"3 -2 -1 {wpqr}",
        "seq1/frame00002.png": f"0.5 0 0 {identity}",
        "seq1/frame00003.png": f"1 0 0 {identity}",
        "seq1/frame00004.png": f"100000 0 0 {identity}",
    }
    test = {"seq2/frame00001.png": f"0 1 0 {identity}"}
    for name in (*train, *test):
        _write_image(root / name, 192, 108)
    for split, lines in (("train", train), ("test", test)):
        (root / f"dataset_{split}.txt").write_text(CAMBRIDGE_HEADER + "".join(f"{n} {v}\n" for n, v in lines.items()))
    nvm = [("seq1/frame00001.jpg", 160.5), ("seq1/frame00002.jpg", 161.5), ("seq1/frame00004.jpg", 162.0),
           ("seq2/frame00001.jpg", 163.0)]
    cameras = "".join(f"{name} {f} 1 0 0 0 0 0 0 -0.01 0\n" for name, f in nvm)
    (root / "reconstruction.nvm").write_text(f"NVM_V3 \n\n{len(nvm)}\n{cameras}\n0\n\n0\n")
    return root


def test_cambridge_poses_are_camera_centres_with_world_to_camera_quaternions(cambridge_scene):
    train = load_scene(cambridge_scene)
    assert [frame.name for frame in train.frames] == ["seq1/frame00001.png", "seq1/frame00002.png"]
    _assert_looks_along_minus_x_from_centre(train.frames[0].cam_to_world)
    k = train.frames[0].intrinsics
    assert (k.fx, k.fy, k.cx, k.cy, k.width, k.height) == (160.5, 160.5, 96, 54, 192, 108)
    assert train.frames[1].intrinsics.fx == 161.5
    test = load_scene(cambridge_scene, split="test")
    assert [frame.name for frame in test.frames] == ["seq2/frame00001.png"]
    assert test.frames[0].intrinsics.fx == 163.0


def test_cambridge_without_its_nvm_is_refused(cambridge_scene):
    (cambridge_scene / "reconstruction.nvm").unlink()
    with pytest.raises(DatasetError, match=r"reconstruction\.nvm: not found.*focal lengths"):
        load_scene(cambridge_scene)


# --- 12-Scenes --------------------------------------------------------------------------------

TWELVE_COLOR_K = (289.575, 288.3825, 162.25, 120.875)
"""apt1's colour K (1158.3, 1153.53, 649, 483.5) for a quarter-size 324x242 image."""
TWELVE_DEPTH_K = (143.0, 143.0, 80.0, 60.0)


def _info_matrix(fx: float, fy: float, cx: float, cy: float) -> str:
    return f"{fx} 0 {cx} 0 0 {fy} {cy} 0 0 0 1 0 0 0 0 1 "


@pytest.fixture
def twelve_scenes_scene(tmp_path):
    """apt1/kitchen at quarter size: info.txt with the published keys, split.txt with
    sequence0 (frames 0-1) as test, data/ frames 0-5 of the tilted plane, frame 3 lost by
    tracking (MSVC's '-1.#INF', as the capture software on Windows writes infinity)."""
    root = tmp_path / "apt1" / "kitchen"
    (root / "data").mkdir(parents=True)
    (root / "info.txt").write_text(
        "m_versionNumber = 2\nm_sensorName = StructureSensor\nm_colorWidth = 324\nm_colorHeight = 242\n"
        "m_depthWidth = 160\nm_depthHeight = 120\nm_depthShift = 1000\n"
        f"m_calibrationColorIntrinsic = {_info_matrix(*TWELVE_COLOR_K)}\n"
        "m_calibrationColorExtrinsic = 1 0 0 -0 0 1 0 -0 0 0 1 -0 0 0 0 1 \n"
        f"m_calibrationDepthIntrinsic = {_info_matrix(*TWELVE_DEPTH_K)}\n"
        "m_calibrationDepthExtrinsic = 1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1 \nm_frames.size = 6\n"
    )
    (root / "split.txt").write_text("sequence0 [frames=2]  [start=0 ; end=1]\nsequence1 [frames=4]  [start=2 ; end=5]")
    fx, fy, cx, cy = TWELVE_DEPTH_K
    k_depth = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
    for i in range(6):
        stem = root / "data" / f"frame-{i:06d}"
        pose = np.eye(4)
        pose[:3, 3] = [0.1 * i, 0.05 * i, 0.0]
        _write_image(stem.with_name(stem.name + ".color.jpg"), 324, 242, seed=i)
        depth_mm = np.round(plane_depth_m(pose, k_depth, 160, 120) * 1000).astype(np.uint16)
        cv2.imwrite(str(stem.with_name(stem.name + ".depth.png")), depth_mm)
        lines = ["-1.#INF -1.#INF -1.#INF -1.#INF"] * 4 if i == 3 else [" ".join(f"{v:g}" for v in row) for row in pose]
        stem.with_name(stem.name + ".pose.txt").write_text("\n".join(lines) + "\n")
    return root


def test_twelve_scenes_split_intrinsics_and_lost_frames(twelve_scenes_scene):
    test = load_scene(twelve_scenes_scene, split="test")
    train = load_scene(twelve_scenes_scene)
    assert [frame.name for frame in test.frames] == ["data/frame-000000.color.jpg", "data/frame-000001.color.jpg"]
    assert [frame.name for frame in train.frames] == [f"data/frame-00000{i}.color.jpg" for i in (2, 4, 5)]
    k = train.frames[0].intrinsics
    assert (k.fx, k.fy, k.cx, k.cy, k.width, k.height) == (*TWELVE_COLOR_K, 324, 242)
    np.testing.assert_allclose(train.frames[1].cam_to_world[:3, 3], [0.4, 0.2, 0.0])


def test_twelve_scenes_depth_is_registered_onto_the_colour_image(twelve_scenes_scene):
    frame = load_scene(twelve_scenes_scene).frames[1]
    k = frame.intrinsics
    depth_m = frame.load_depth_m()
    assert depth_m.shape == (242, 324) and (depth_m > 0).mean() > 0.2
    v, u = np.nonzero(depth_m)
    cam = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u, float)], 1) * depth_m[v, u, None]
    world = cam @ frame.cam_to_world[:3, :3].T + frame.cam_to_world[:3, 3]
    normal, offset = TILTED_PLANE
    assert np.percentile(np.abs(world @ normal - offset), 95) < 0.03


def test_twelve_scenes_names_match_the_pseudo_ground_truth(twelve_scenes_scene, tmp_path):
    """The SfM pseudo ground truth names frames data/frame-XXXXXX.color.jpg and lists a focal."""
    listed = tmp_path / "apt1_kitchen_test.txt"
    listed.write_text(
        "data/frame-000000.color.jpg 0.398052 0.637407 0.5916 -0.29202 2.817093 2.562918 -0.871785 1167.8\n"
        "data/frame-000001.color.jpg 1 0 0 0 0 0 0 1167.8\n"
    )
    scene = load_scene(twelve_scenes_scene, split="test", pose_list=listed)
    assert scene.frames[0].intrinsics.fx == 1167.8
    np.testing.assert_allclose(scene.frames[1].cam_to_world, np.eye(4), atol=1e-12)


def test_twelve_scenes_extrinsics_other_than_identity_are_refused(twelve_scenes_scene):
    info = twelve_scenes_scene / "info.txt"
    key = "m_calibrationDepthExtrinsic = "
    info.write_text(info.read_text().replace(f"{key}1 0 0 0", f"{key}1 0 0 0.02"))
    with pytest.raises(DatasetError, match="m_calibrationDepthExtrinsic is not the identity"):
        load_scene(twelve_scenes_scene)


# --- Indoor6 ----------------------------------------------------------------------------------


@pytest.fixture
def indoor6_scene(tmp_path):
    """scene1/images/image-XXXXXX.color.jpg with .pose.txt (3x4 world-to-camera) and
    .intrinsics.txt ('W H f cx cy'), and scene1_{train,val,test}.txt."""
    root = tmp_path / "scene1"
    for i, rotation in enumerate((QUARTER_TURN_MATRIX, np.eye(3), np.eye(3))):
        stem = root / "images" / f"image-{i:06d}"
        _write_image(stem.with_name(stem.name + ".color.jpg"), 128, 72, seed=i)
        world_to_cam = np.hstack([rotation, WORLD_TO_CAM_T[:, None]])
        np.savetxt(stem.with_name(stem.name + ".pose.txt"), world_to_cam)
        stem.with_name(stem.name + ".intrinsics.txt").write_text(f"128 72 {100 + i} 63.5 36.5\n")
    for split, numbers in (("train", (0, 1)), ("val", (2,)), ("test", (2,))):
        (root / f"scene1_{split}.txt").write_text("".join(f"image-{i:06d}.color.jpg\n" for i in numbers))
    return root


def test_indoor6_world_to_camera_poses_and_one_line_intrinsics(indoor6_scene):
    train = load_scene(indoor6_scene)
    assert [frame.name for frame in train.frames] == ["image-000000.color.jpg", "image-000001.color.jpg"]
    _assert_looks_along_minus_x_from_centre(train.frames[0].cam_to_world)
    k = train.frames[1].intrinsics
    assert (k.fx, k.fy, k.cx, k.cy, k.width, k.height) == (101, 101, 63.5, 36.5, 128, 72)
    assert [frame.name for frame in load_scene(indoor6_scene, split="test").frames] == ["image-000002.color.jpg"]


# --- converting every posed reader's scene to an ACE split ------------------------------------


@pytest.mark.parametrize(
    "fixture, split", [("colmap_project", "train"), ("cambridge_scene", "train"), ("twelve_scenes_scene", "train"),
                       ("indoor6_scene", "train")]
)
def test_convert_writes_an_ace_split_with_the_same_poses_and_intrinsics(fixture, split, request, tmp_path):
    scene = load_scene(request.getfixturevalue(fixture), split=split)
    back = load_scene(write_ace_split(scene, tmp_path / "ace"))
    assert len(back) == len(scene) and back.has_depth == scene.has_depth
    for frame, read in zip(scene.frames, back.frames, strict=True):
        np.testing.assert_allclose(read.cam_to_world, frame.cam_to_world, atol=1e-8)
        assert read.intrinsics == frame.intrinsics
    if scene.has_depth:
        np.testing.assert_allclose(back.frames[0].load_depth_m(), scene.frames[0].load_depth_m(), atol=5e-4)


# --- videos -----------------------------------------------------------------------------------


def _write_video(path: Path, brightness: list[int]) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10, (64, 48))
    assert writer.isOpened()
    for value in brightness:
        writer.write(np.full((48, 64, 3), value, np.uint8))
    writer.release()
    return path


def _brightness(path: Path) -> float:
    return float(cv2.imread(str(path)).mean())


def test_video_frames_selected_are_extracted_beside_it_and_reused(tmp_path):
    video = _write_video(tmp_path / "walk.mp4", [20 * i for i in range(12)])
    scene = load_scene(video, frames="every:4")
    cache = tmp_path / "walk.mp4.frames"
    assert [frame.name for frame in scene.frames] == ["frame-000000.jpg", "frame-000004.jpg", "frame-000008.jpg"]
    assert sorted(p.name for p in cache.glob("*.jpg")) == [frame.name for frame in scene.frames], "no other frame"
    assert [round(_brightness(frame.image_path) / 20) for frame in scene.frames] == [0, 4, 8]
    assert not scene.calibrated and not scene.has_poses
    k = scene.frames[0].intrinsics
    assert (k.width, k.height) == (64, 48) and k.fx == pytest.approx(0.7 * 80)
    written = (cache / "frame-000004.jpg").stat().st_mtime_ns
    again = load_scene(video, frames="every:2")
    assert len(again) == 6 and (cache / "frame-000004.jpg").stat().st_mtime_ns == written


def test_a_changed_video_replaces_its_cached_frames(tmp_path):
    video = _write_video(tmp_path / "walk.mp4", [20 * i for i in range(12)])
    load_scene(video, frames="every:4")
    _write_video(video, [240 - 20 * i for i in range(13)])
    scene = load_scene(video, frames="range:4:5")
    assert round(_brightness(scene.frames[0].image_path) / 20) == 8
    assert sorted(p.name for p in (tmp_path / "walk.mp4.frames").glob("*.jpg")) == ["frame-000004.jpg"]


def test_video_frames_are_reconstruction_input(tmp_path):
    from scrpriors.sfm.inputs import prepare_input

    inputs = prepare_input(load_scene(_write_video(tmp_path / "walk.mov", [10 * i for i in range(6)])))
    assert len(inputs) == 6 and not inputs.focal_known


def test_a_file_that_is_not_a_video_is_refused(tmp_path):
    notes = tmp_path / "notes.txt"
    notes.write_text("not a scene")
    with pytest.raises(DatasetError, match="a file, but not a video file"):
        load_scene(notes)
