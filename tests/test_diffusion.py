"""Point operations, the PVCNN noise estimator and the DDPM."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from scrpriors.cli import main
from scrpriors.data.synthetic.pointcloud import read_points
from scrpriors.eval.depth_metrics import depth_metrics
from scrpriors.nets.diffusion import Diffusion
from scrpriors.nets.point_ops import (
    _farthest_point_sample_numpy,
    _farthest_point_sample_torch,
    average_voxelize,
    ball_query,
    farthest_point_sample,
    three_nn_interpolate,
    trilinear_devoxelize,
    voxel_coordinates,
)
from scrpriors.nets.pvcnn import PVCNN2
from scrpriors.prior_models.diffusion_model import load_diffusion_model
from scrpriors.prior_models.plausibility import paired_denoising_losses
from scrpriors.prior_models.point_clouds import find_point_clouds, load_centred


def _cloud(points: int, seed: int = 0) -> torch.Tensor:
    return torch.rand(2, 3, points, generator=torch.Generator().manual_seed(seed))


def test_voxelize_then_devoxelize_returns_a_smooth_field_at_the_points():
    coords = _cloud(4000)
    voxel = voxel_coordinates(coords, 16)
    assert voxel.min() >= 0 and voxel.max() <= 15
    field = coords.sum(1, keepdim=True)  # linear in space: trilinear interpolation keeps it
    back = trilinear_devoxelize(average_voxelize(field, voxel, 16), voxel)
    assert (back - field).abs().median() < 0.05


def test_farthest_point_sampling_spreads_over_clusters():
    centres = torch.tensor([[0.0, 0, 0], [5, 0, 0], [0, 5, 0], [0, 0, 5]])
    cloud = (centres.repeat_interleave(50, 0) + 0.1 * torch.randn(200, 3)).T[None]
    chosen = farthest_point_sample(cloud, 4)[0]
    assert chosen[0] == 0
    assert sorted((chosen // 50).tolist()) == [0, 1, 2, 3]


def test_farthest_point_sampling_on_the_cpu_gives_the_torch_loops_indices():
    # The CPU path is a NumPy loop; the torch loop is the one CUDA runs. Maps must not
    # depend on which one chose the centres. The cloud is a transposed view, as in mapping.
    cloud = (_cloud(5120, seed=3) * torch.tensor([6.0, 5.0, 3.0]).view(1, 3, 1)).transpose(1, 2).contiguous().mT
    assert torch.equal(_farthest_point_sample_numpy(cloud, 1024), _farthest_point_sample_torch(cloud, 1024))


def test_ball_query_takes_the_first_points_in_index_order_and_pads_with_the_first():
    cloud = _cloud(300)
    centres = cloud[:, :, :5]
    index = ball_query(centres, cloud, 0.2, 8)
    for b in range(2):
        for m in range(5):
            inside = ((cloud[b] - centres[b, :, m : m + 1]).square().sum(0) < 0.04).nonzero()[:, 0]
            expected = inside[:8].tolist()
            expected += [expected[0]] * (8 - len(expected))
            assert index[b, m].tolist() == expected


def test_three_nn_interpolation_is_exact_at_the_sparse_points():
    sparse = _cloud(50)
    features = torch.randn(2, 4, 50)
    assert torch.allclose(three_nn_interpolate(sparse, sparse, features), features, atol=1e-5)


def test_pvcnn_predicts_noise_shaped_output_that_depends_on_the_timestep():
    model = PVCNN2(width=0.25).eval()
    points = 0.1 * torch.randn(2, 3, 256)
    early, late = model(points, torch.tensor([0, 0])), model(points, torch.tensor([150, 150]))
    assert early.shape == (2, 3, 256)
    assert not torch.allclose(early, late)


def test_score_of_an_exact_noise_estimate_points_to_the_clean_cloud():
    diffusion = Diffusion()
    clean = torch.randn(1, 3, 100)
    t = 5
    abar = diffusion.alphas_cumprod[t]
    oracle = lambda x, t_b: (x - abar.sqrt() * clean) / (1 - abar).sqrt()
    noisy = diffusion.add_noise(clean, torch.tensor([t]), torch.randn(1, 3, 100))
    step = noisy + 0.5 * (1 - abar) * diffusion.score(oracle, noisy, t)
    assert (step - abar.sqrt() * clean).norm() < (noisy - abar.sqrt() * clean).norm()
    assert diffusion.alphas_cumprod[-1] < 0.01 and len(diffusion.betas) == 200
    assert diffusion.sample(lambda x, t_b: torch.zeros_like(x), (1, 3, 10)).shape == (1, 3, 10)


def test_depth_metrics_closed_form_and_clamping():
    measured = np.array([1.0, 2.0, 4.0, 0.0])
    perfect = depth_metrics(measured.copy(), measured)
    assert perfect["abs_rel"] == 0 and perfect["delta1"] == 1 and perfect["rmse_log"] == 0
    behind = depth_metrics(np.array([1.0, 2.0, -3.0, 5.0]), measured)  # the 0 has no truth
    assert behind["delta3"] == pytest.approx(2 / 3)
    assert behind["abs_rel"] == pytest.approx((0 + 0 + (4 - 0.001) / 4) / 3)
    with pytest.raises(ValueError, match="measured depth"):
        depth_metrics(np.ones(3), np.zeros(3))


def test_train_and_sample_a_tiny_prior_from_the_command_line(data_dir, tmp_path):
    room = data_dir / "scannet-scene0000_00" / "scene0000_00.bin"
    out = tmp_path / "prior"
    args = ["train-diffusion-prior", str(room), "--out", str(out), "--width", "0.25", "--steps", "2"]
    assert main([*args, "--batch-size", "1", "--points", "256", "--warmup-steps", "1"]) == 0
    loaded = load_diffusion_model(out / "prior.pt")
    assert loaded.record["steps"] == 2 and loaded.model.width == 0.25
    samples = tmp_path / "samples"
    assert main(["sample-prior", "--prior", str(out / "prior.pt"), "--out", str(samples), "--count", "2",
                 "--points", "128"]) == 0  # fmt: skip
    assert len(read_points(samples / "sample-01.ply")) == 128 and (samples / "samples.png").stat().st_size > 0


def test_a_resume_with_another_width_is_refused_before_any_cloud_is_read(tmp_path, monkeypatch):
    from scrpriors.prior_models import diffusion_training
    from scrpriors.prior_models.diffusion_training import DiffusionTrainConfig, train_diffusion_prior

    cloud = tmp_path / "room.npz"
    np.savez(cloud, points=np.random.default_rng(0).uniform(-2, 2, (500, 3)).astype(np.float32))
    config = DiffusionTrainConfig(width=0.25, steps=1, batch_size=1, points=64, warmup_steps=1)
    train_diffusion_prior([cloud], tmp_path / "run", config, torch.device("cpu"))

    def must_not_read(*args):
        raise AssertionError("read the point clouds before refusing the resume")

    monkeypatch.setattr(diffusion_training, "load_centred", must_not_read)
    with pytest.raises(ValueError, match="checkpoint.pt: trained with --width 0.25, not 0.5; resume with --width 0.25"):
        train_diffusion_prior([cloud], tmp_path / "run", replace(config, width=0.5), torch.device("cpu"))
    monkeypatch.undo()
    assert train_diffusion_prior([cloud], tmp_path / "run", replace(config, steps=2), torch.device("cpu")).step == 2


def test_point_cloud_sources_are_found_and_errors_name_the_file(tmp_path):
    (tmp_path / "scans" / "scene0001_00").mkdir(parents=True)
    bad = tmp_path / "bad.bin"
    bad.write_bytes(np.zeros(7, np.float32).tobytes())
    with pytest.raises(ValueError, match="bad.bin: 7 float32 values"):
        read_points(bad)
    with pytest.raises(ValueError, match="no point clouds"):
        find_point_clouds([tmp_path / "scans"])
    with pytest.raises(FileNotFoundError, match="nowhere"):
        find_point_clouds([tmp_path / "nowhere"])


def test_shipped_prior_finds_a_real_room_more_plausible_than_noise(data_dir):
    loaded = load_diffusion_model("rooms")
    rng = np.random.default_rng(0)
    room_n3 = load_centred(data_dir / "scannet-scene0000_00" / "scene0000_00.bin", rng)
    clouds = {"room": room_n3, "noise": rng.uniform(room_n3.min(0), room_n3.max(0), room_n3.shape).astype(np.float32)}
    losses = paired_denoising_losses(loaded.model, clouds, draws=4, max_t=10)
    assert np.mean(losses["room"]) < np.mean(losses["noise"])


class _Payload:
    """Stands for any object a downloaded file could make the unpickler build."""


def test_a_prior_file_holding_more_than_weights_is_refused_unread(tmp_path):
    from scrpriors.prior_models.diffusion_model import FORMAT, load_diffusion_model

    path = tmp_path / "downloaded.pt"
    torch.save({"format": FORMAT, "record": _Payload()}, path)
    with pytest.raises(ValueError, match="downloaded.pt: not a scrpriors diffusion prior, or one holding more"):
        load_diffusion_model(path)
    assert load_diffusion_model("rooms").record["torch"].startswith("2."), "the shipped prior loads weights-only"
