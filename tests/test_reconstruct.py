"""Reconstruction: on real frames it registers and its poses align with ground truth, its
outputs load elsewhere; on a rendered room an interrupted run resumes at the round it was
in, and bad input is refused before any work."""

import json
from pathlib import Path

import numpy as np
import pycolmap
import pytest

from scrpriors.cli import main
from scrpriors.data import load_scene
from scrpriors.data.synthetic.generate import SynthConfig, synthesize_scene
from scrpriors.eval.pose_evaluation import evaluate_poses
from scrpriors.localize.localizer import LocalizeConfig, localize_scene
from scrpriors.sfm import reconstruct as reconstruct_module
from scrpriors.sfm import rounds
from scrpriors.sfm.config import config_from_preset
from scrpriors.sfm.inputs import prepare_input
from scrpriors.sfm.poses_file import is_registered, read_poses_file

SHORT = {
    "seed_candidates": 1,
    "seed_iterations": 1500,
    "round_iterations": 600,
    "warmup_iterations": 100,
    "cooldown_iterations": 200,
    "final_iterations": 1000,
    "final_pose_wait": 200,
    "batch_size": 2048,
    "augmented_passes": 2,
    "max_rounds": 3,
    "registration_confidence": 300,
}


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    folder = tmp_path_factory.mktemp("room") / "scene"
    config = SynthConfig(mapping_frames=60, query_frames=0, points=1000, layout="rectangle", gaze="inward")
    return synthesize_scene(7, folder, config).mapping


@pytest.fixture(scope="module")
def kitchen(data_dir):
    """24 images, every 5th of RedKitchen's first 120 frames (4 s of a hand-held walk)."""
    return load_scene(data_dir / "7scenes-redkitchen", frames="every:5").subset(list(range(24)))


@pytest.fixture(scope="module")
def reconstruction(kitchen, tmp_path_factory):
    out = tmp_path_factory.mktemp("reconstruction") / "out"
    return reconstruct_module.reconstruct(prepare_input(kitchen), out, config_from_preset("cpu", **SHORT))


def test_short_reconstruction_registers_most_frames_within_tolerance(reconstruction, kitchen):
    entries = read_poses_file(reconstruction.out / "poses_final.txt")
    assert [e.name for e in entries] == [f.name for f in kitchen.frames]
    evaluation = evaluate_poses(entries, kitchen, min_confidence=SHORT["registration_confidence"])
    assert evaluation.registration_percent >= 75.0
    assert evaluation.median_translation_m < 0.10 and evaluation.rpe_rotation_rmse_deg < 2.0
    assert 0.5 < evaluation.scale < 2.0, "the depth-free seed puts the scale near metric"


def test_reconstruction_with_the_mono_laplace_prior_registers_within_tolerance(kitchen, tmp_path):
    """The depth network's prior in every round, on the same 24 images and budget as without a prior."""
    config = config_from_preset("cpu", prior="mono-laplace", **SHORT)
    result = reconstruct_module.reconstruct(prepare_input(kitchen), tmp_path / "out", config)
    entries = read_poses_file(result.out / "poses_final.txt")
    evaluation = evaluate_poses(entries, kitchen, min_confidence=SHORT["registration_confidence"])
    assert evaluation.registration_percent >= 75.0
    assert evaluation.median_translation_m < 0.10 and evaluation.rpe_rotation_rmse_deg < 2.0


def test_outputs_load_in_colmap_nerfstudio_and_localize(reconstruction, kitchen):
    out = reconstruction.out
    model = pycolmap.Reconstruction(str(out / "colmap"))
    entries = {e.name: e for e in read_poses_file(out / "poses_final.txt")}
    registered = [n for n, e in entries.items() if is_registered(e.confidence)]
    assert registered, "the short run registers images by the paper's criterion"
    assert model.num_images() == len(registered) and model.num_points3D() > 1000
    transforms = json.loads((out / "transforms.json").read_text())
    assert transforms["ply_file_path"] == "point_cloud.ply" and (out / "point_cloud.ply").stat().st_size > 10_000
    assert len(transforms["frames"]) == len(registered)
    summary = (out / "summary.md").read_text()
    assert "registered" in summary and (out / "top_view.png").is_file() and (out / "rounds.png").is_file()
    index = next(i for i, f in enumerate(kitchen.frames) if f.name in registered)
    located = localize_scene(out / "map.pt", kitchen.subset([index]), LocalizeConfig())
    own = located.queries[0].cam_to_world
    np.testing.assert_allclose(own[:3, 3], entries[kitchen.frames[index].name].cam_to_world[:3, 3], atol=0.05)
    assert not out.with_name(out.name + ".work").exists()


