"""Encoder pre-training: correspondences, the descriptor loss, resumable runs, the CLI."""

from __future__ import annotations

import json
from dataclasses import fields, replace

import numpy as np
import pytest
import torch

from scrpriors.cli import main
from scrpriors.geometry import backproject
from scrpriors.nets.encoder import load_encoder
from scrpriors.pretrain.config import PretrainConfig
from scrpriors.pretrain.losses import descriptor_loss, match_precision
from scrpriors.pretrain.pairs import cell_coordinates, photo_pair, project_visible, room_pair
from scrpriors.pretrain.trainer import pretrain_encoder
from scrpriors.pretrain.views import render_room

TINY = PretrainConfig(
    rooms=1,
    frames_per_room=12,
    max_frame_gap=1,
    validation_rooms=1,
    width=96,
    height=72,
    steps=3,
    room_pairs=1,
    photo_pairs=1,
    anchors=32,
    warmup_steps=1,
    validate_every=2,
)


@pytest.fixture(scope="module")
def tiny_room():
    return render_room(7, replace(TINY, width=160, height=120, frames_per_room=32))


def test_room_matches_see_the_same_surface_point(tiny_room):
    coords_a = cell_coordinates(tiny_room, 0)
    pose_b, intrinsics_b = tiny_room.cam_to_world[1], tiny_room.intrinsics(1)
    pixels_b, seen = project_visible(coords_a, tiny_room.depth[1], pose_b, intrinsics_b)
    u, v = np.round(pixels_b[seen]).astype(int).T
    cam = backproject(u.astype(float), v.astype(float), tiny_room.depth[1][v, u].astype(np.float64), intrinsics_b)
    seen_in_b = cam @ pose_b[:3, :3].T + pose_b[:3, 3]
    assert seen.mean() > 0.3
    assert np.median(np.linalg.norm(seen_in_b - coords_a[seen], axis=1)) < 0.02
    pair = room_pair([tiny_room], np.random.default_rng(0), max_gap=2)
    assert len(pair.cells_a) >= 0.125 * len(pair.coords_a) and pair.room == 0


def test_photo_matches_show_the_same_photo_point():
    pair = photo_pair(np.random.default_rng(3), (120, 160))
    pixels_a = np.stack([pair.cells_a % 20, pair.cells_a // 20], 1) * 8 + 4
    a = pair.gray_a[pixels_a[:, 1], pixels_a[:, 0]]
    u, v = np.round(pair.pixels_b).astype(int).T
    b = pair.gray_b[v, u]
    matched = np.corrcoef(a, b)[0, 1]
    shuffled = np.corrcoef(a, np.random.default_rng(0).permutation(b))[0, 1]
    assert matched > 0.6 > abs(shuffled) + 0.4


def test_descriptor_loss_and_precision_reward_true_matches():
    generator = torch.Generator().manual_seed(0)
    features = torch.randn(16, 6, 8, generator=generator)
    cells = torch.arange(48)
    centres = torch.stack([cells % 8, cells // 8], 1).float() * 8 + 4
    shifted = centres.roll(5, 0)
    true_loss = descriptor_loss(features, features, cells, centres, 0.1, 8.0)
    wrong_loss = descriptor_loss(features, features, cells, shifted, 0.1, 8.0)
    assert true_loss < 0.1 < 1.0 < wrong_loss
    assert match_precision(features, features, cells, centres) == 1.0
    assert match_precision(features, features, cells, shifted) < 0.2


def test_pretraining_resumes_to_the_same_weights_and_cli_writes_loadable_weights(tmp_path):
    device = torch.device("cpu")
    straight = pretrain_encoder(tmp_path / "straight", TINY, device)
    pretrain_encoder(tmp_path / "resumed", replace(TINY, max_minutes=0.0), device)
    given = {f.name: getattr(TINY, f.name) for f in fields(TINY) if getattr(TINY, f.name) != f.default}
    options = [item for name, value in given.items() for item in (f"--{name.replace('_', '-')}", str(value))]
    assert main(["pretrain-encoder", "--out", str(tmp_path / "resumed"), *options]) == 0
    first = torch.load(straight.weights, weights_only=True)
    second = torch.load(tmp_path / "resumed" / "encoder.pt", weights_only=True)
    assert first.keys() == second.keys()
    assert all(torch.equal(first[k], second[k]) for k in first)
    record = json.loads((tmp_path / "resumed" / "encoder.json").read_text())
    assert record["steps"] == 3 and record["data"]["seven_scenes_used"] is False
    encoder, identity = load_encoder(tmp_path / "resumed" / "encoder.pt")
    assert identity.sha256 and encoder(torch.zeros(1, 1, 32, 32)).shape == (1, 512, 4, 4)
    with pytest.raises(ValueError, match="checkpoint.pt.*frames_per_room"):
        pretrain_encoder(tmp_path / "resumed", replace(TINY, frames_per_room=13), device)


def test_image_sizes_off_the_feature_grid_are_refused(tmp_path):
    with pytest.raises(ValueError, match="multiples of 8"):
        pretrain_encoder(tmp_path, replace(TINY, width=100), torch.device("cpu"))
