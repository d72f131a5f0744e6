"""Pose and focal refinement: the MLP starts at the given poses and pulls perturbed ones back."""

import numpy as np
import torch

from scrpriors.data.synthetic.trajectory import look_at_pose
from scrpriors.geometry import Intrinsics, invert_pose, pose_errors
from scrpriors.nets.head import Head
from scrpriors.sfm.features import FeatureCache
from scrpriors.sfm.refinement import PoseRefiner, gram_schmidt_b33
from scrpriors.sfm.schedule import WarmupCooldown
from scrpriors.sfm.training import TrainingPlan, train_head

K = Intrinsics.from_focal(300.0, 320, 240)


def test_refiner_starts_at_the_initial_poses_and_orthonormalises():
    poses_m34 = torch.from_numpy(
        np.stack([invert_pose(look_at_pose(np.array([i, 0.0, 1.0]), i, 0.1, 0.0))[:3] for i in range(3)])
    ).float()
    np.testing.assert_allclose(PoseRefiner(poses_m34)().detach(), poses_m34, atol=1e-6)
    rotation = gram_schmidt_b33(torch.randn(5, 3, 3))
    np.testing.assert_allclose(rotation.transpose(1, 2) @ rotation, torch.eye(3).expand(5, 3, 3), atol=1e-5)
    assert torch.allclose(torch.det(rotation), torch.ones(5), atol=1e-5)


def _cache(cam_to_world, points_p3, codes_pc):
    """Every camera's view of the points it sees: the features are a fixed code per point,
    so the head must give one coordinate per point across views."""
    features, pixels, views = [], [], []
    for view, pose in enumerate(cam_to_world):
        cam = (points_p3 - pose[:3, 3]) @ pose[:3, :3]
        u = cam[:, 0] / cam[:, 2] * K.fx + K.cx
        v = cam[:, 1] / cam[:, 2] * K.fy + K.cy
        seen = (cam[:, 2] > 0.5) & (u >= 0) & (u < K.width) & (v >= 0) & (v < K.height)
        features.append(codes_pc[seen])
        pixels.append(np.stack([u[seen], v[seen]], 1))
        views.append(np.full(seen.sum(), view))
    count = len(cam_to_world)
    return FeatureCache(
        torch.from_numpy(np.concatenate(features)).half(),
        torch.from_numpy(np.concatenate(pixels)).float(),
        torch.from_numpy(np.concatenate(views)),
        None,
        None,
        torch.arange(count),
        torch.eye(3).expand(count, 3, 3).clone(),
        torch.ones(count),
    )


def _plan(world_to_cam, intrinsics, refine, iterations, seed, head_lr=3e-3):
    return TrainingPlan(
        images=list(range(len(world_to_cam))),
        world_to_cam_m44=world_to_cam,
        intrinsics=[intrinsics] * len(world_to_cam),
        schedule=WarmupCooldown(head_lr / 6, head_lr, 50, 150, iterations, 2.0),
        structure="ace",
        prior=None,
        depth_m=None,
        network_depth_m2=None,
        tau=50.0,
        refine_poses=refine,
        refine_focal=refine,
        pose_wait=0,
        batch_size=256,
        refinement_lr=1e-3,
        seed=seed,
        desc="test",
    )


def _perturbed(pose, rng):
    angle = np.radians(1.5)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    moved = pose.copy()
    moved[:3, :3] = (np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k) @ pose[:3, :3]
    moved[:3, 3] += rng.normal(size=3) / np.sqrt(3) * 0.04
    return moved


def test_pose_and_focal_refinement_shrink_a_perturbation(monkeypatch):
    # fp32 on every CPU: the margins below were measured in fp32 (rotation and translation
    # errors fell to 0.13 and 0.38 of their start, the focal error to 0.003), and a CPU that
    # would train in bf16 then runs the same arithmetic.
    monkeypatch.setenv("SCRPRIORS_CPU_PRECISION", "fp32")
    rng = np.random.default_rng(0)
    torch.manual_seed(0)
    points_p3 = np.stack([rng.uniform(-2, 2, 600), rng.uniform(-2, 2, 600), rng.uniform(0, 2, 600)], 1)
    points_p3[:, 1] += 3.0
    xs = (-0.6, -0.3, 0, 0.3, 0.6)
    cam_to_world = [look_at_pose(np.array([x, 0.0, 1.0]), np.pi / 2 + 0.1 * x, -0.1, 0.0) for x in xs]
    cache = _cache(cam_to_world, points_p3, rng.normal(size=(600, 512)))
    true_world_to_cam = np.stack([invert_pose(p) for p in cam_to_world])
    head = Head(torch.tensor([0.0, 3.0, 1.0]))
    train_head(head, cache, _plan(true_world_to_cam, K, False, 300, 0), torch.device("cpu"))

    perturbed_cam_to_world = [cam_to_world[0]] + [_perturbed(p, rng) for p in cam_to_world[1:]]
    start = np.array([pose_errors(p, t) for p, t in zip(perturbed_cam_to_world, cam_to_world, strict=True)])
    wrong_focal = Intrinsics.from_focal(K.fx * 1.03, K.width, K.height)
    perturbed = np.stack([invert_pose(p) for p in perturbed_cam_to_world])
    # The head stays as trained on the true poses (learning rate 0), so only refinement can
    # lower the reprojection error.
    outcome = train_head(head, cache, _plan(perturbed, wrong_focal, True, 600, 1, 0.0), torch.device("cpu"))
    refined = [invert_pose(p) for p in outcome.world_to_cam_m44]
    end = np.array([pose_errors(p, t) for p, t in zip(refined, cam_to_world, strict=True)])
    assert end[1:, 0].mean() < 0.5 * start[1:, 0].mean(), (start, end)
    assert end[1:, 1].mean() < 0.5 * start[1:, 1].mean(), (start, end)
    assert abs(outcome.focal_factor * 1.03 - 1.0) < 0.5 * 0.03