def test_interrupted_run_resumes_at_its_round(room, tmp_path, monkeypatch):
    # Only the bookkeeping of rounds is under test, so the run is as small as it can be: every
    # image registers (confidence 0) and the networks train for a few small batches.
    config = config_from_preset("cpu", **{**SHORT, "seed_iterations": 30, "round_iterations": 30,
                                          "warmup_iterations": 5, "cooldown_iterations": 10,
                                          "final_iterations": 30, "final_pose_wait": 5, "batch_size": 512,
                                          "augmented_passes": 1, "registration_confidence": 0, "max_rounds": 2})
    monkeypatch.setattr(rounds, "STOP_PERCENT", 200)  # rounds stop at max_rounds only
    monkeypatch.setattr(rounds, "MIN_GAIN_PERCENT", -100)
    inputs = prepare_input(load_scene(room, frames="range:0:8"))
    real_round = reconstruct_module._mapping_round
    calls = []

    def interrupted(run, state):
        calls.append(state.round)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real_round(run, state)

    monkeypatch.setattr(reconstruct_module, "_mapping_round", interrupted)
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        reconstruct_module.reconstruct(inputs, out, config)
    assert not out.exists() and (tmp_path / "out.work" / "state.pt").is_file()

    def no_seed(*args):
        raise AssertionError("a resumed run must not seed again")

    monkeypatch.setattr(reconstruct_module, "choose_seed", no_seed)
    monkeypatch.setattr(reconstruct_module, "_mapping_round", real_round)
    result = reconstruct_module.reconstruct(inputs, out, config)
    assert [r.round for r in result.rounds] == [0, 1, 2, 3]
    assert len(read_poses_file(out / "poses_final.txt")) == len(inputs)


@pytest.mark.parametrize(
    "args, message",
    [
        (["reconstruct", "{empty}", "{tmp}/out"], "not a readable scene folder"),
        (["reconstruct", "{single}", "{tmp}/out"], "at least two"),
        (["reconstruct", "{room}", "{tmp}/out", "--focal", "-3"], "--focal must be greater than 0; got -3.0"),
        (["reconstruct", "{room}", "{tmp}/out", "--depth", "{empty}"], "no depth map for frame-000000.png"),
        (["reconstruct", "{room}", "{tmp}/out", "--prior", "rgbd-laplace", "--layout", "images"], "has no depth map"),
        (["reconstruct", "{mixed}", "{tmp}/out"], "resize the images to one size"),
        (["reconstruct", "{broken}", "{tmp}/out"], "not a readable image"),
        (["evaluate-poses", "{tmp}/none.txt", "{room}"], "none.txt: pose file not found"),
    ],
)
def test_bad_input_is_refused_before_any_work(args, message, room, tmp_path, capsys):
    import shutil

    import cv2

    empty = tmp_path / "empty"
    empty.mkdir()
    single = tmp_path / "single"
    single.mkdir()
    shutil.copy(room / "rgb" / "frame-000000.png", single)
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    shutil.copy(room / "rgb" / "frame-000000.png", mixed / "a.png")
    cv2.imwrite(str(mixed / "b.png"), np.zeros((100, 120, 3), np.uint8))
    broken = tmp_path / "broken"
    broken.mkdir()
    shutil.copy(room / "rgb" / "frame-000000.png", broken / "a.png")
    (broken / "b.png").write_bytes((room / "rgb" / "frame-000001.png").read_bytes()[:100])
    filled = [
        a.format(tmp=tmp_path, empty=empty, single=single, room=room / "rgb" if "images" in args else room,
                 mixed=mixed, broken=broken)
        for a in args
    ]
    assert main(filled) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists() and not (tmp_path / "out.work").exists()


