"""Encoder pre-training: correspondences, the descriptor loss, resumable runs, the CLI."""

from __future__ import annotations

import json
import os
from dataclasses import fields, replace

import numpy as np
import pytest
import torch

from scrpriors.cli import main
from scrpriors.data import DatasetError
from scrpriors.geometry import backproject
from scrpriors.nets.encoder import load_encoder
from scrpriors.pretrain import trainer
from scrpriors.pretrain.config import PretrainConfig
from scrpriors.pretrain.losses import descriptor_loss, match_precision
from scrpriors.pretrain.pairs import cell_coordinates, photo_pair, project_visible, scene_pair
from scrpriors.pretrain.real_scenes import read_scans, select_scan_frames
from scrpriors.pretrain.trainer import pretrain_encoder
from scrpriors.pretrain.views import render_room
from scrpriors.resumable import TrainingDiverged
from scrpriors.runtime import cpu_compute_dtype
from scrpriors.training_precision import loss_scaler, training_dtype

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
    pair = scene_pair([tiny_room], np.random.default_rng(0), max_gap=2)
    assert len(pair.cells_a) >= 0.125 * len(pair.coords_a) and pair.scene == 0


@pytest.mark.parametrize("given", [False, True], ids=["scikit-image", "given"])
def test_photo_matches_show_the_same_photo_point(given):
    smooth = np.random.default_rng(1).random((40, 50, 3)).astype(np.float32).repeat(8, 0).repeat(8, 1)
    pair = photo_pair(np.random.default_rng(3), (120, 160), smooth if given else None)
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


def _options(config: PretrainConfig) -> list[str]:
    """The command-line options that give `config`."""
    given = {f.name: getattr(config, f.name) for f in fields(config) if getattr(config, f.name) != f.default}
    return [item for name, value in given.items() for item in (f"--{name.replace('_', '-')}", str(value))]


def _must_not_run(*args, **kwargs):
    raise AssertionError("rendered rooms or read scans before refusing the resume")


def test_pretraining_resumes_to_the_same_weights_and_cli_writes_loadable_weights(tmp_path, monkeypatch):
    device = torch.device("cpu")
    straight = pretrain_encoder(tmp_path / "straight", TINY, device)
    pretrain_encoder(tmp_path / "resumed", replace(TINY, max_minutes=0.0), device)
    assert main(["pretrain-encoder", "--out", str(tmp_path / "resumed"), *_options(TINY)]) == 0
    first = torch.load(straight.weights, weights_only=True)
    second = torch.load(tmp_path / "resumed" / "encoder.pt", weights_only=True)
    assert first.keys() == second.keys()
    assert all(torch.equal(first[k], second[k]) for k in first)
    record = json.loads((tmp_path / "resumed" / "encoder.json").read_text())
    assert record["steps"] == 3 and record["data"]["seven_scenes_used"] is False
    interrupted, resumed = record["runs"]
    assert (interrupted["from_step"], resumed["from_step"], resumed["to_step"]) == (0, interrupted["to_step"], 3)
    assert resumed["command"].startswith("scrpriors pretrain-encoder --out") and resumed["processes"] == 1
    assert resumed["schedule"]["steps"] == 3 and interrupted["config"]["max_minutes"] == 0.0
    encoder, identity = load_encoder(tmp_path / "resumed" / "encoder.pt")
    assert identity.sha256 and encoder(torch.zeros(1, 1, 32, 32)).shape == (1, 512, 4, 4)
    # A changed data setting is refused before any room is rendered or scan read.
    monkeypatch.setattr(trainer, "load_rooms", _must_not_run)
    monkeypatch.setattr(trainer, "read_scans", _must_not_run)
    with pytest.raises(ValueError, match="checkpoint.pt.*frames_per_room"):
        pretrain_encoder(tmp_path / "resumed", replace(TINY, frames_per_room=13), device)
    with pytest.raises(ValueError, match="checkpoint.pt: this run was trained with rooms = 1, not 2"):
        pretrain_encoder(tmp_path / "resumed", replace(TINY, rooms=2), device)


