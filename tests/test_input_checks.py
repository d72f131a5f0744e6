"""Bad input is refused before any work, by an error that names the file or option and says
what was expected, and nothing is written. Scenes are generated here: no data needed."""

import json
from dataclasses import asdict

import cv2
import numpy as np
import pytest
import torch

from scrpriors.cli import main
from scrpriors.data import DatasetError, load_scene
from scrpriors.data.images import image_size, read_rgb
from scrpriors.data.synthetic.generate import SynthConfig
from scrpriors.demo import DemoConfig, with_machine_defaults
from scrpriors.mapping.config import config_from_preset
from scrpriors.mapping.trainer import map_scene
from scrpriors.sfm.config import config_from_preset as reconstruct_config

IDENTITY = "1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n"


def _ace_split(root, count=3, calibration="50\n", depth_mm=None):
    for sub in ("rgb", "poses", "calibration") + (("depth",) if depth_mm is not None else ()):
        (root / sub).mkdir(parents=True)
    rng = np.random.default_rng(0)
    for i in range(count):
        cv2.imwrite(str(root / "rgb" / f"f{i}.color.png"), rng.integers(0, 255, (48, 64, 3), dtype=np.uint8))
        (root / "poses" / f"f{i}.pose.txt").write_text(IDENTITY)
        (root / "calibration" / f"f{i}.calibration.txt").write_text(calibration)
        if depth_mm is not None:
            cv2.imwrite(str(root / "depth" / f"f{i}.depth.png"), np.full((48, 64), depth_mm, np.uint16))
    return root


@pytest.mark.parametrize(
    "calibration, message",
    [
        ("nan\n", "NaN or inf"),
        ("0\n", "focal lengths must be positive"),
        ("-50\n", "focal lengths must be positive"),
        ("50 0 32\n0 -50 24\n0 0 1\n", "fy -50"),
        ("50 0 32\n0 50 24\n0 1 1\n", "last rows"),
        ("50 0 320\n0 50 24\n0 0 1\n", "principal point (320, 24) is outside the 64x48 image"),
    ],
)
def test_bad_calibration_names_its_file(tmp_path, calibration, message):
    root = _ace_split(tmp_path / "s", calibration=calibration)
    with pytest.raises(DatasetError, match="calibration/f0.calibration.txt") as error:
        load_scene(root)
    assert message in str(error.value)


def test_files_pair_with_images_by_name_not_by_order(tmp_path):
    root = _ace_split(tmp_path / "s")
    scene = load_scene(root)
    assert [f.name for f in scene.frames] == ["f0.color.png", "f1.color.png", "f2.color.png"]
    (root / "poses" / "f1.pose.txt").rename(root / "poses" / "f9.pose.txt")
    with pytest.raises(DatasetError, match=r"poses: no file for f1\.color\.png"):
        load_scene(root)


def test_depth_for_only_some_frames_is_refused(tmp_path):
    root = _ace_split(tmp_path / "s", depth_mm=1500)
    (root / "depth" / "f2.depth.png").unlink()
    with pytest.raises(DatasetError, match="depth"):
        load_scene(root)


def test_exif_orientation_is_ignored_by_the_one_image_reader(tmp_path):
    """A phone JPEG tagged 'rotate 90' is read as stored, by its size and its pixels alike."""
    from PIL import Image

    stored = np.zeros((40, 80, 3), np.uint8)
    stored[:, :40] = 255
    exif = Image.Exif()
    exif[0x0112] = 6
    path = tmp_path / "phone.jpg"
    Image.fromarray(stored).save(path, exif=exif, quality=95)
    assert cv2.imread(str(path)).shape[:2] == (80, 40), "OpenCV would apply the tag"
    rgb = read_rgb(path)
    assert image_size(path) == (80, 40) and rgb.shape == (40, 80, 3)
    assert rgb[:, :30].mean() > 200 and rgb[:, 50:].mean() < 50


def test_truncated_jpeg_is_an_error_naming_it(tmp_path):
    path = tmp_path / "cut.jpg"
    cv2.imwrite(str(path), np.random.default_rng(0).integers(0, 255, (120, 160, 3), dtype=np.uint8))
    path.write_bytes(path.read_bytes()[:3000])
    with pytest.raises(FileNotFoundError, match="cut.jpg: missing, truncated"):
        read_rgb(path)


