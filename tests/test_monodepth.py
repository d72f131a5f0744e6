"""The depth network: its training lowers the depth error of its views (and, at the shipped
network's scale, of held-out rooms) and resumes only with its own settings; its predictions
cover the image; a file that is not one (or belongs to other encoder weights) is refused
naming it; mono-laplace pulls depth to the prediction, in `map` and in `reconstruct`."""

import json

import numpy as np
import pytest
import torch

from scrpriors.cli import main
from scrpriors.geometry import Intrinsics
from scrpriors.mapping.batch import make_batch
from scrpriors.mapping.priors import build_prior
from scrpriors.monodepth.config import DepthTrainConfig
from scrpriors.monodepth.network import SHIPPED_DEPTH, load_depth_network, save_depth_network
from scrpriors.monodepth.training import EncodedViews, depth_errors, train_depth_network
from scrpriors.nets.depth_decoder import DepthDecoder
from scrpriors.nets.image_depth_net import ImageDepthNet

TINY = {"rooms": 8, "frames_per_room": 3, "validation_rooms": 2, "variants": 1, "decoder_width": 32,
        "batch_size": 8, "warmup_steps": 20, "validate_every": 1000, "lr": 2e-3}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("depth") / "run"
    options = [item for name, value in TINY.items() for item in (f"--{name.replace('_', '-')}", str(value))]
    assert main(["train-depth-network", "--out", str(out), *options, "--steps", "200", "--max-minutes", "30"]) == 0
    return out, json.loads((out / "depth.json").read_text())


def test_training_lowers_the_depth_error_of_its_views(trained):
    out, record = trained
    assert record["steps"] == 200 and record["validation"]["step"] == 200 and not record["data"]["seven_scenes_used"]
    training_views = max(out.glob("views/encoded-*.pt"), key=lambda p: p.stat().st_size)
    views = EncodedViews(**torch.load(training_views, weights_only=True))
    torch.manual_seed(0)
    untrained = depth_errors(DepthDecoder(TINY["decoder_width"]), views, torch.device("cpu"))
    decoder = load_depth_network(out / "depth.pt", torch.device("cpu")).network
    learned = depth_errors(decoder, views, torch.device("cpu"))
    assert learned["abs_rel"] < 0.7 * untrained["abs_rel"], (untrained, learned)


def test_an_image_network_trains_and_predicts_without_the_encoder(tmp_path):
    out = tmp_path / "image"
    settings = {**TINY, "rooms": 4, "validation_rooms": 1, "network": "image", "steps": 120}
    options = [item for name, value in settings.items() for item in (f"--{name.replace('_', '-')}", str(value))]
    assert main(["train-depth-network", "--out", str(out), *options]) == 0
    record = json.loads((out / "depth.json").read_text())
    assert "gray image" in record["what"] and record["validation"]["step"] == 120
    views = EncodedViews(**torch.load(max(out.glob("views/encoded-*.pt"), key=lambda p: p.stat().st_size),
                                      weights_only=True))
    assert views.features_nchw.shape[1:] == (1, 240, 320)
    torch.manual_seed(0)
    untrained = depth_errors(ImageDepthNet(TINY["decoder_width"]), views, torch.device("cpu"))
    network = load_depth_network(out / "depth.pt", torch.device("cpu"))
    assert network.encoder is None
    learned = depth_errors(network.network, views, torch.device("cpu"))
    assert learned["abs_rel"] < 0.7 * untrained["abs_rel"], (untrained, learned)
    rgb = np.random.default_rng(0).integers(0, 255, (300, 500, 3), dtype=np.uint8)
    prediction = network.predict(rgb, Intrinsics.from_focal(400.0, 500, 300))
    assert prediction.depth_hw.shape == (300, 500) and (prediction.depth_hw > 0).all()


def test_training_reads_a_real_scan_given_with_scenes(scannet_export, tmp_path):
    """A user's RGB-D scan (`--scenes`) joins the rendered rooms, and the record names it."""
    scan = scannet_export()
    out = tmp_path / "mixed"
    settings = {**TINY, "rooms": 1, "frames_per_room": 2, "validation_rooms": 1, "network": "image", "steps": 2}
    options = [item for name, value in settings.items() for item in (f"--{name.replace('_', '-')}", str(value))]
    assert main(["train-depth-network", "--out", str(out), *options, "--scenes", str(scan), "--scene-frames", "4"]) == 0
    data = json.loads((out / "depth.json").read_text())["data"]
    assert data["real_scans"] == [{"folder": str(scan), "layout": "scannet", "views": 4}]
    assert data["procedural_rooms"] == 1 and data["seven_scenes_used"] is False


def test_the_shipped_network_beat_its_start_on_held_out_rooms():
    record = json.loads(SHIPPED_DEPTH.with_suffix(".json").read_text())
    start, end = record["validation_at_start"], record["validation"]
    assert end["abs_rel"] < 0.8 * start["abs_rel"] and end["abs_rel_median_scaled"] < start["abs_rel_median_scaled"]
    assert not record["data"]["seven_scenes_used"]
    load_depth_network("scrpriors", torch.device("cpu"))  # on the shipped encoder it was trained on, any generation


def test_resuming_with_other_rooms_is_refused_before_rendering(trained, tmp_path):
    out, _ = trained
    with pytest.raises(ValueError, match="other --rooms"):
        train_depth_network(out, DepthTrainConfig(**{**TINY, "rooms": 4}, steps=300), torch.device("cpu"))


