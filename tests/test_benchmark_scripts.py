"""The benchmark scripts run with the options the README shows, on small selections of the real data
(each as the README runs it, with the budget cut so that a test can afford it)."""

from __future__ import annotations

import argparse
import importlib.util
import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from scrpriors.data import load_scene
from scrpriors.data.synthetic.generate import SynthConfig, synthesize_scene
from scrpriors.sfm.poses_file import PoseEntry, read_poses_file, write_poses_file

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
SMALL_BUDGET = ["--iterations", "30", "--buffer-size", "20000", "--short-side", "240"]


def _run(script: str, *args: str) -> str:
    done = subprocess.run([sys.executable, str(BENCHMARKS / script), *args], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


def _script(name: str):
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def kitchen_sequence(data_dir, tmp_path) -> Path:
    """RedKitchen's first 8 frames as a 7-Scenes sequence folder: with --block 4, 4 mapping frames
    and 4 queries."""
    source = data_dir / "7scenes-redkitchen"
    folder = tmp_path / "sequence"
    folder.mkdir()
    (folder / "camera-intrinsics.txt").symlink_to(source / "camera-intrinsics.txt")
    for i in range(8):
        for part in ("color.jpg", "depth.png", "pose.txt"):
            (folder / f"frame-{i:06d}.{part}").symlink_to(source / f"frame-{i:06d}.{part}")
    return folder


def test_the_redkitchen_benchmark_maps_and_scores_the_split_of_its_options(kitchen_sequence, tmp_path):
    out = tmp_path / "out"
    printed = _run("redkitchen.py", "--out", str(out), "--data", str(kitchen_sequence), "--block", "4",
                   "--priors", "none", *SMALL_BUDGET)
    assert len(load_scene(out / "mapping")) == 4 and len(load_scene(out / "query")) == 4
    (row,) = json.loads((out / "results.json").read_text())
    assert (row["prior"], row["iterations"], row["buffer_size"], row["short_side"]) == ("none", 30, 20000, 240)
    assert 0 <= row["5cm5deg"] <= 100
    assert "| ace | none | poselib |" in printed


def test_the_sparse_mapping_benchmark_maps_every_rate_prior_and_seed_asked(kitchen_sequence, tmp_path):
    out = tmp_path / "out"
    _run("sparse_mapping.py", "--out", str(out), "--data", str(kitchen_sequence), "--block", "4",
         "--rates", "2", "--priors", "none", "laplace-wd", "--seed", "1", *SMALL_BUDGET)
    rows = json.loads((out / "sparse.json").read_text())
    assert sorted(r["prior"] for r in rows) == ["laplace-wd", "none"]
    assert all((r["rate"], r["frames"], r["iterations"], r["seed"]) == (2, 2, 30, 1) for r in rows)
    assert all(r["short_side"] == 240 and r["buffer_size"] == 20000 for r in rows)
    assert (out / "sparse-2-none-30-seed1-buffer20000-short240.map.pt").is_file()


@pytest.mark.parametrize(
    ("script", "bad", "named"),
    [
        ("redkitchen.py", ["--data", "no-such-sequence"], "--data no-such-sequence: no such folder"),
        ("redkitchen.py", ["--block", "0"], "--block must be at least 1"),
        ("sparse_mapping.py", ["--buffer-size", "0"], "--buffer-size must be at least 1"),
        ("sparse_mapping.py", ["--short-side", "10"], "--short-side must be at least 64"),
    ],
)
def test_the_mapping_benchmarks_refuse_bad_options_before_writing_anything(script, bad, named, tmp_path):
    out = tmp_path / "out"
    folder = ["--data", str(tmp_path)]  # a folder, so that only the option under test is bad
    done = subprocess.run([sys.executable, str(BENCHMARKS / script), "--out", str(out), *folder, *bad],
                          capture_output=True, text=True, cwd=tmp_path)
    assert done.returncode == 2 and named in done.stderr and "Traceback" not in done.stderr
    assert not out.exists()


def test_the_reconstruction_stage_benchmark_times_both_ways_of_each_stage(data_dir):
    table = _run("reconstruct_stages.py", "--scene", str(data_dir / "7scenes-redkitchen"), "--images", "4",
                 "--rounds", "1", "--seed-iterations", "20")
    rows = [line.split(" | ") for line in table.splitlines() if line.startswith("| seed") or line.startswith("| reg")]
    assert [row[0] for row in rows] == ["| seed mapping, full batch", "| seed mapping, the image's rows",
                                        "| registration, encoder on every image", "| registration, features kept"]
    assert all(float(row[1]) > 0 for row in rows) and rows[0][2] != "-" and rows[2][2] == "- |"


def test_the_reconstruction_benchmark_refuses_negative_colmap_threads_before_rendering(tmp_path):
    out = tmp_path / "out"
    done = subprocess.run([sys.executable, str(BENCHMARKS / "reconstruction.py"), "--synth", "textureless",
                           "--colmap", "--colmap-threads", "-1", "--out", str(out)], capture_output=True, text=True)
    assert done.returncode == 2 and "--colmap-threads must be at least 0" in done.stderr
    assert not out.exists()


def test_the_reconstruction_benchmark_runs_colmap_on_every_kth_frame(data_dir, tmp_path):
    """`--every 50 --variants --colmap --colmap-focal`: COLMAP on 20 RedKitchen images, the focal length
    fixed at 525 px and refined from 0.7 x diagonal (560 px; it ends at 541 px in docs/results.md)."""
    out = tmp_path / "out"
    _run("reconstruction.py", "--every", "50", "--variants", "--colmap", "--colmap-focal", "--out", str(out))
    rows = {r["variant"]: r for r in json.loads((out / "results.json").read_text())}
    assert set(rows) == {"colmap", "colmap-focal"}
    assert all(r["frames"] == 20 and r["registered_percent"] >= 80 for r in rows.values())
    assert rows["colmap"]["focal_px"] == pytest.approx(525.0)
    assert 510 < rows["colmap-focal"]["focal_px"] < 555
    registered = [e for e in read_poses_file(out / "20-colmap-0" / "poses.txt") if e.registered(0)]
    assert len(registered) == round(20 * rows["colmap"]["registered_percent"] / 100)


def test_the_reconstruction_benchmark_compares_a_variant_with_colmap_on_the_views_both_register(tmp_path):
    """A variant that registers two views more than COLMAP, one of them 30 cm off: on the views both
    register its ATE is COLMAP's, and the two it alone registers are counted, not averaged in."""
    reconstruction = _script("reconstruction")
    config = SynthConfig(width=80, height=60, mapping_frames=10, query_frames=0, points=100, layout="rectangle")
    scene = load_scene(synthesize_scene(1, tmp_path / "room", config).mapping)
    variant, colmap = [], []
    for i, frame in enumerate(scene.frames):
        cam_to_world = frame.cam_to_world.copy()
        cam_to_world[:3, 3] *= 2.0  # another scale, as a reconstruction's
        if i == 8:
            cam_to_world[0, 3] += 0.6
        variant.append(PoseEntry(frame.name, cam_to_world, 525.0, 10 if i == 9 else 2000))
        colmap.append(PoseEntry(frame.name, frame.cam_to_world, 525.0, int(i < 7)))
    out = tmp_path / "out"
    for name, seed, entries, file in (("none+colmap", 0, variant, "poses_final.txt"),
                                      ("colmap-exhaustive", 0, colmap, "poses.txt"),
                                      ("colmap-focal-exhaustive", 1, colmap, "poses.txt")):
        folder = reconstruction.run_folder(out, "redkitchen", len(scene), name, seed)
        folder.mkdir(parents=True)
        write_poses_file(folder / file, entries)
    rows = [{"scene": "redkitchen", "frames": len(scene), "variant": v, "seed": s}
            for v, s in (("none+colmap", 0), ("colmap-exhaustive", 0), ("colmap-focal-exhaustive", 1))]
    (compared,) = reconstruction.shared_view_rows(rows, out, "redkitchen", scene)
    assert (compared["colmap"], compared["shared"], compared["variant_only"], compared["colmap_only"]) == (
        "colmap-exhaustive", 7, 2, 0)
    assert compared["variant_ate_cm"] == pytest.approx(0, abs=0.01)
    assert compared["colmap_ate_cm"] == pytest.approx(0, abs=0.01)


def test_the_reconstruction_benchmark_scores_a_released_held_pose_and_its_replacement_against_the_truth(tmp_path):
    """A run in another scale released one view: its held pose 50 cm off the truth, RANSAC's right."""
    reconstruction = _script("reconstruction")
    config = SynthConfig(width=80, height=60, mapping_frames=10, query_frames=0, points=100, layout="rectangle")
    scene = load_scene(synthesize_scene(1, tmp_path / "room", config).mapping)
    entries = []
    for frame in scene.frames:
        cam_to_world = frame.cam_to_world.copy()
        cam_to_world[:3, 3] *= 2.0
        entries.append(PoseEntry(frame.name, cam_to_world, 525.0, 2000))
    held = entries[4].cam_to_world.copy()
    held[0, 3] += 2.0 * 0.5
    record = {"released_held_poses": [{"name": entries[4].name, "held_cam_to_world": held.tolist(),
                                       "held_inliers": 300, "ransac_inliers": 1500}]}
    (row,) = reconstruction.released_errors(entries, record, scene)
    assert (row["name"], row["held_inliers"], row["ransac_inliers"]) == (entries[4].name, 300, 1500)
    assert row["held_cm"] == pytest.approx(50, abs=0.1) and row["ransac_cm"] == pytest.approx(0, abs=0.1)
    assert reconstruction.released_errors(entries, {"released_held_poses": []}, scene) == []


def test_the_reconstruction_benchmark_scores_the_views_a_colmap_started_map_places_itself(tmp_path):
    """Seven views held from COLMAP, in another scale: of the three the map placed, the one 30 cm off at
    1500 inliers and the right one at 700 are listed against the truth, most inliers first; the one at 150
    is below the listing's threshold."""
    reconstruction = _script("reconstruction")
    config = SynthConfig(width=80, height=60, mapping_frames=10, query_frames=0, points=100, layout="rectangle")
    scene = load_scene(synthesize_scene(1, tmp_path / "room", config).mapping)
    entries = []
    for i, frame in enumerate(scene.frames):
        cam_to_world = frame.cam_to_world.copy()
        cam_to_world[:3, 3] *= 2.0
        if i == 7:
            cam_to_world[1, 3] += 2.0 * 0.3
        inliers = {7: 1500, 8: 700, 9: 150}.get(i, 50)
        entries.append(PoseEntry(frame.name, cam_to_world, 525.0, inliers, held=i < 7))
    far, near = reconstruction.own_view_errors(entries, scene)
    assert (far["name"], far["inliers"], far["registered"]) == (scene.frames[7].name, 1500, True)
    assert (near["name"], near["inliers"], near["registered"]) == (scene.frames[8].name, 700, False)
    assert far["cm"] == pytest.approx(30, abs=0.1) and near["cm"] == pytest.approx(0, abs=0.1)
    assert reconstruction.own_view_errors([replace(e, held=False) for e in entries], scene) == []


@pytest.mark.slow  # renders 100 views at 640x480, then COLMAP on them
def test_the_reconstruction_benchmark_renders_the_synth_room_it_names(tmp_path):
    out = tmp_path / "out"
    _run("reconstruction.py", "--synth", "textureless", "--variants", "--colmap", "--out", str(out))
    (row,) = json.loads((out / "results.json").read_text())
    assert (row["scene"], row["frames"], row["variant"]) == ("synth-textureless-3", 100, "colmap")
    assert row["registered_percent"] < 50, "COLMAP registers about a fifth of this room (docs/results.md)"


def test_reconstruction_variants_name_a_prior_and_options_and_refuse_others():
    reconstruction = _script("reconstruction")
    assert reconstruction.parse_variant("none-focal") == ("none", {"focal"})
    assert reconstruction.parse_variant("mono-laplace+focal+colmap") == ("mono-laplace", {"focal", "colmap"})
    assert reconstruction.parse_variant("none+colmap+map300") == ("none", {"colmap", "map300"})
    for bad in ("none+fast", "none+map", "none+map-3", "none+map200+map300"):
        with pytest.raises(argparse.ArgumentTypeError, match=f"'{bad}'".replace("+", "\\+")):
            reconstruction.parse_variant(bad)
    with pytest.raises(argparse.ArgumentTypeError, match="'bogus'"):
        reconstruction.parse_variant("bogus")


@pytest.mark.slow  # a whole reconstruction, at a test's budget
def test_a_variant_with_focal_and_colmap_reconstructs_uncalibrated_from_colmaps_start(tmp_path, monkeypatch):
    """'none+focal+colmap' (the variant of issue 32's rows): the scene's calibration is withheld and
    COLMAP's start seeds the rounds."""
    from scrpriors.sfm import config as sfm_config

    tiny = {"seed_iterations": 20, "round_iterations": 20, "warmup_iterations": 5, "cooldown_iterations": 5,
            "final_iterations": 20, "final_pose_wait": 5, "registration_iterations": 20, "batch_size": 256,
            "augmented_passes": 1, "max_rounds": 1, "registration_confidence": 50}
    monkeypatch.setitem(sfm_config.PRESETS, "cpu", tiny)
    config = SynthConfig(mapping_frames=60, query_frames=0, points=1000, layout="rectangle", gaze="around")
    walk = synthesize_scene(7, tmp_path / "walk", config).mapping
    scene = load_scene(walk, frames="range:0:24")
    row = _script("reconstruction").run_variant(scene, "none+focal+colmap", "cpu", 0, tmp_path / "out", False)
    # A 20-iteration map may release some of COLMAP's poses (--release-held); they stay COLMAP's registrations.
    assert row["seed_depth"] == "colmap" and row["held_from_colmap"] + len(row["released_from_colmap"]) >= 12
    truth = scene.frames[0].intrinsics.fx
    assert abs(row["focal_px"] / truth - 1) < 0.03, f"{row['focal_px']:.1f} px against {truth:.1f}"
    assert row["registered_percent"] >= 50
