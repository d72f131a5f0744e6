"""Mapping on small real subsets: a map that localizes, resuming, determinism."""

import numpy as np
import pytest
import torch

from scrpriors.data import load_scene
from scrpriors.localize.localizer import LocalizeConfig, localize_scene
from scrpriors.mapfile import load_map
from scrpriors.mapping import trainer
from scrpriors.mapping.config import config_from_preset
from scrpriors.resumable import TrainingDiverged

TINY = {"buffer_size": 8192, "batch_size": 512, "iterations": 40, "checkpoint_seconds": 0.0}


@pytest.fixture(scope="module")
def kitchen_frames(data_dir):
    return load_scene(data_dir / "7scenes-redkitchen", frames="every:25").subset(list(range(8)))


def test_map_localizes_its_own_frames(kitchen_frames, tmp_path):
    """With the untrained default encoder the head needs ~1000 iterations to fit 8 frames."""
    config = config_from_preset("cpu", buffer_size=16384, batch_size=2048, iterations=1200)
    result = trainer.map_scene(kitchen_frames, tmp_path / "kitchen.map.pt", config)
    assert result.iterations == 1200 and not (tmp_path / "kitchen.map.pt.work").exists()
    queries = kitchen_frames
    located = localize_scene(result.map_path, queries, LocalizeConfig(), tmp_path / "poses.txt")
    assert located.summary.percent_within["10cm/5deg"] >= 50.0
    assert located.summary.median_translation_m < 0.10
    lines = (tmp_path / "poses.txt").read_text().splitlines()
    assert [line.split()[0] for line in lines] == [f.name for f in queries.frames]
    assert all(len(line.split()) == 11 for line in lines)


def test_map_localizes_frames_it_was_not_made_from(data_dir, tmp_path):
    """Queries a third of a second from the nearest mapping frame, never seen in mapping."""
    frames = load_scene(data_dir / "7scenes-redkitchen", frames="every:10").subset(list(range(16)))
    mapping, queries = frames.subset(list(range(0, 16, 2))), frames.subset(list(range(1, 16, 2)))
    config = config_from_preset("cpu", buffer_size=16384, batch_size=2048, iterations=1200)
    result = trainer.map_scene(mapping, tmp_path / "kitchen.map.pt", config)
    located = localize_scene(result.map_path, queries, LocalizeConfig(), tmp_path / "poses.txt")
    assert located.summary.percent_within["10cm/5deg"] >= 50.0
    assert located.summary.median_translation_m < 0.10


def _head_state(path):
    return load_map(path).heads[0].state_dict()


def _interrupt_mapping(monkeypatch, scene, map_path, config, at_call):
    """Run `map_scene` until Ctrl-C arrives at the `at_call`-th loss, then restore the loss."""
    real_loss = trainer.mapping_loss
    calls = {"count": 0}

    def interrupted_loss(*args):
        calls["count"] += 1
        if calls["count"] == at_call:
            raise KeyboardInterrupt
        return real_loss(*args)

    monkeypatch.setattr(trainer, "mapping_loss", interrupted_loss)
    with pytest.raises(KeyboardInterrupt):
        trainer.map_scene(scene, map_path, config)
    monkeypatch.setattr(trainer, "mapping_loss", real_loss)


def test_same_seed_same_map_and_resume_after_interruption(kitchen_frames, tmp_path, monkeypatch):
    scene = kitchen_frames.subset([0, 1, 2])
    config = config_from_preset("cpu", **TINY)
    reference = trainer.map_scene(scene, tmp_path / "a.pt", config).map_path
    again = trainer.map_scene(scene, tmp_path / "b.pt", config).map_path
    for key, value in _head_state(reference).items():
        assert torch.equal(value, _head_state(again)[key]), key

    _interrupt_mapping(monkeypatch, scene, tmp_path / "c.pt", config, at_call=25)
    assert not (tmp_path / "c.pt").exists(), "no map may be written by an interrupted run"
    resumed = trainer.map_scene(scene, tmp_path / "c.pt", config)
    assert resumed.resumed_from == 24 and resumed.buffer_seconds == 0.0
    for key, value in _head_state(reference).items():
        assert torch.equal(value, _head_state(resumed.map_path)[key]), key