@pytest.mark.parametrize(
    ("registered", "best", "images", "over"),
    [
        (9, 8, 100, False),  # a gain of exactly 1 % continues, though 0.09 - 0.08 < 0.01 in floats
        (8, 8, 100, True),
        (15, 8, 700, False),
        (14, 8, 700, True),
        (99, 50, 100, True),  # all but 1 % registered
        (98, 50, 100, False),
        (0, 0, 100, True),
    ],
)
def test_rounds_stop_by_acezeros_rule_in_whole_images(registered, best, images, over):
    assert rounds.rounds_over(registered, best, images, 1, 100) is over
    assert rounds.rounds_over(registered, best, images, 100, 100), "the last round always ends them"


TINY_OPTIONS = [
    "--seed-candidates", "1", "--seed-iterations", "20", "--round-iterations", "20", "--warmup-iterations", "5",
    "--cooldown-iterations", "5", "--final-iterations", "20", "--final-pose-wait", "5", "--batch-size", "256",
    "--augmented-passes", "1",
]


def test_nothing_registered_still_writes_every_pose(room, tmp_path, capsys):
    out = tmp_path / "out"
    args = ["reconstruct", str(room), str(out), "--frames", "range:0:4", "--prior", "laplace-nll",
            "--registration-confidence", "1000000", *TINY_OPTIONS]
    assert main(args) == 0
    assert "no image registered, not even the seed" in capsys.readouterr().out
    entries = read_poses_file(out / "poses_final.txt")
    # Every image keeps its pose and real inlier count, though none reaches the threshold.
    assert len(entries) == 4 and all(0 < e.confidence < 1_000_000 for e in entries)
    assert "No image registered" in (out / "summary.md").read_text()


def test_colmap_start_registers_a_textured_room_at_metric_scale(room, tmp_path):
    from scrpriors.eval.alignment import robust_similarity
    from scrpriors.sfm.colmap_start import colmap_start

    scene = load_scene(room, frames="range:0:12")
    truth = np.stack([f.cam_to_world for f in scene.frames])
    median_depth = float(np.median([np.median(f.load_depth_m()) for f in scene.frames]))
    start = colmap_start(prepare_input(scene), tmp_path / "colmap", False, None, median_depth, 1, seed=0)
    assert start.registered_n.sum() >= 6, "SIFT finds too little in these renders for all 12 (COLMAP: 8 of 12)"
    centres = np.stack([np.linalg.inv(m)[:3, 3] for m in start.world_to_cam_n44[start.registered_n]])
    # COLMAP places a few of these renders wrongly (repeated texture); the others fix the scale.
    fit, inliers = robust_similarity(centres, truth[start.registered_n, :3, 3], 0.05)
    assert inliers.sum() >= 4 and 0.8 < fit.scale < 1.25, "scaled so that the median point depth is metric"


def test_colmap_start_is_the_same_for_the_same_seed(room, tmp_path):
    from scrpriors.eval.alignment import umeyama
    from scrpriors.sfm.colmap_start import colmap_start

    inputs = prepare_input(load_scene(room, frames="range:0:12"))
    # Unseeded, COLMAP's RANSAC drew from the clock: which of these renders it placed, and where, varied.
    first, second = (colmap_start(inputs, tmp_path / f"colmap-{run}", False, None, 1.0, 1, seed=3) for run in range(2))
    assert first.registered_n.sum() >= 6
    assert (first.registered_n == second.registered_n).all()
    # COLMAP's world frame may still differ between runs (its gauge), the cameras relative to each other not.
    centres = [np.linalg.inv(start.world_to_cam_n44[start.registered_n])[:, :3, 3] for start in (first, second)]
    fit = umeyama(*centres)
    assert abs(fit.scale - 1) < 1e-4
    np.testing.assert_allclose(fit.apply_points(centres[0]), centres[1], atol=1e-4)


