"""Mapping on small real subsets: a map that localizes, resuming, determinism."""

import numpy as np
import pytest
import torch

from scrpriors.data import load_scene
from scrpriors.localize.localizer import LocalizeConfig, localize_scene
from scrpriors.mapfile import load_map
from scrpriors.mapping import trainer
from scrpriors.mapping.config import config_from_preset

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


def _head_state(path):
    return load_map(path).head.state_dict()


def test_same_seed_same_map_and_resume_after_interruption(kitchen_frames, tmp_path, monkeypatch):
    scene = kitchen_frames.subset([0, 1, 2])
    config = config_from_preset("cpu", **TINY)
    reference = trainer.map_scene(scene, tmp_path / "a.pt", config).map_path
    again = trainer.map_scene(scene, tmp_path / "b.pt", config).map_path
    for key, value in _head_state(reference).items():
        assert torch.equal(value, _head_state(again)[key]), key

    calls = {"count": 0}
    real_loss = trainer.mapping_loss

    def interrupted_loss(*args):
        calls["count"] += 1
        if calls["count"] == 25:
            raise KeyboardInterrupt
        return real_loss(*args)

    monkeypatch.setattr(trainer, "mapping_loss", interrupted_loss)
    with pytest.raises(KeyboardInterrupt):
        trainer.map_scene(scene, tmp_path / "c.pt", config)
    assert not (tmp_path / "c.pt").exists(), "no map may be written by an interrupted run"
    monkeypatch.setattr(trainer, "mapping_loss", real_loss)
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
