from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from scrpriors.cli import main
from scrpriors.data.loader import load_scene
from scrpriors.data.pose_list import apply_pose_list, read_pose_list
from scrpriors.data.scene import DatasetError
from scrpriors.geometry import quaternion_to_rotation
from scrpriors.localize.pose_file import world_to_cam_fields


def _random_poses(count: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    poses = []
    for _ in range(count):
        pose = np.eye(4)
        pose[:3, :3] = quaternion_to_rotation(rng.normal(size=4))
        pose[:3, 3] = rng.uniform(-3, 3, size=3)
        poses.append(pose)
    return poses


def _write_list(path: Path, names: list[str], poses: list[np.ndarray], focals: list[float | None]) -> Path:
    lines = ["# name qw qx qy qz tx ty tz f (world-to-camera)"]
    for name, pose, focal in zip(names, poses, focals, strict=True):
        lines.append(f"{name} {world_to_cam_fields(pose)}" + ("" if focal is None else f" {focal}"))
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture
def stairs(data_dir) -> Path:
    return data_dir / "7scenes-stairs-mini" / "stairs"


def _pgt_names(scene) -> list[str]:
    """The pseudo ground truth's names: 'seq-01/frame-000000.color.png' (the fixture holds JPEGs)."""
    return [frame.name.replace(".color.jpg", ".color.png") for frame in scene.frames]


def test_pose_list_replaces_poses_and_listed_focal_lengths(stairs, tmp_path):
    original = load_scene(stairs, split="test")
    poses = _random_poses(len(original))
    focals = [520.5 if i % 2 == 0 else None for i in range(len(original))]
    pose_list = _write_list(tmp_path / "stairs_test.txt", _pgt_names(original), poses, focals)
    scene = load_scene(stairs, split="test", pose_list=pose_list)
    assert [f.name for f in scene.frames] == [f.name for f in original.frames]
    for frame, before, pose, focal in zip(scene.frames, original.frames, poses, focals, strict=True):
        np.testing.assert_allclose(frame.cam_to_world, pose, atol=1e-5)
        expected_focal = before.intrinsics.fx if focal is None else focal
        assert frame.intrinsics.fx == frame.intrinsics.fy == expected_focal
        assert (frame.intrinsics.cx, frame.intrinsics.cy) == (before.intrinsics.cx, before.intrinsics.cy)


def test_pose_list_names_match_ace_split_names(stairs, tmp_path):
    original = load_scene(stairs, split="test")
    poses = _random_poses(len(original), seed=1)
    pose_list = _write_list(tmp_path / "list.txt", _pgt_names(original), poses, [None] * len(original))
    ace_named = replace(original, frames=tuple(replace(f, name=f.name.replace("/", "-")) for f in original.frames))
    scene = apply_pose_list(ace_named, read_pose_list(pose_list), pose_list)
    for frame, pose in zip(scene.frames, poses, strict=True):
        np.testing.assert_allclose(frame.cam_to_world, pose, atol=1e-5)


def test_convert_writes_the_listed_poses(stairs, tmp_path):
    original = load_scene(stairs, split="train", frames="every:2")
    poses = _random_poses(len(original), seed=2)
    everything = load_scene(stairs, split="train")
    listed = {f.name: p for f, p in zip(original.frames, poses, strict=True)}
    # The list covers the whole split, as the pseudo ground truth does; only selected frames need it.
    all_poses = [listed.get(f.name, np.eye(4)) for f in everything.frames]
    pose_list = _write_list(tmp_path / "stairs_train.txt", _pgt_names(everything), all_poses, [525.5] * len(all_poses))
    out = tmp_path / "split"
    assert (
        main(
            ["convert", str(stairs), str(out), "--split", "train", "--frames", "every:2", "--pose-list", str(pose_list)]
        )
        == 0
    )
    converted = load_scene(out)
    assert len(converted) == len(original)
    for frame, pose in zip(converted.frames, poses, strict=True):
        np.testing.assert_allclose(frame.cam_to_world, pose, atol=1e-5)
        assert frame.intrinsics.fx == pytest.approx(525.5)


@pytest.mark.parametrize(
    "line, message",
    [
        ("{name} 1 0 0 0 0 0", ":2: expected 'NAME qw qx qy qz tx ty tz [f]' (8 or 9 fields), found 7"),
        ("{name} 1 0 0 0 0 0 x", ":2: expected numbers after the image name"),
        ("{name} 1 0 0 0 0 0 nan", ":2: the pose of {name} holds NaN or inf"),
        ("{name} 2 0 0 0 0 0 0", ":2: qw qx qy qz of {name} has norm 2, not a unit quaternion"),
        ("{name} 1 0 0 0 0 0 0 -525", ":2: the focal length of {name} must be positive pixels, found -525"),
        ("{name} 1 0 0 0 0 0 0\n{name} 1 0 0 0 0 0 0", ":3: {name} is listed twice"),
    ],
)
def test_bad_pose_list_lines_name_file_and_line(stairs, tmp_path, line, message):
    name = _pgt_names(load_scene(stairs, split="test"))[0]
    path = tmp_path / "bad.txt"
    path.write_text("# header\n" + line.format(name=name) + "\n")
    with pytest.raises(DatasetError) as error:
        load_scene(stairs, split="test", pose_list=path)
    assert str(error.value).startswith(str(path)) and message.format(name=name) in str(error.value)


def test_pose_list_without_a_frame_names_the_frame_and_the_file(stairs, tmp_path):
    scene = load_scene(stairs, split="test")
    names = _pgt_names(scene)
    path = _write_list(tmp_path / "short.txt", names[1:], _random_poses(len(names) - 1), [None] * (len(names) - 1))
    with pytest.raises(
        DatasetError, match=rf"short.txt: no pose for 1 of the {len(scene)} frames .* e.g. {scene.frames[0].name}"
    ):
        load_scene(stairs, split="test", pose_list=path)


def test_missing_pose_list_is_refused_before_reading_the_scene(tmp_path, capsys, stairs):
    assert main(["convert", str(stairs), str(tmp_path / "out"), "--pose-list", str(tmp_path / "pgt.txt")]) == 2
    assert "pgt.txt: pose list not found" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