@pytest.mark.parametrize("native_bf16", [True, False], ids=["ampere", "older-gpu"])
def test_cuda_pretraining_uses_native_bf16_or_else_fp16_with_a_loss_scaler(monkeypatch, native_bf16):
    # An older GPU emulates bf16: counted as bf16 only when emulation is included.
    monkeypatch.setattr(
        torch.cuda, "is_bf16_supported", lambda including_emulation=True: native_bf16 or including_emulation
    )
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)  # a GradScaler disables itself without CUDA
    cuda = torch.device("cuda")
    assert training_dtype(cuda) == (torch.bfloat16 if native_bf16 else torch.float16)
    assert loss_scaler(cuda).is_enabled() == (not native_bf16)
    cpu = torch.device("cpu")
    assert training_dtype(cpu) == cpu_compute_dtype() and not loss_scaler(cpu).is_enabled()


def test_a_scaled_loss_trains_the_same_weights_and_its_scale_is_saved(tmp_path, monkeypatch):
    """The fp16 path's loss scaling, run on the CPU: a power-of-two scale is exact, so the
    steps must be the unscaled run's exactly, unless the gradients reach the optimizer scaled."""
    device, config = torch.device("cpu"), replace(TINY, steps=2)
    plain = pretrain_encoder(tmp_path / "plain", config, device)
    monkeypatch.setattr(trainer, "loss_scaler", lambda device: torch.amp.GradScaler("cpu", init_scale=2.0**12))
    scaled = pretrain_encoder(tmp_path / "scaled", config, device)
    assert scaled.encoder_sha256 == plain.encoder_sha256
    saved = torch.load(tmp_path / "scaled" / "checkpoint.pt", weights_only=True)["scaler"]
    assert saved["scale"] == 2.0**12 and saved["_growth_tracker"] == 2


def test_a_fine_tune_starts_from_the_given_weights_and_keeps_their_record(tmp_path):
    device = torch.device("cpu")
    parent = pretrain_encoder(tmp_path / "parent", TINY, device)
    # New rooms, and an update too small to change fp16 weights.
    still = replace(TINY, first_seed=1100, steps=1, lr=1e-12, head_lr=1e-12)
    fine_tune = ["pretrain-encoder", "--out", str(tmp_path / "child"), "--init-encoder", str(parent.weights)]
    assert main([*fine_tune, *_options(still)]) == 0
    child = pretrain_encoder(tmp_path / "child", replace(still, init_encoder=str(parent.weights)), device)
    scratch = pretrain_encoder(tmp_path / "scratch", still, device)
    weights = {run: torch.load(run.weights, weights_only=True) for run in (parent, child, scratch)}
    assert all(torch.equal(weights[parent][k], weights[child][k]) for k in weights[parent])
    assert not all(torch.equal(weights[parent][k], weights[scratch][k]) for k in weights[parent])
    record = json.loads(child.record.read_text())
    origin = record["initialised_from"]
    assert record["data"]["room_seeds"] == [1100, 1100] and record["runs"][0]["command"].count("--init-encoder") == 1
    assert origin["sha256"] == parent.encoder_sha256 and origin["record"]["runs"][0]["to_step"] == 3
    with pytest.raises(ValueError, match="checkpoint.pt.*init_encoder"):
        pretrain_encoder(tmp_path / "child", replace(still, steps=2), device)
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        pretrain_encoder(tmp_path / "bad", replace(TINY, init_encoder=str(tmp_path / "missing.pt")), device)
    assert not (tmp_path / "bad" / "views").exists()
    with pytest.raises(FileNotFoundError, match="--init-encoder dense-sift"):
        pretrain_encoder(tmp_path / "bad", replace(TINY, init_encoder="dense-sift"), device)


def test_image_sizes_off_the_feature_grid_are_refused(tmp_path):
    with pytest.raises(ValueError, match="multiples of 8"):
        pretrain_encoder(tmp_path, replace(TINY, width=100), torch.device("cpu"))


