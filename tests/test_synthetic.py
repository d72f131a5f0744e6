import numpy as np
import pytest
import trimesh

from scrpriors.data import load_scene
from scrpriors.data.synthetic.generate import SynthConfig, synthesize_scene
from scrpriors.data.synthetic.pointcloud import read_points
from scrpriors.data.synthetic.renderer import Renderer
from scrpriors.data.synthetic.rooms import LAYOUTS, generate_room
from scrpriors.data.synthetic.trajectory import camera_path
from scrpriors.geometry import Intrinsics

K = Intrinsics.from_focal(262.4, 320, 240)


@pytest.mark.parametrize("layout", LAYOUTS)
def test_rendered_depth_reprojects_onto_the_mesh(layout):
    room = generate_room(5, layout)
    renderer = Renderer(room)
    pose = camera_path(room, 40, np.random.default_rng(0))[7]
    _, depth = renderer.render(pose, K)
    assert (depth > 0).all(), "a closed room is hit by every ray"
    v, u = np.mgrid[0:240:12, 0:320:12]
    z = depth[v, u].ravel()
    cam = np.stack([(u.ravel() - K.cx) / K.fx * z, (v.ravel() - K.cy) / K.fy * z, z], 1)
    world = cam @ pose[:3, :3].T + pose[:3, 3]
    triangles = renderer.mesh.triangles
    pairs_t = np.repeat(triangles[None], len(world), 0).reshape(-1, 3, 3)
    pairs_p = np.repeat(world, len(triangles), 0)
    closest = trimesh.triangles.closest_point(pairs_t, pairs_p)
    distance = np.linalg.norm(closest - pairs_p, axis=1).reshape(len(world), len(triangles)).min(1)
    assert distance.max() < 1e-3


def test_same_seed_same_frames_and_cameras_inside_the_room(tmp_path):
    config = SynthConfig(mapping_frames=6, query_frames=3, points=5000)
    first = synthesize_scene(11, tmp_path / "a", config)
    second = synthesize_scene(11, tmp_path / "b", config)
    a, b = load_scene(first.mapping), load_scene(second.mapping)
    for frame_a, frame_b in zip(a.frames, b.frames, strict=True):
        assert np.array_equal(frame_a.load_rgb(), frame_b.load_rgb())
        assert np.array_equal(frame_a.load_depth_m(), frame_b.load_depth_m())
        np.testing.assert_array_equal(frame_a.cam_to_world, frame_b.cam_to_world)
        assert 1.0 < frame_a.cam_to_world[2, 3] < 2.0, "camera 1-2 m above the floor"
    assert len(load_scene(first.query)) == 3
    points = read_points(first.point_cloud)
    assert points.shape == (5000, 3)
    assert abs(points[:, 2].min()) < 1e-4, "floor at z = 0, z up"
    other = load_scene(synthesize_scene(12, tmp_path / "c", config).mapping)
    assert not np.array_equal(other.frames[0].load_rgb(), a.frames[0].load_rgb())


def test_variants_differ_in_texture():
    rng = np.random.default_rng(0)
    stds = {}
    for variant in ("textured", "textureless"):
        room = generate_room(2, "rectangle", variant)
        pose = camera_path(room, 10, rng)[0]
        rgb, _ = Renderer(room).render(pose, K)
        stds[variant] = float(np.abs(np.diff(rgb.astype(float), axis=1)).mean())
    assert stds["textureless"] < 0.5 * stds["textured"]


@pytest.mark.parametrize("seed", [0, 5])
def test_inward_gaze_sees_across_the_room(seed):
    room = generate_room(seed, "rectangle")
    renderer = Renderer(room)
    median_depth = {}
    for gaze in ("around", "inward"):
        poses = camera_path(room, 24, np.random.default_rng(0), gaze)
        median_depth[gaze] = np.median([np.median(renderer.render(pose, K)[1]) for pose in poses])
    assert median_depth["inward"] > 1.15 * median_depth["around"]
    with pytest.raises(ValueError, match="unknown gaze"):
        camera_path(room, 3, np.random.default_rng(0), "upward")


def test_the_unique_room_is_the_textured_room_with_no_texture_shown_twice():
    textured, unique = generate_room(3, "rectangle", "textured"), generate_room(3, "rectangle", "unique")
    mesh, face_material = unique.mesh()
    np.testing.assert_array_equal(mesh.vertices, textured.mesh()[0].vertices)

    def spans(room):
        return [np.ptp(mesh.vertices[mesh.faces[face_material == i]].reshape(-1, 3), axis=0).max()
                for i in range(len(room.materials))]

    assert any(span > m.tile_m for span, m in zip(spans(textured), textured.materials, strict=True))
    for span, material in zip(spans(unique), unique.materials, strict=True):
        assert span < material.tile_m, f"{material.name} repeats within its {span:.2f} m"
    pose = camera_path(textured, 10, np.random.default_rng(0))[0]
    gradient = {}
    for name, room in (("textured", textured), ("unique", unique)):
        rgb, _ = Renderer(room).render(pose, K)
        gradient[name] = np.abs(np.diff(rgb.astype(float), axis=1)).mean()
    assert gradient["unique"] > 0.5 * gradient["textured"], "still a textured room"
