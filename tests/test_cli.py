import json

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
    assert depth_mm.dtype == np.uint16 and depth_mm.shape == (60, 80) and depth_mm.min() >= 1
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
        (["map", "{stairs}", "{tmp}/m.pt", "--prior", "gaussian"], "unknown prior 'gaussian'"),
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