@pytest.mark.parametrize(
    "args, message",
    [
        (["map", "{scene}", "{tmp}/m.pt", "--prior-weight", "nan"], "--prior-weight must be a finite number"),
        (["map", "{scene}", "{tmp}/m.pt", "--iterations", "0"], "--iterations must be at least 1"),
        (["map", "{scene}", "{tmp}/m.pt", "--laplace-b", "-1"], "--laplace-b must be greater than 0"),
        (["map", "{scene}", "{tmp}/m.pt", "--max-lr", "inf"], "--max-lr must be a finite number"),
        (["map", "{scene}", "{tmp}/m.pt", "--seed", "-3"], "--seed must be at least 0"),
        (["map", "{scene}", "{tmp}/m.pt", "--buffer-size", "10", "--batch-size", "20"], "must not exceed --buffer"),
        (["map", "{scene}", "{tmp}/m.pt", "--device", "gpu"], "--device 'gpu' is not a device"),
        (["map", "{scene}", "{tmp}/m.pt", "--encoder", "randomdir/my.pt"], "randomdir/my.pt: encoder weights not"),
        (["map", "{scene}", "{tmp}/m.pt", "--encoder", "{tmp}/garbage.bin"], "garbage.bin: not a torch weights"),
        (["map", "{scene}", "{tmp}/m.pt", "--encoder", "{tmp}/a_map.pt"], "a_map.pt: holds no encoder weights"),
        (["map", "{scene}", "{tmp}/folder"], "folder: is a folder; give the map a file path"),
        (["map", "{scene}", "{tmp}/m.pt", "--aug-scale-min", "0.001", "--short-side", "480"],
         "--aug-scale-min 0.001: the smallest rescaled image would be 0.5 px on its shorter side"),
        (["map", "{scene}", "{tmp}/w.pt"], "w.pt.work: is a file, where this run keeps"),
        (["map", "{scene}", "{tmp}/m.pt", "--laplace-b", "0.3"],
         "--laplace-b does not apply to --prior none; it is read by --prior laplace-nll or --prior laplace-wd"),
        (["map", "{scene}", "{tmp}/m.pt", "--prior", "rgbd-laplace", "--laplace-b", "0.3"],
         "--laplace-b does not apply to --prior rgbd-laplace"),
        (["map", "{scene}", "{tmp}/m.pt", "--prior", "laplace-nll", "--diffusion-prior", "{tmp}/d.pt"],
         "--diffusion-prior does not apply to --prior laplace-nll; it is read by --prior diffusion"),
        (["map", "{scene}", "{tmp}/m.pt", "--prior-weight", "2"], "--prior-weight does not apply to --prior none"),
        (["reconstruct", "{scene}", "{tmp}/r", "--depth-network", "{tmp}/d.pt"],
         "--depth-network does not apply to --prior none; it is read by --prior mono-laplace"),
        (["reconstruct", "{scene}", "{tmp}/w"], "w.work: is a file, where this run keeps"),
        (["map", "{scene}", "{tmp}/garbage.bin/m.pt"], "garbage.bin is a file and not a folder"),
        (["map", "{scene}", "{tmp}/m.pt", "--layout", "7scenes"], "does not look like --layout 7scenes"),
        (["map", "{scene}", "{tmp}/m.pt", "--prior", "laplace-nll", "--depth-prior", "{tmp}/zero_b.json"],
         "zero_b.json: the prior's b must be a finite number of metres above 0; got 0"),
        (["localize", "{tmp}/a_map.pt", "{scene}", "--poses-out", "{tmp}/folder"], "folder: is a folder"),
        (["localize", "{tmp}/a_map.pt", "{scene}", "--poses-out", "x", "--threshold-px", "0"], "--threshold-px"),
        (["localize", "{tmp}/a_map.pt", "{scene}", "--poses-out", "{tmp}/p.txt", "--min-iterations", "500",
          "--max-iterations", "100"], "--min-iterations (500) must not exceed --max-iterations (100)"),
        (["pretrain-encoder", "--out", "{tmp}/pt", "--room-pairs", "0", "--photo-pairs", "0"],
         "--room-pairs 0 needs --photo-pairs 1 or more"),
        (["reconstruct", "{scene}", "{tmp}/r", "--focal", "nan"], "--focal must be a finite number"),
        (["reconstruct", "{scene}", "{tmp}/folder"], "folder: already exists"),
        (["reconstruct", "{scene}", "{tmp}/r", "--cooldown-inlier-ratio", "2"], "must be at most 1"),
        (["sample-prior", "--out", "{tmp}/folder"], "folder: already exists"),
        (["synth", "{tmp}/rooms", "--query-frames", "1"], "--query-frames must be 0 or at least 2"),
        (["demo", "--out", "{tmp}/demo", "--query-frames", "1"], "--query-frames must be at least 2"),
        (["demo", "--out", "{tmp}/demo", "--buffer-size", "100"], "--buffer-size must be at least 5120"),
        (["demo", "--out", "{tmp}/garbage.bin"], "garbage.bin: is a file; give the demo's report a folder path"),
        (["synth", "{tmp}/garbage.bin"], "garbage.bin: is a file; give the scenes a folder path"),
        (["convert", "{scene}", "{tmp}/garbage.bin/split"], "cannot write the ACE split there, "),
        (["convert", "{scene}", "{tmp}/folder"], "folder: already exists; choose a new folder for the ACE split"),
        (["demo", "--out", "{tmp}/old_demo"], "old_demo: holds a demo made with other settings (--seed 5 -> 0)"),
        (["demo", "--out", "{tmp}"], "is not empty and holds no settings.json of a demo"),
        (["evaluate-poses", "{tmp}/p.txt", "{scene}", "--json", "{tmp}/folder"], "folder: is a folder"),
    ],
)
def test_bad_options_and_paths_are_refused_before_any_work(args, message, tmp_path, capsys):
    scene = _ace_split(tmp_path / "scene")
    (tmp_path / "garbage.bin").write_bytes(b"not a pickle at all")
    (tmp_path / "folder").mkdir()
    (tmp_path / "w.pt.work").write_text("a file where a work folder goes")
    (tmp_path / "w.work").write_text("a file where a work folder goes")
    torch.save({"format": "scrpriors-map", "head": {}}, tmp_path / "a_map.pt")
    zero_b = {"format": "scrpriors-depth-prior", "mu": 2.0, "b": 0, "num_depths": 10, "sources": ["x"]}
    (tmp_path / "zero_b.json").write_text(json.dumps(zero_b))
    (tmp_path / "old_demo").mkdir()
    (tmp_path / "old_demo" / "settings.json").write_text(json.dumps(asdict(with_machine_defaults(DemoConfig(seed=5)))))
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    assert main([a.format(tmp=tmp_path, scene=scene) for a in args]) == 2
    assert message in capsys.readouterr().err
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before, "nothing may be written"