def test_init_colmap_reconstructs_and_writes_every_pose(room, tmp_path):
    out = tmp_path / "out"
    args = ["reconstruct", str(room), str(out), "--frames", "range:0:12", "--init", "colmap",
            "--registration-confidence", "50", *TINY_OPTIONS]
    assert main(args) == 0
    entries = read_poses_file(out / "poses_final.txt")
    rounds = json.loads((out / "reconstruction.json").read_text())["rounds"]
    assert rounds[0]["iterations"] == 0 and rounds[0]["registered"] >= 6, "round 0 is COLMAP's registration"
    # COLMAP's images are scored at their held poses and may count 0 against a 20-iteration head.
    assert len(entries) == 12 and sum(e.confidence > 0 for e in entries) >= 12 - rounds[0]["registered"]


def test_the_seed_and_threads_options_reach_colmaps_start(room, tmp_path, monkeypatch, capsys):
    calls = []

    def colmap_start(*args):
        calls.append(args[-2:])
        raise RuntimeError("stopped after COLMAP's start")

    monkeypatch.setattr(reconstruct_module, "colmap_start", colmap_start)
    args = ["reconstruct", str(room), str(tmp_path / "out"), "--frames", "range:0:8", "--init", "colmap",
            "--seed", "5", *TINY_OPTIONS]
    assert main(args) == 2 and "stopped after COLMAP's start" in capsys.readouterr().err
    assert main(args + ["--colmap-threads", "1"]) == 2
    assert calls == [(0, 5), (1, 5)], "--seed seeds COLMAP's RANSAC too; its matching runs on all cores unless told"