def test_prediction_covers_the_image_with_positive_depth_and_scale(trained):
    out, _ = trained
    network = load_depth_network(out / "depth.pt", torch.device("cpu"))
    rgb = np.random.default_rng(0).integers(0, 255, (300, 500, 3), dtype=np.uint8)
    prediction = network.predict(rgb, Intrinsics.from_focal(400.0, 500, 300))
    assert prediction.depth_hw.shape == prediction.scale_hw.shape == (300, 500)
    assert (prediction.depth_hw > 0).all() and (prediction.scale_hw > 0).all()
    wider = network.predict(rgb, Intrinsics.from_focal(800.0, 500, 300))
    # The canonical camera: twice the focal length, twice the depth (up to what the rays, also focal-scaled, change).
    np.testing.assert_allclose(wider.depth_hw, 2 * prediction.depth_hw, rtol=0.05)


def test_a_file_that_is_not_a_depth_network_is_refused_naming_it(tmp_path):
    text = tmp_path / "notes.pt"
    text.write_text("not weights")
    with pytest.raises(ValueError, match="notes.pt: not a torch file"):
        load_depth_network(text, torch.device("cpu"))
    encoder_like = tmp_path / "encoder.pt"
    torch.save({"conv1.weight": torch.zeros(1)}, encoder_like)
    with pytest.raises(ValueError, match="encoder.pt: not a depth network"):
        load_depth_network(encoder_like, torch.device("cpu"))
    other = save_depth_network(tmp_path / "other.pt", DepthDecoder(8), "0" * 64)
    with pytest.raises(ValueError, match="other.pt: this depth network was trained on other encoder weights"):
        load_depth_network(other, torch.device("cpu"))
    with pytest.raises(FileNotFoundError, match="missing.pt: depth network not found"):
        load_depth_network(tmp_path / "missing.pt", torch.device("cpu"))


def test_the_cli_names_a_bad_depth_network_before_any_work(tmp_path, capsys):
    bad = tmp_path / "bad.pt"
    bad.write_text("x")
    scene = tmp_path / "images"
    scene.mkdir()
    import cv2

    for i in range(2):
        cv2.imwrite(str(scene / f"{i}.png"), np.full((48, 64, 3), 100 * i, np.uint8))
    args = ["reconstruct", str(scene), str(tmp_path / "out"), "--prior", "mono-laplace", "--depth-network", str(bad)]
    assert main(args) == 2
    assert "bad.pt: not a torch file" in capsys.readouterr().err
    assert not (tmp_path / "out").exists() and not (tmp_path / "out.work").exists()


def test_mono_laplace_pulls_depth_to_the_prediction_harder_where_it_is_sure():
    prior = build_prior("mono-laplace", None, 1.73, 0.6)
    depth = torch.tensor([2.0, 2.0, 2.0], requires_grad=True)
    coords_b3 = torch.stack([torch.zeros(3), torch.zeros(3), depth], 1)
    eye = torch.eye(4)[:3].expand(3, 3, 4)
    k = torch.tensor([[100.0, 0, 0], [0, 100.0, 0], [0, 0, 1]]).expand(3, 3, 3)
    network = torch.tensor([[3.0, 0.1], [3.0, 1.0], [0.0, 0.5]])  # the last has no prediction
    batch = make_batch(coords_b3, eye, eye, k, torch.zeros(3, 2), None, 0, 10, network)
    prior(batch).backward()
    assert depth.grad[0] < depth.grad[1] < 0 and depth.grad[2] == 0


@pytest.fixture(scope="module")
def small_room(tmp_path_factory):
    from scrpriors.data.synthetic.generate import SynthConfig, synthesize_scene

    config = SynthConfig(mapping_frames=6, query_frames=0, points=100, layout="rectangle", gaze="inward")
    return synthesize_scene(11, tmp_path_factory.mktemp("room") / "scene", config).mapping


def test_map_with_mono_laplace_trains_with_the_prior_term(trained, small_room, tmp_path, monkeypatch):
    from scrpriors.mapping import trainer

    terms = []
    original = trainer.mapping_loss

    def recorded(batch, structure, prior):
        terms.append(float(prior.loss(batch).detach()))
        return original(batch, structure, prior)

    monkeypatch.setattr(trainer, "mapping_loss", recorded)
    args = ["map", str(small_room), str(tmp_path / "m.pt"), "--prior", "mono-laplace", "--depth-network",
            str(trained[0] / "depth.pt"), "--buffer-size", "4096", "--batch-size", "512", "--iterations", "12"]
    assert main(args) == 0
    assert len(terms) == 12 and all(np.isfinite(terms)) and any(t != 0 for t in terms)


def test_reconstruct_seeds_from_the_network_and_maps_with_mono_laplace(trained, small_room, tmp_path):
    from scrpriors.sfm.poses_file import read_poses_file

    tiny = ["--seed-candidates", "1", "--seed-iterations", "20", "--round-iterations", "20", "--warmup-iterations",
            "5", "--cooldown-iterations", "5", "--final-iterations", "20", "--final-pose-wait", "5", "--batch-size",
            "256", "--augmented-passes", "1", "--max-rounds", "1"]
    out = tmp_path / "out"
    args = ["reconstruct", str(small_room), str(out), "--prior", "mono-laplace", "--seed-without-depth", "network",
            "--depth-network", str(trained[0] / "depth.pt"), *tiny]
    assert main(args) == 0
    assert len(read_poses_file(out / "poses_final.txt")) == 6