@pytest.mark.parametrize(
    "args, message",
    [
        (["sample-prior", "--out", "{tmp}/s", "--count", "0"], "argument --count: must be at least 1; got 0"),
        (["sample-prior", "--out", "{tmp}/s", "--points", "-2"], "argument --points: must be at least 1; got -2"),
        (["sample-prior", "--out", "{tmp}/s", "--seed", "-1"], "argument --seed: must be at least 0; got -1"),
        (["synth", "{tmp}/rooms", "--scenes", "-3"], "argument --scenes: must be at least 1; got -3"),
        (["synth", "{tmp}/rooms", "--first-seed", "-1"], "argument --first-seed: must be at least 0"),
        (["fit-depth-prior", "{tmp}", "--out", "{tmp}/p.json", "--max-frames", "0"], "argument --max-frames"),
        (["evaluate-poses", "{tmp}/p.txt", "{tmp}", "--inlier-threshold", "nan"], "must be a finite number; got nan"),
        (["evaluate-poses", "{tmp}/p.txt", "{tmp}", "--inlier-threshold", "-1"], "argument --inlier-threshold"),
        (["evaluate-poses", "{tmp}/p.txt", "{tmp}", "--min-confidence", "-5"], "argument --min-confidence"),
        (["synth", "{tmp}/rooms", "--scenes", "two"], "argument --scenes: invalid integer value: 'two'"),
        (["convert", "{tmp}", "{tmp}/split", "--split", "bogus"], "argument --split: invalid choice: 'bogus'"),
    ],
)
def test_counts_seeds_and_thresholds_out_of_range_are_refused_by_the_parser(args, message, tmp_path, capsys):
    with pytest.raises(SystemExit) as done:
        main([a.format(tmp=tmp_path) for a in args])
    assert done.value.code == 2 and message in capsys.readouterr().err
    assert not any(tmp_path.iterdir()), "nothing may be written"


def test_random_encoder_is_parsed_exactly():
    from scrpriors.nets.encoder import load_encoder

    assert load_encoder("random:7")[1].source == "random:7"
    with pytest.raises(FileNotFoundError, match="random7: encoder weights not found"):
        load_encoder("random7")


def test_configs_refuse_out_of_range_values_when_made():
    with pytest.raises(ValueError, match="--laplace-mu must be greater than 0; got 0.0"):
        config_from_preset("cpu", laplace_mu=0.0)
    with pytest.raises(ValueError, match="--prior must be one of"):
        reconstruct_config("cpu", prior="gaussian")
    with pytest.raises(ValueError, match="--min-lr .* must not exceed --max-lr"):
        reconstruct_config("cpu", min_lr=0.1)
    with pytest.raises(ValueError, match="--mapping-frames must be 0 or at least 2"):
        SynthConfig(mapping_frames=1)


def test_version_is_printed(capsys):
    with pytest.raises(SystemExit) as done:
        main(["--version"])
    assert done.value.code == 0 and capsys.readouterr().out.startswith("scrpriors ")


def test_depth_prior_on_all_zero_depth_is_refused_before_mapping(tmp_path):
    scene = load_scene(_ace_split(tmp_path / "s", depth_mm=0))
    config = config_from_preset("cpu", prior="rgbd-laplace", iterations=10, buffer_size=1024, batch_size=64)
    with pytest.raises(DatasetError, match="hold no valid depth"):
        map_scene(scene, tmp_path / "m.pt", config)
    assert not (tmp_path / "m.pt.work").exists()