def test_rgbd_prior_without_depth_is_refused(tmp_path, data_dir):
    from scrpriors.data.scene import DatasetError, Scene

    scene = load_scene(data_dir / "7scenes-redkitchen", frames="range:0:2")
    no_depth = Scene(
        scene.root, tuple(type(f)(f.name, f.image_path, f.intrinsics, f.cam_to_world) for f in scene.frames)
    )
    with pytest.raises(DatasetError, match="needs depth maps"):
        trainer.map_scene(no_depth, tmp_path / "m.pt", config_from_preset("cpu", prior="rgbd-laplace", **TINY))
    assert not np.any([p.name.endswith(".pt") for p in tmp_path.iterdir()])


def _optimisation(scaler=None, **settings):
    from scrpriors.nets.head import Head

    torch.manual_seed(0)
    head = Head(torch.zeros(3), 0, in_channels=8)
    config = config_from_preset("cpu", iterations=10, **settings)
    optimisation = trainer._Optimisation(head, config, torch.device("cpu"))
    if scaler is not None:
        optimisation.scaler = scaler
    return optimisation


def _step(optimisation, scale=1.0):
    loss = optimisation.head(torch.ones(4, 8)).sum() * scale
    optimisation.step(loss)


def test_resume_across_devices_restores_everything_but_a_missing_loss_scale():
    """A CPU run saves a disabled scaler's empty state; an enabled (CUDA-like) scaler starts afresh."""
    cpu = _optimisation()
    _step(cpu)
    saved = cpu.state(1)
    gpu_like = _optimisation(torch.amp.GradScaler("cpu", enabled=True))
    assert gpu_like.restore(saved) == 1
    assert gpu_like.schedule.last_epoch == 1 and gpu_like.scaler.get_scale() == 65536.0
    for key, value in cpu.head.state_dict().items():
        assert torch.equal(value, gpu_like.head.state_dict()[key])
    _step(gpu_like)
    back_on_cpu = _optimisation()
    assert back_on_cpu.restore(gpu_like.state(2)) == 2 and back_on_cpu.schedule.last_epoch == 2


def test_schedule_waits_while_the_loss_scaler_skips_steps():
    optimisation = _optimisation(torch.amp.GradScaler("cpu", enabled=True))
    before = [p.detach().clone() for p in optimisation.head.parameters()]
    _step(optimisation, scale=float("inf"))
    assert optimisation.schedule.last_epoch == 0, "a skipped step must not advance the learning rate"
    assert all(torch.equal(a, b) for a, b in zip(before, optimisation.head.parameters(), strict=True))
    _step(optimisation)
    assert optimisation.schedule.last_epoch == 1


@pytest.mark.parametrize("cycle", [True, False])
def test_beta1_cycles_only_when_asked(cycle):
    optimisation = _optimisation(cycle_beta1=cycle)
    for _ in range(5):
        _step(optimisation)
    assert (optimisation.optimizer.param_groups[0]["betas"][0] != 0.9) == cycle


def test_nan_loss_stops_mapping_keeps_the_last_checkpoint_and_writes_no_map(kitchen_frames, tmp_path, monkeypatch):
    scene = kitchen_frames.subset([0, 1])
    real_loss = trainer.mapping_loss
    calls = {"count": 0}

    def diverging_loss(*args):
        calls["count"] += 1
        loss = real_loss(*args)
        return loss * float("nan") if calls["count"] > 130 else loss

    monkeypatch.setattr(trainer, "mapping_loss", diverging_loss)
    saved = []
    monkeypatch.setattr(trainer.WorkFolder, "save", lambda self, name, payload: saved.append(payload["iteration"]))
    config = config_from_preset("cpu", **{**TINY, "iterations": 300, "checkpoint_seconds": 1e9})
    with pytest.raises(TrainingDiverged, match="at step 130.*lower --max-lr"):
        trainer.map_scene(scene, tmp_path / "m.pt", config)
    assert not (tmp_path / "m.pt").exists() and saved == []
    assert (tmp_path / "m.pt.work" / "buffer.pt").is_file(), "what the next run can use is kept"


