import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from scrpriors.cli import main


def test_map_localize_and_fit_prior_from_the_command_line(data_dir, tmp_path, capsys):
    stairs = data_dir / "7scenes-stairs-mini" / "stairs"
    split = tmp_path / "train"
    assert main(["convert", str(stairs), str(split), "--split", "train"]) == 0
    map_path = tmp_path / "stairs.map.pt"
    args = [
        "map",
        str(split),
        str(map_path),
        "--prior",
        "laplace-wd",
        "--buffer-size",
        "4096",
        "--batch-size",
        "512",
        "--iterations",
        "20",
    ]
    assert main(args) == 0
    poses = tmp_path / "poses.txt"
    assert main(["localize", str(map_path), str(stairs), "--poses-out", str(poses)]) == 0
    out = capsys.readouterr().out
    assert "5cm/5deg" in out and "ms per image" in out
    assert len(poses.read_text().splitlines()) == 6
    depth_out = tmp_path / "depth"
    assert main(["evaluate-depth", str(map_path), str(split), "--depth-out", str(depth_out)]) == 0
    assert "abs_rel" in capsys.readouterr().out
    pngs = sorted(depth_out.glob("*.png"))
    assert len(pngs) == len(list((split / "rgb").iterdir()))
    depth_mm = cv2.imread(str(pngs[0]), cv2.IMREAD_UNCHANGED)
    assert depth_mm.dtype == np.uint16 and depth_mm.shape == (60, 80)
    prior_file = tmp_path / "prior.json"
    assert main(["fit-depth-prior", str(split), "--out", str(prior_file)]) == 0
    prior = json.loads(prior_file.read_text())
    assert 0.3 < prior["mu"] < 5 and prior["b"] > 0


@pytest.mark.parametrize(
    "args, message",
    [
        (["map", "{tmp}/missing", "{tmp}/m.pt"], "missing: no such folder"),
        (
            ["localize", "{tmp}/none.pt", "{stairs}", "--poses-out", "{tmp}/p.txt"],
            "none.pt: map file not found",
        ),
        (["map", "{stairs}", "{tmp}/m.pt", "--prior", "gaussian"], "--prior must be one of none, laplace-nll"),
    ],
)
def test_errors_name_the_problem(args, message, tmp_path, data_dir, capsys):
    stairs = data_dir / "7scenes-stairs-mini" / "stairs"
    filled = [a.format(tmp=tmp_path, stairs=stairs) for a in args]
    assert main(filled) == 2
    assert message in capsys.readouterr().err


def test_preset_option_reaches_the_config_once(data_dir, tmp_path):
    """`--preset` is also a MappingConfig field; it used to reach the preset helper twice."""
    stairs = data_dir / "7scenes-stairs-mini" / "stairs"
    split = tmp_path / "train"
    assert main(["convert", str(stairs), str(split), "--split", "train"]) == 0
    args = ["map", str(split), str(tmp_path / "m.pt"), "--preset", "cpu", "--buffer-size", "2048",
            "--batch-size", "256", "--iterations", "3"]
    assert main(args) == 0
    from scrpriors.mapfile import load_map

    assert load_map(tmp_path / "m.pt").config["preset"] == "cpu"


SHIPPED_PRIOR = Path(__file__).resolve().parents[1] / "scrpriors" / "weights" / "diffusion-rooms.pt"
TINY_MAP = ["--buffer-size", "2048", "--batch-size", "256", "--iterations", "30"]


@pytest.fixture(scope="module")
def stairs_split(data_dir, tmp_path_factory):
    split = tmp_path_factory.mktemp("stairs") / "train"
    assert main(["convert", str(data_dir / "7scenes-stairs-mini" / "stairs"), str(split), "--frames", "every:2"]) == 0
    assert len(list((split / "rgb").iterdir())) >= 2
    assert main(["fit-depth-prior", str(split), "--out", str(split.parent / "prior.json")]) == 0
    return split


@pytest.mark.parametrize(
    "args",
    [
        ["map", "{split}", "{tmp}/nll.pt", "--prior", "laplace-nll", "--depth-prior", "{split}/../prior.json"],
        ["map", "{split}", "{tmp}/diff.pt", "--prior", "diffusion", "--diffusion-prior", str(SHIPPED_PRIOR)],
        ["map", "{split}", "{tmp}/sift.pt", "--encoder", "dense-sift"],
        ["map", "{split}", "{tmp}/random.pt", "--encoder", "random:3"],
    ],
    ids=["depth-prior", "diffusion-prior-file", "dense-sift", "random-encoder"],
)
def test_readme_map_options_run_through_main(stairs_split, tmp_path, args):
    from scrpriors.mapfile import load_map

    filled = [a.format(split=stairs_split, tmp=tmp_path) for a in args]
    assert main([*filled, *TINY_MAP]) == 0
    recorded = load_map(Path(filled[2])).config
    given = dict(zip(filled[3::2], filled[4::2], strict=True))
    assert recorded["prior"] == given.get("--prior", "none")
    if "--depth-prior" in given:
        prior = json.loads(Path(given["--depth-prior"]).read_text())
        assert recorded["depth_prior"] == given["--depth-prior"] and 0.3 < prior["mu"] < 5
    if "--encoder" in given:
        assert load_map(Path(filled[2])).encoder.source == given["--encoder"]


def test_readme_synth_and_prior_training_options_run_through_main(tmp_path):
    rooms = tmp_path / "rooms"
    synth = ["synth", str(rooms), "--scenes", "2", "--mapping-frames", "2", "--query-frames", "2", "--points", "300",
             "--width", "64", "--height", "48"]
    assert main(synth) == 0
    assert sorted(p.name for p in rooms.iterdir()) == ["scene-0000", "scene-0001"]
    assert len(list((rooms / "scene-0001" / "test" / "rgb").iterdir())) == 2
    unique = tmp_path / "unique"
    assert main(["synth", str(unique), "--scenes", "1", "--mapping-frames", "2", "--query-frames", "0", "--points",
                 "300", "--width", "64", "--height", "48", "--variant", "unique", "--first-seed", "7"]) == 0
    description = (unique / "scene-0007" / "scene.txt").read_text()
    assert "seed 7" in description and "variant unique" in description
    run = tmp_path / "prior-run"
    train = ["train-diffusion-prior", str(rooms), "--out", str(run), "--max-minutes", "0", "--steps", "50",
             "--batch-size", "1", "--points", "256", "--warmup-steps", "1", "--width", "0.25"]
    assert main(train) == 0
    from scrpriors.prior_models.diffusion_model import load_diffusion_model

    assert load_diffusion_model(run / "prior.pt").record["steps"] == 1, "--max-minutes 0 stops after one step"


def test_help_gives_the_default_of_a_list_option(capsys):
    """`--focal-search` takes several values; its help used to omit the default the README quotes."""
    with pytest.raises(SystemExit) as done:
        main(["reconstruct", "--help"])
    assert done.value.code == 0
    help_text = " ".join(capsys.readouterr().out.split())
    assert "(default: 0.8 0.9 1.1 1.25)" in help_text
