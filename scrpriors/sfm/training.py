"""Training a head on some images of the feature cache, refining their poses and the focal
length as it goes: the one loop behind seeding, mapping rounds and the final refit."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from scrpriors.geometry import Intrinsics
from scrpriors.mapping.batch import ScrBatch, make_batch
from scrpriors.mapping.losses import mapping_loss
from scrpriors.mapping.prior_base import Prior
from scrpriors.nets.head import Head
from scrpriors.progress import progress
from scrpriors.resumable import check_finite
from scrpriors.runtime import autocast
from scrpriors.sfm.features import FeatureCache
from scrpriors.sfm.refinement import FocalRefiner, PoseRefiner
from scrpriors.sfm.schedule import OneCycle, WarmupCooldown

INLIER_PX = 10.0
"""Reprojection error (L1 pixels) under which a prediction counts as an inlier of a batch."""


@dataclass
class TrainingPlan:
    """What one training run maps and how."""

    images: list[int]
    """Indices of the images mapped."""
    world_to_cam_m44: np.ndarray
    """(M, 4, 4) their current poses."""
    intrinsics: list[Intrinsics]
    """Each mapped image's camera in original pixels, at the current focal length."""
    schedule: WarmupCooldown | OneCycle
    structure: str
    prior: Prior | None
    depth_m: torch.Tensor | float | None
    """Depth handed to the loss as measured: per cache row, one value for every row, or None."""
    network_depth_m2: torch.Tensor | None
    """(rows, 2) the depth network's depth and scale per cache row of the images, or None."""
    tau: float | None
    """Fixed soft clamp of the reprojection error, or None for ACE's shrinking one."""
    refine_poses: bool
    refine_focal: bool
    pose_wait: int
    """Iterations before the poses are refined."""
    batch_size: int
    refinement_lr: float
    seed: int
    desc: str
    held_m: np.ndarray | None = None
    """(M,) bool: poses kept as given while the others are refined (COLMAP's, with --init colmap)."""


@dataclass
class TrainingOutcome:
    world_to_cam_m44: np.ndarray
    """(M, 4, 4) refined poses of the mapped images."""
    focal_factor: float
    """Refined focal length / the plan's."""
    iterations: int
    inlier_ratio: float
    """Mean inlier ratio of the last 100 batches."""