def test_scan_targets_are_the_back_projected_points_of_its_depth(scannet_export):
    """Scene coordinates of a real scan's cells, after resizing and cropping to the training
    size, are where each cell's ray through the original image meets the surface."""
    from conftest import TILTED_PLANE

    root = scannet_export()
    config = replace(TINY, rooms=0, scenes=(str(root),), width=64, height=72)
    selected = select_scan_frames(config.scenes, config)
    (frames,) = selected.values()
    (scan,) = read_scans(selected, root.parent / "cache", config)
    assert scan.gray.shape == (5, 72, 64) and len(frames) == 5
    # 320x240 at 0.3 is 96x72: 16 columns are cut on each side.
    assert np.allclose(scan.intrinsics_f4[0], [90.0, 90.0, 0.55 * 320 * 0.3 - 16, 0.45 * 240 * 0.3])
    normal, offset = TILTED_PLANE
    for index, frame in enumerate(frames):
        coords = cell_coordinates(scan, index)
        valid = np.isfinite(coords).all(1)
        assert valid.mean() > 0.9
        # Each cell's ray through the original image, from its pixel before the resize and crop.
        cells = np.stack(np.meshgrid(np.arange(8) * 8 + 4, np.arange(9) * 8 + 4), -1).reshape(-1, 2)
        original = (cells + [16, 0]) / 0.3
        k, pose = frame.intrinsics, frame.cam_to_world
        rays = np.c_[(original[:, 0] - k.cx) / k.fx, (original[:, 1] - k.cy) / k.fy, np.ones(len(cells))]
        rays_world = rays @ pose[:3, :3].T
        depth = (offset - normal @ pose[:3, 3]) / (rays_world @ normal)
        expected = pose[:3, 3] + rays_world * depth[:, None]
        assert np.percentile(np.linalg.norm(coords[valid] - expected[valid], axis=1), 90) < 0.02


def test_scans_without_depth_or_poses_or_too_small_are_refused_before_training(scannet_export, tmp_path):
    without_depth = scannet_export("no-depth", depth=False)
    small = scannet_export("small", color_size=(80, 64))
    images = tmp_path / "images"
    images.mkdir()
    for i in range(3):
        (images / f"{i}.jpg").write_bytes((small / "color" / f"{i}.jpg").read_bytes())
    device = torch.device("cpu")
    with pytest.raises(DatasetError, match="no-depth: has no depth maps"):
        pretrain_encoder(tmp_path / "a", replace(TINY, scenes=(str(without_depth),)), device)
    with pytest.raises(DatasetError, match="images: has frames without a pose"):
        pretrain_encoder(tmp_path / "b", replace(TINY, scenes=(str(images),)), device)
    with pytest.raises(DatasetError, match=r"small/color/0.jpg: 80x64 is smaller than the 96x72 training images"):
        pretrain_encoder(tmp_path / "c", replace(TINY, scenes=(str(small),)), device)
    assert not (tmp_path / "a").exists() and not (tmp_path / "c").exists()
    with pytest.raises(ValueError, match="--rooms 0 needs --scenes"):
        replace(TINY, rooms=0)


def test_cli_pretrains_on_rooms_and_a_scan_mixed(scannet_export, tmp_path):
    scan = scannet_export()
    out = tmp_path / "run"
    options = ["--rooms", "1", "--frames-per-room", "12", "--max-frame-gap", "1", "--validation-rooms", "1"]
    options += ["--width", "96", "--height", "72", "--steps", "4", "--anchors", "32", "--warmup-steps", "1"]
    options += ["--scenes", str(scan), "--scene-frames", "4", "--real-share", "0.5", "--room-pairs", "2"]
    assert main(["pretrain-encoder", "--out", str(out), *options]) == 0
    record = json.loads((out / "encoder.json").read_text())
    assert record["data"]["real_scans"] == [{"folder": str(scan), "layout": "scannet", "views": 4}]
    assert record["data"]["procedural_rooms"] == 1 and record["data"]["real_share"] == 0.5
    assert record["data"]["seven_scenes_used"] is False
    heads = torch.load(out / "checkpoint.pt", weights_only=True)["heads"]
    assert {key.split(".")[0] for key in heads} == {"0", "1"}