def _exact_predictions(frames):
    """A stand-in for EncodedImages.coordinates: every 8th pixel's true scene coordinate (rendered
    depth, true pose), found by the image it is given."""
    by_image = {}
    for frame in frames:
        k = frame.intrinsics
        depth_hw = frame.load_depth_m()
        v, u = (a.ravel() for a in np.mgrid[4:k.height:8, 4:k.width:8])
        z = depth_hw[v, u]
        u, v, z = u[z > 0], v[z > 0], z[z > 0]
        cam_n4 = np.stack([(u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z, np.ones_like(z)], 1)
        coords_n3 = (cam_n4 @ frame.cam_to_world.T)[:, :3]
        by_image[frame.image_path] = (np.stack([u, v], 1).astype(float), coords_n3, k)
    return lambda encoded, head, frame, focal_factor: by_image[frame.image_path]


def _misplaced(world_to_cam: np.ndarray) -> np.ndarray:
    """The pose turned 40 degrees about its optical axis and moved 40 cm: a view SIFT put elsewhere."""
    from scrpriors.geometry import rotation_about_z

    turned = rotation_about_z(np.radians(40))
    turned[:3, 3] = [0.4, 0, 0]
    return turned @ world_to_cam


def test_a_held_pose_the_map_contradicts_is_released_unless_the_map_contradicts_most(room, monkeypatch):
    """COLMAP misplaces a view now and then (a plain or repeated wall): a map that places it
    elsewhere with more inliers releases it; a map that contradicts most held poses is in doubt."""
    import torch

    from scrpriors.localize.ransac import RansacConfig
    from scrpriors.sfm import registration

    frames = list(load_scene(room, frames="range:0:12").frames)
    monkeypatch.setattr(registration.EncodedImages, "coordinates", _exact_predictions(frames))
    truth_n44 = np.linalg.inv(np.stack([f.cam_to_world for f in frames]))

    def register(held_n44, min_inliers=100):
        check = registration.HeldCheck(10.0, 0.2, min_inliers)
        encoded = registration.EncodedImages(None, torch.device("cpu"))
        return registration.register_images(encoded, torch.nn.Identity(), frames, 1.0, RansacConfig(seed=1),
                                            points_within_px=5.0,
                                            held_world_to_cam=dict(enumerate(held_n44)), check=check)

    held_n44 = truth_n44.copy()
    held_n44[5] = _misplaced(truth_n44[5])
    result = register(held_n44)
    assert result.released_positions == [5], "the misplaced view alone, not its right neighbours"
    np.testing.assert_allclose(result.world_to_cam_n44[5], truth_n44[5], atol=1e-3)
    others = np.arange(12) != 5
    np.testing.assert_array_equal(result.world_to_cam_n44[others], truth_n44[others])
    # 40 x 30 predictions in a 320x240 image: all of them inliers of the true pose, its count and its points.
    assert result.inliers_n[5] > 1000 and len(result.points[5].coords_k3) > 1000
    for kept in (register(held_n44, min_inliers=10**6), register(np.stack([_misplaced(m) for m in truth_n44[:6]]
                                                                         + list(truth_n44[6:])))):
        assert kept.released == [], "too few inliers to contradict; a map that contradicts half of them"
        np.testing.assert_array_equal(kept.world_to_cam_n44[5], held_n44[5])
    check = registration.HeldCheck(10.0, 0.2, 100)
    far = _misplaced(truth_n44[0])
    assert check.contradicts(truth_n44[0], 500, far, 600)
    assert not check.contradicts(truth_n44[0], 1500, far, 1600), "a pose the map registers stays: ambiguous view"


def test_init_colmap_writes_a_released_pose_as_registered_by_ransac(room, tmp_path, monkeypatch):
    from scrpriors.sfm import registration
    from scrpriors.sfm.colmap_start import ColmapStart

    scene = load_scene(room, frames="range:0:12")
    monkeypatch.setattr(registration.EncodedImages, "coordinates", _exact_predictions(scene.frames))
    world_to_cam_n44 = np.linalg.inv(np.stack([f.cam_to_world for f in scene.frames]))
    world_to_cam_n44[5] = _misplaced(world_to_cam_n44[5])
    colmap = ColmapStart(world_to_cam_n44, np.ones(12, bool), scene.frames[0].intrinsics.fx)
    monkeypatch.setattr(reconstruct_module, "colmap_start", lambda *args: colmap)
    name = scene.frames[5].name
    for release, out in ((["--release-held"], tmp_path / "released"), (["--no-release-held"], tmp_path / "kept")):
        args = ["reconstruct", str(room), str(out), "--frames", "range:0:12", "--init", "colmap", *release,
                *TINY_OPTIONS]
        assert main(args) == 0
    record = json.loads((tmp_path / "released" / "reconstruction.json").read_text())
    assert record["released_from_colmap"] == [name] and name not in record["held_from_colmap"]
    (dropped,) = record["released_held_poses"]
    assert dropped["name"] == name and dropped["ransac_inliers"] > 1000 > dropped["held_inliers"]
    np.testing.assert_allclose(dropped["held_cam_to_world"], np.linalg.inv(world_to_cam_n44[5]), atol=1e-6)
    assert abs(dropped["apart_deg"] - 40) < 0.1, "the misplaced pose was turned 40 deg"
    released = read_poses_file(tmp_path / "released" / "poses_final.txt")[5]
    assert not released.held and released.confidence > 1000
    np.testing.assert_allclose(released.cam_to_world, scene.frames[5].cam_to_world, atol=1e-3)
    assert "Released from COLMAP's poses (1)" in (tmp_path / "released" / "summary.md").read_text()
    assert json.loads((tmp_path / "kept" / "reconstruction.json").read_text())["released_from_colmap"] == []
    assert read_poses_file(tmp_path / "kept" / "poses_final.txt")[5].held


def test_init_colmap_keeps_colmaps_poses_and_focal(room, tmp_path, monkeypatch):
    """COLMAP's bundle-adjusted poses are more accurate than PnP on a head fitted to them: the
    images it registered keep their poses and the focal through the rounds and into the outputs."""
    from scrpriors.sfm.colmap_start import ColmapStart

    scene = load_scene(room, frames="range:0:12")
    truth_n44 = np.stack([f.cam_to_world for f in scene.frames])
    held = np.arange(12) < 6
    world_to_cam_n44 = np.tile(np.eye(4), (12, 1, 1))
    world_to_cam_n44[held] = np.linalg.inv(truth_n44[held])
    focal = scene.frames[0].intrinsics.fx
    monkeypatch.setattr(reconstruct_module, "colmap_start",
                        lambda *args: ColmapStart(world_to_cam_n44, held, focal))
    out = tmp_path / "out"
    # No 320x240 image reaches 5000 inliers: the rounds map the held images alone.
    # A 300-iteration head is no judge of COLMAP's poses (--release-held is tested above).
    args = ["reconstruct", str(room), str(out), "--frames", "range:0:12", "--init", "colmap", "--refine-focal",
            "--no-release-held", "--registration-confidence", "5000", *TINY_OPTIONS, "--round-iterations", "300",
            "--final-iterations", "300"]
    assert main(args) == 0
    entries = read_poses_file(out / "poses_final.txt")
    written_n44 = np.stack([e.cam_to_world for e in entries])
    np.testing.assert_allclose(written_n44[held], truth_n44[held], atol=1e-5)
    assert all(abs(e.focal - focal) < 1e-3 for e in entries), "no refinement away from COLMAP's focal"
    assert all(e.confidence > 0 for e in entries[:6]), "a held pose is scored against the map"
    assert not np.allclose(written_n44[~held], np.eye(4)), "the other images are registered by RANSAC"
    record = json.loads((out / "reconstruction.json").read_text())
    assert record["held_from_colmap"] == [e.name for e in entries[:6]]
    assert "6 poses held from COLMAP's start, registered by COLMAP" in (out / "summary.md").read_text()
    # Registered by COLMAP whatever their count against a 300-iteration head: counted, exported, evaluated.
    assert any(e.confidence <= 1000 for e in entries[:6]), "a 320x240 image has 1200 predictions at most"
    assert [e.held for e in entries] == list(held) and record["registered"] >= 6
    assert [r["registered"] for r in record["rounds"]] == [6, 6, 6], "every round's count includes the held images"
    exported = {Path(f["file_path"]).name for f in json.loads((out / "transforms.json").read_text())["frames"]}
    assert {Path(e.name).name for e in entries[:6]} <= exported
    assert evaluate_poses(entries, scene).registered >= 6


def test_no_round_is_mapped_when_colmap_registers_every_image(room, tmp_path, monkeypatch):
    """A round maps the registered images to add the others: with none left out, ACE0's stopping
    rule holds at COLMAP's start, and the final refit follows it (RedKitchen every 5th: 6.8 min saved)."""
    from scrpriors.sfm.colmap_start import ColmapStart

    scene = load_scene(room, frames="range:0:12")
    truth_n44 = np.stack([f.cam_to_world for f in scene.frames])
    colmap = ColmapStart(np.linalg.inv(truth_n44), np.ones(12, bool), scene.frames[0].intrinsics.fx)
    monkeypatch.setattr(reconstruct_module, "colmap_start", lambda *args: colmap)
    trained = []
    _watch_training(monkeypatch, lambda key, head, plan, done: done or trained.append(key))
    out = tmp_path / "out"
    args = ["reconstruct", str(room), str(out), "--frames", "range:0:12", "--init", "colmap", "--no-release-held",
            *TINY_OPTIONS]
    assert main(args) == 0
    assert trained == ["final refit"]
    record = json.loads((out / "reconstruction.json").read_text())
    assert [r["iterations"] for r in record["rounds"]] == [0, 20], "COLMAP's start, then the final refit"
    assert record["registered"] == 12
    written_n44 = np.stack([e.cam_to_world for e in read_poses_file(out / "poses_final.txt")])
    np.testing.assert_allclose(written_n44, truth_n44, atol=1e-5)


def test_init_colmap_from_uncalibrated_photos_ends_within_3_percent_of_the_true_focal(tmp_path):
    """Photos without a calibration start at 0.7 x the diagonal (6.7 % off here); COLMAP's bundle
    adjustment moves it to the truth (-0.0 % on these renders in three runs; +1.8 to +3.2 % with
    the inward gaze of `room`) and the rounds keep it."""
    config = SynthConfig(mapping_frames=60, query_frames=0, points=1000, layout="rectangle", gaze="around")
    walk = synthesize_scene(7, tmp_path / "walk", config).mapping
    photos = tmp_path / "photos"
    photos.mkdir()
    for image in sorted((walk / "rgb").iterdir())[:24]:
        (photos / image.name).symlink_to(image)
    truth = load_scene(walk).frames[0].intrinsics.fx
    out = tmp_path / "out"
    assert main(["reconstruct", str(photos), str(out), "--init", "colmap", "--registration-confidence", "50",
                 "--max-rounds", "1", *TINY_OPTIONS]) == 0
    focal = json.loads((out / "reconstruction.json").read_text())["focal_px"]
    assert abs(focal / truth - 1) < 0.03, f"{focal:.1f} px against the true {truth:.1f} (started at 280.0)"
    assert all(abs(e.focal - focal) < 1e-3 for e in read_poses_file(out / "poses_final.txt"))


def _watch_training(monkeypatch, watch) -> None:
    """Calls watch(key, head, plan, trained) before and after every head's training: key 'seed'
    for the seed's mappings, else the round's name ('round 1', ...)."""
    from scrpriors.sfm import seeding

    for module, key_of in ((seeding, lambda plan: "seed"), (reconstruct_module, lambda plan: plan.desc.split(" (")[0])):
        def train_head(head, cache, plan, device, train=module.train_head, key_of=key_of):
            watch(key_of(plan), head, plan, False)
            outcome = train(head, cache, plan, device)
            watch(key_of(plan), head, plan, True)
            return outcome

        monkeypatch.setattr(module, "train_head", train_head)


@pytest.mark.parametrize("start", ["seed", "fresh"])
def test_round_one_starts_from_the_seed_head_or_a_fresh_one(room, tmp_path, monkeypatch, start):
    import copy

    import torch

    heads = {}

    def watch(key, head, plan, trained):
        if (key, trained) in (("round 1", False), ("seed", True)):
            heads[key] = copy.deepcopy(head.state_dict())

    _watch_training(monkeypatch, watch)
    args = ["reconstruct", str(room), str(tmp_path / "out"), "--frames", "range:0:8", "--focal-search", "1",
            "--registration-confidence", "0", "--max-rounds", "1", "--round-one-head", start, *TINY_OPTIONS]
    assert main(args) == 0
    same = all(torch.equal(heads["seed"][k], heads["round 1"][k]) for k in heads["seed"])
    assert same == (start == "seed")


@pytest.mark.parametrize(
    ("options", "seed_depth_m", "round_prior"),
    [(["--seed-without-depth", "far", "--prior", "laplace-wd", "--focal", "250"], None, "LaplaceWassersteinPrior"),
     (["--prior", "diffusion"], 1.73, "DiffusionPrior")],
    ids=["far-seed-laplace-wd", "plane-seed-diffusion"],
)
def test_the_seed_depth_and_the_rounds_prior_follow_the_options(room, tmp_path, monkeypatch, options,
                                                                 seed_depth_m, round_prior):
    """'far' leaves the seed free to ACE's initialisation, 'laplace' pulls it to the prior's plane;
    the rounds map with the prior `--prior` names; a focal given is kept to the outputs."""
    plans = {}
    _watch_training(monkeypatch, lambda key, head, plan, trained: plans.setdefault(key, plan))
    args = ["reconstruct", str(room), str(tmp_path / "out"), "--frames", "range:0:8", "--focal-search", "1",
            "--registration-confidence", "0", "--max-rounds", "1", *options, *TINY_OPTIONS]
    assert main(args) == 0
    seed = plans["seed"]
    assert seed.depth_m == seed_depth_m and (seed.prior is None) == (seed_depth_m is None)
    assert type(plans["round 1"].prior).__name__ == round_prior
    given = 250.0 if "--focal" in options else load_scene(room).frames[0].intrinsics.fx
    focals = [e.focal for e in read_poses_file(tmp_path / "out" / "poses_final.txt")]
    assert focals == pytest.approx([given] * 8, abs=1e-3)


@pytest.mark.slow  # three seed mappings, each scored on twelve images
def test_the_seed_is_the_candidate_that_registers_most(room, monkeypatch):
    import torch

    from scrpriors.localize.ransac import RansacConfig
    from scrpriors.mapping.config import MappingConfig
    from scrpriors.nets.encoder import for_inference, load_encoder
    from scrpriors.sfm import seeding
    from scrpriors.sfm.features import build_feature_cache

    # The rendered depth seeds (exact structure), so that the candidates register images at a test's budget.
    inputs = prepare_input(load_scene(room, frames="range:0:12"), seed_depth_folder=room / "depth")
    settings = config_from_preset("cpu", seed_candidates=3, seed_iterations=600, warmup_iterations=50,
                                  cooldown_iterations=100, batch_size=1024, augmented_passes=1,
                                  registration_confidence=30)
    device = torch.device("cpu")
    encoder = for_inference(load_encoder("scrpriors")[0], device)
    cache = build_feature_cache(inputs, encoder, MappingConfig(), 1, 1024, device, 0)
    scored = []
    score = seeding._scored_seed
    monkeypatch.setattr(seeding, "_scored_seed", lambda *args: scored.append(score(*args)) or scored[-1])
    chosen = seeding.choose_seed(inputs, cache, encoder, settings, RansacConfig(max_iterations=200, seed=0), device)
    rates = [candidate.rate for candidate in scored]
    assert len({candidate.image for candidate in scored}) == 3
    assert len(set(rates)) > 1, f"the candidates must differ for the choice to matter: {rates}"
    assert chosen.image == scored[rates.index(max(rates))].image and chosen.rate == max(rates)


def test_each_image_is_encoded_once_and_a_seed_batch_is_at_most_its_rows(room, tmp_path, monkeypatch):
    """The seed's scoring, every round and the final registration read the same features of an
    image: the encoder runs once per image. A seed image has augmented passes x 1024 rows; a
    batch larger than that only draws them again."""
    from scrpriors.sfm import registration

    encoded = []
    features = registration.image_features

    def counted(encoder, rgb, intrinsics, device):
        encoded.append(rgb.tobytes())
        return features(encoder, rgb, intrinsics, device)

    monkeypatch.setattr(registration, "image_features", counted)
    batches = {}
    _watch_training(monkeypatch, lambda key, head, plan, trained: batches.setdefault(key, plan.batch_size))
    args = ["reconstruct", str(room), str(tmp_path / "out"), "--frames", "range:0:8", "--focal-search", "1",
            "--registration-confidence", "0", "--max-rounds", "1", *TINY_OPTIONS, "--batch-size", "2048"]
    assert main(args) == 0
    assert len(encoded) == len(set(encoded)) == 8, "seed scoring, round 1 and the final registration"
    assert batches == {"seed": 1024, "round 1": 2048, "final refit": 2048}


def test_features_beyond_the_memory_budget_are_encoded_again(room):
    """With no memory for them, each registration runs the encoder again, to the same coordinates."""
    import torch

    from scrpriors.nets.encoder import for_inference, load_encoder
    from scrpriors.nets.head import Head
    from scrpriors.sfm.registration import EncodedImages

    encoder = for_inference(load_encoder("random:0")[0], torch.device("cpu"))
    head = Head(torch.zeros(3)).eval()
    frame = load_scene(room, frames="range:0:1").frames[0]
    kept, unkept = EncodedImages(encoder, torch.device("cpu")), EncodedImages(encoder, torch.device("cpu"), 0)
    first = kept.coordinates(head, frame, 1.0)
    for encoded in (kept, unkept):
        pixels_n2, coords_n3, intrinsics = encoded.coordinates(head, frame, 1.5)
        np.testing.assert_array_equal(pixels_n2, first[0])
        np.testing.assert_array_equal(coords_n3, first[1])
        assert intrinsics.fx == pytest.approx(1.5 * first[2].fx) and intrinsics.width == first[2].width
    assert len(kept._kept) == 1 and not unkept._kept