class _Geometry:
    """Differentiable per-view poses and intrinsics of a batch's rows."""

    def __init__(self, cache: FeatureCache, plan: TrainingPlan, device: torch.device) -> None:
        local = torch.full((int(cache.image_v.max()) + 1,), -1, dtype=torch.long)
        local[torch.as_tensor(plan.images)] = torch.arange(len(plan.images))
        self.view_local_v = local[cache.image_v].to(device)
        self.rotation_v33 = cache.rotation_v33.to(device)
        self.scale_v = cache.scale_v.to(device)
        initial_m34 = torch.from_numpy(plan.world_to_cam_m44[:, :3]).float()
        self.poses = PoseRefiner(initial_m34).to(device)
        held_m = np.zeros(len(plan.images), bool) if plan.held_m is None else plan.held_m
        self.held_m11 = torch.as_tensor(held_m, device=device).view(-1, 1, 1)
        self.focal = FocalRefiner().to(device)
        cameras = [[k.fx, k.fy, k.cx, k.cy] for k in plan.intrinsics]
        self.k0_m4 = torch.tensor(cameras, dtype=torch.float32, device=device)

    def views(self, view_b: torch.Tensor, refine_poses: bool) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(B, 3, 4) world-to-camera, (B, 3, 4) camera-to-world and (B, 3, 3) K of each row."""
        initial_m34 = self.poses.initial_m12.view(-1, 3, 4)
        world_to_cam_m34 = torch.where(self.held_m11, initial_m34, self.poses()) if refine_poses else initial_m34
        world_to_cam_b34 = self.rotation_v33[view_b] @ world_to_cam_m34[self.view_local_v[view_b]]
        rotation_t = world_to_cam_b34[:, :, :3].transpose(1, 2)
        cam_to_world_b34 = torch.cat([rotation_t, -rotation_t @ world_to_cam_b34[:, :, 3:]], dim=2)
        scale = self.scale_v[view_b]
        focal = self.focal() * scale
        k0_b4 = self.k0_m4[self.view_local_v[view_b]]
        fx, fy, cx, cy = k0_b4[:, 0] * focal, k0_b4[:, 1] * focal, k0_b4[:, 2] * scale, k0_b4[:, 3] * scale
        zero, one = torch.zeros_like(fx), torch.ones_like(fx)
        k_b33 = torch.stack([fx, zero, cx, zero, fy, cy, zero, zero, one], 1).view(-1, 3, 3)
        return world_to_cam_b34, cam_to_world_b34, k_b33

    def refined_world_to_cam(self) -> np.ndarray:
        with torch.no_grad():
            initial_m34 = self.poses.initial_m12.view(-1, 3, 4)
            poses_m34 = torch.where(self.held_m11, initial_m34, self.poses()).cpu().double().numpy()
        bottom = np.tile(np.array([[[0.0, 0.0, 0.0, 1.0]]]), (len(poses_m34), 1, 1))
        return np.concatenate([poses_m34, bottom], axis=1)


DIVERGENCE_ADVICE = "a lower --max-lr or --refinement-lr, or a smaller --prior-weight"


def train_head(head: Head, cache: FeatureCache, plan: TrainingPlan, device: torch.device) -> TrainingOutcome:
    """Train `head` in place on the plan's images; return their refined poses and focal factor."""
    rows = cache.rows_of(plan.images).to(device)
    features_nc = cache.features_nc.to(device)
    pixels_n2 = cache.pixels_n2.to(device)
    view_n = cache.view_n.to(device)
    depth_rows = plan.depth_m.to(device) if isinstance(plan.depth_m, torch.Tensor) else None
    network_rows = None if plan.network_depth_m2 is None else plan.network_depth_m2.to(device)
    geometry = _Geometry(cache, plan, device)
    head_optimizer = torch.optim.AdamW(head.parameters(), lr=plan.schedule.lr(0))
    pose_optimizer = torch.optim.AdamW(geometry.poses.parameters(), lr=plan.refinement_lr)
    focal_optimizer = torch.optim.AdamW(geometry.focal.parameters(), lr=plan.refinement_lr)
    scaler = torch.amp.GradScaler(enabled=device.type == "cuda")
    generator = torch.Generator().manual_seed(plan.seed)
    total = plan.schedule.max_iterations if isinstance(plan.schedule, WarmupCooldown) else plan.schedule.iterations
    ratios: list[float] = []
    iteration = 0
    head.train()
    what = f"reconstruction ({plan.desc})"
    bar = progress(total, plan.desc, "it")
    while not plan.schedule.finished(iteration):
        for group in head_optimizer.param_groups:
            group["lr"] = plan.schedule.lr(iteration)
        pick = torch.randint(len(rows), (plan.batch_size,), generator=generator).to(device)
        index = rows[pick]
        refine_poses = plan.refine_poses and iteration >= plan.pose_wait
        world_to_cam_b34, cam_to_world_b34, k_b33 = geometry.views(view_n[index], refine_poses)
        if not plan.refine_focal:
            k_b33 = k_b33.detach()
        with autocast(device):
            coords_b3 = head(features_nc[index].float())
        depth_b = None
        if depth_rows is not None:
            depth_b = depth_rows[pick]
        elif isinstance(plan.depth_m, float):
            depth_b = torch.full((len(index),), plan.depth_m, device=device)
        batch: ScrBatch = make_batch(
            coords_b3.float(), world_to_cam_b34, cam_to_world_b34, k_b33, pixels_n2[index], depth_b, iteration, total,
            None if network_rows is None else network_rows[pick],
        )
        loss = mapping_loss(batch, plan.structure, plan.prior, plan.tau)
        check_finite(float(loss.detach()), iteration, what, DIVERGENCE_ADVICE)
        for optimizer in (head_optimizer, pose_optimizer, focal_optimizer):
            optimizer.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
        scaler.step(head_optimizer)
        if refine_poses:
            scaler.step(pose_optimizer)
        if plan.refine_focal:
            scaler.step(focal_optimizer)
        scaler.update()
        ratio = float((batch.reprojection_error_b.detach() < INLIER_PX).float().mean())
        ratios.append(ratio)
        plan.schedule.observe(iteration, ratio)
        iteration += 1
        bar.update(1)
        if iteration % 100 == 0:
            bar.set_postfix(loss=f"{float(loss.detach()):.2f}", inliers=f"{np.mean(ratios[-100:]):.2f}")
    bar.close()
    head.eval()
    return TrainingOutcome(
        geometry.refined_world_to_cam() if plan.refine_poses else plan.world_to_cam_m44.copy(),
        float(geometry.focal().detach()),
        iteration,
        float(np.mean(ratios[-100:])) if ratios else float("nan"),
    )