def _train_as_rank(rank: int, out: str, port: int, results: str, max_minutes: float | None = None) -> None:
    import os

    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE="2")
    os.environ["LOCAL_RANK"] = str(rank)
    torch.set_num_threads(1)
    config = replace(TINY, steps=2, validate_every=10, max_minutes=max_minutes)
    result = pretrain_encoder(out, config, torch.device("cpu"))
    with open(f"{results}.{rank}", "w") as file:
        file.write(result.encoder_sha256 if result.step == config.steps else "interrupted")


def _free_port() -> int:
    import socket

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _check_loss_as_rank(rank: int, port: int, results: str) -> None:
    from datetime import timedelta

    import torch.distributed as dist

    from scrpriors.pretrain import distributed

    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE="2")
    # A short timeout: a process left waiting for the other fails the test instead of hanging it.
    dist.init_process_group("gloo", timeout=timedelta(seconds=60))
    processes, device = distributed.join(torch.device("cpu"))
    try:
        trainer._check_finite_everywhere(1.5 if rank == 0 else float("nan"), 7, processes, device)
        outcome = "finished"
    except TrainingDiverged as error:
        outcome = str(error)
    finally:
        distributed.leave(processes)
    with open(f"{results}.{rank}", "w") as file:
        file.write(outcome)


def test_a_loss_that_diverges_on_one_process_stops_every_process_with_the_same_error(tmp_path):
    import torch.multiprocessing as mp

    results = str(tmp_path / "outcome")
    mp.spawn(_check_loss_as_rank, args=(_free_port(), results), nprocs=2)
    outcomes = [open(f"{results}.{rank}").read() for rank in (0, 1)]
    assert outcomes[0] == outcomes[1]
    assert outcomes[0].startswith("pre-training on process 1 of 2 diverged: the loss is nan at step 7")


@pytest.mark.slow
def test_two_processes_train_one_model_and_stay_in_sync(tmp_path):
    import torch.multiprocessing as mp

    results = str(tmp_path / "digest")
    mp.spawn(_train_as_rank, args=(str(tmp_path / "two"), _free_port(), results), nprocs=2)
    digests = [open(f"{results}.{rank}").read() for rank in (0, 1)]
    alone = pretrain_encoder(tmp_path / "one", replace(TINY, steps=2, validate_every=10), torch.device("cpu"))
    assert digests[0] == digests[1]
    # The second process's pairs moved the weights: two processes are not one process twice.
    assert digests[0] != alone.encoder_sha256
    record = json.loads((tmp_path / "two" / "encoder.json").read_text())
    assert record["runs"][0]["processes"] == 2 and record["steps"] == 2


@pytest.mark.slow
def test_two_processes_resume_an_interrupted_run_to_the_same_weights(tmp_path):
    import torch.multiprocessing as mp

    straight, resumed = str(tmp_path / "straight"), str(tmp_path / "resumed")
    mp.spawn(_train_as_rank, args=(str(tmp_path / "a"), _free_port(), straight), nprocs=2)
    mp.spawn(_train_as_rank, args=(str(tmp_path / "b"), _free_port(), resumed, 0.0), nprocs=2)
    assert [open(f"{resumed}.{rank}").read() for rank in (0, 1)] == ["interrupted"] * 2
    mp.spawn(_train_as_rank, args=(str(tmp_path / "b"), _free_port(), resumed), nprocs=2)
    digests = [open(f"{name}.{rank}").read() for name in (straight, resumed) for rank in (0, 1)]
    assert len(set(digests)) == 1, "every process of the resumed run ends at the uninterrupted run's weights"
    record = json.loads((tmp_path / "b" / "encoder.json").read_text())
    assert [run["processes"] for run in record["runs"]] == [2, 2] and record["runs"][1]["from_step"] > 0