def test_ctrl_c_saves_a_checkpoint_that_the_next_run_resumes(kitchen_frames, tmp_path, monkeypatch):
    scene = kitchen_frames.subset([0, 1])
    config = config_from_preset("cpu", **{**TINY, "checkpoint_seconds": 1e9})
    _interrupt_mapping(monkeypatch, scene, tmp_path / "m.pt", config, at_call=31)
    assert trainer.map_scene(scene, tmp_path / "m.pt", config).resumed_from == 30


def test_a_changed_pose_file_is_not_resumed_with_the_old_buffer(kitchen_frames, tmp_path, monkeypatch):
    from scrpriors.data.ace_format import write_ace_split

    split = write_ace_split(kitchen_frames.subset([0, 1]), tmp_path / "split")
    config = config_from_preset("cpu", **TINY)
    _interrupt_mapping(monkeypatch, load_scene(split), tmp_path / "m.pt", config, at_call=1)
    pose = sorted((split / "poses").iterdir())[0]
    matrix = np.loadtxt(pose)
    matrix[0, 3] += 0.05
    np.savetxt(pose, matrix)
    result = trainer.map_scene(load_scene(split), tmp_path / "m.pt", config)
    assert result.resumed_from == 0 and result.buffer_seconds > 0


def test_map_file_keeps_far_coordinates_in_fp32_and_weights_in_fp16(tmp_path):
    from scrpriors.mapfile import save_map
    from scrpriors.nets.encoder import EncoderIdentity
    from scrpriors.nets.head import Head

    utm = torch.tensor([447_123.37, 5_411_987.61, 101.25])
    head = Head(utm, 1)
    save_map(tmp_path / "utm.pt", [head], EncoderIdentity("scrpriors", "0" * 64), {})
    loaded = load_map(tmp_path / "utm.pt").heads[0]
    for key, value in head.named_buffers():
        assert torch.equal(loaded.get_buffer(key), value), f"{key} is stored in fp32, as trained"
    for key, value in head.named_parameters():
        assert torch.equal(loaded.get_parameter(key), value.detach().half().float()), key
    near = Head(torch.tensor([101.3, -20.7, 1.2]), 1)
    save_map(tmp_path / "near.pt", [near], EncoderIdentity("scrpriors", "0" * 64), {})
    payload = torch.load(tmp_path / "near.pt", weights_only=True)
    version_1 = {key: value for key, value in payload.items() if key not in ("heads", "global", "clusters")}
    version_1 |= {"version": 1, "head": {k: v.half() for k, v in payload["heads"][0].items()}}
    torch.save(version_1, tmp_path / "old.pt")
    old = load_map(tmp_path / "old.pt")
    assert torch.allclose(old.heads[0].mean, near.mean, atol=0.05), "version-1 maps with an fp16 mean load"
    assert old.global_descriptor is None and old.cluster_centres_k3 is None


def test_a_map_with_nan_weights_is_refused_when_loaded(tmp_path):
    from scrpriors.mapfile import save_map
    from scrpriors.nets.encoder import EncoderIdentity
    from scrpriors.nets.head import Head

    head = Head(torch.zeros(3), 1)
    with torch.no_grad():
        head.fc3.weight[0] = float("nan")
    save_map(tmp_path / "nan.pt", [head], EncoderIdentity("scrpriors", "0" * 64), {})
    with pytest.raises(ValueError, match="nan.pt: the head's weights hold NaN"):
        load_map(tmp_path / "nan.pt")


def test_the_map_keeps_its_short_side_and_localize_uses_it(data_dir, tmp_path):
    from scrpriors.cli import main
    from scrpriors.localize.localizer import ScenePredictor

    map_path = tmp_path / "small.map.pt"
    options = ["--frames", "every:250", "--buffer-size", "4096", "--batch-size", "512", "--iterations", "5"]
    scene = str(data_dir / "7scenes-redkitchen")
    assert main(["map", scene, str(map_path), *options, "--short-side", "240"]) == 0
    assert load_map(map_path).short_side == 240 and load_map(map_path).config["short_side"] == 240
    frame = load_scene(scene, frames="every:250").frames[0]
    pixels_n2, _, intrinsics = ScenePredictor(map_path).predict(frame)
    assert (intrinsics.width, intrinsics.height, intrinsics.fx) == (320, 240, 262.5)
    assert len(pixels_n2) == 40 * 30