@pytest.mark.slow
def test_torchrun_launches_the_cli_and_a_resume_needs_the_same_process_count(tmp_path):
    import subprocess
    import sys

    out = tmp_path / "run"
    given = {f.name: getattr(TINY, f.name) for f in fields(TINY) if getattr(TINY, f.name) != f.default}
    options = [item for name, value in given.items() for item in (f"--{name.replace('_', '-')}", str(value))]
    launcher = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node=2", f"--master-port={_free_port()}"]
    command = [*launcher, "-m", "scrpriors", "pretrain-encoder", "--out", str(out), *options]
    done = subprocess.run(
        command, capture_output=True, text=True, timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1"}
    )
    assert done.returncode == 0, done.stderr[-2000:]
    record = json.loads((out / "encoder.json").read_text())
    assert record["runs"][0]["processes"] == 2
    assert record["runs"][0]["command"].startswith("torchrun --nproc-per-node=2 -m scrpriors pretrain-encoder")
    with pytest.raises(ValueError, match="trained on 2 process.*torchrun --nproc-per-node 2"):
        pretrain_encoder(out, replace(TINY, steps=5), torch.device("cpu"))


@pytest.mark.parametrize("shipped", ["scrpriors", "scrpriors-v1"])
def test_the_cli_fine_tunes_the_shipped_weights_and_stops_at_max_minutes(shipped, tmp_path):
    """`--init-encoder scrpriors` (the shipped weights, by name; `scrpriors-v1` the first ones)
    and `--max-minutes`, as the README gives them: a run given no time stops after its first
    step with a checkpoint to resume from."""
    out = tmp_path / "fine-tune"
    args = ["pretrain-encoder", "--out", str(out), "--init-encoder", shipped, "--max-minutes", "0"]
    assert main([*args, *_options(TINY)]) == 0
    record = json.loads((out / "encoder.json").read_text())
    assert record["initialised_from"]["source"] == shipped
    assert record["initialised_from"]["sha256"] == load_encoder(shipped)[1].sha256
    assert record["runs"][0]["to_step"] == 1 < TINY.steps and (out / "checkpoint.pt").is_file()


def test_a_run_carried_by_its_portable_checkpoint_alone_resumes_with_its_encoder_and_fresh_heads(tmp_path):
    """A run moved to another machine with only checkpoint-encoder.pt (under 50 MB, where the
    full checkpoint holds every head): the encoder and its AdamW moments continue, the heads
    start afresh, and the record says so."""
    device, out = torch.device("cpu"), tmp_path / "carried"
    interrupted = pretrain_encoder(out, replace(TINY, max_minutes=0.0), device)
    before = torch.load(interrupted.weights, weights_only=True)
    portable = out / "checkpoint-encoder.pt"
    assert portable.stat().st_size < 50e6 < (out / "checkpoint.pt").stat().st_size
    saved = torch.load(portable, weights_only=True)
    assert "heads" not in saved and saved["step"] == 1
    encoder_tensors = len(saved["encoder_moments"]["exp_avg"])
    (out / "checkpoint.pt").unlink()
    # An update too small to move fp16 weights but by a rounding at the smallest subnormals (a
    # weight at a rounding boundary can flip): they are the interrupted run's only if the encoder
    # was restored rather than initialised again, which would move them by about 1e-2.
    resumed = pretrain_encoder(out, replace(TINY, steps=2, lr=1e-12, head_lr=1e-12), device)
    assert resumed.step == 2
    after = torch.load(resumed.weights, weights_only=True)
    assert max((before[k].float() - after[k].float()).abs().max().item() for k in before) < 1e-6
    moments = torch.load(out / "checkpoint.pt", weights_only=True)["optimizer"]["state"]
    steps = [int(moments[index]["step"]) for index in sorted(moments)]
    assert encoder_tensors and steps == [2] * encoder_tensors + [1] * (len(steps) - encoder_tensors)
    record = json.loads(resumed.record.read_text())
    assert record["runs"][1]["from_step"] == 1 and "fresh" in record["runs"][1]["heads"]
    assert "heads" not in record["runs"][0]
