"""Robust PnP on 2D-3D correspondences: poselib's LO-RANSAC or DSAC*-style scoring.

Both return a camera-to-world pose refined on its inliers, with the inlier count at
the threshold, so either can serve `localize`.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import poselib

from scrpriors.geometry import Intrinsics, invert_pose
from scrpriors.settings import check_order, check_settings, setting

SOLVERS = ("poselib", "dsac")


@dataclass(frozen=True)
class RansacConfig:
    """Settings of the robust pose solver."""

    solver: str = setting(
        "poselib", "'poselib' (LO-RANSAC + bundle refinement) or 'dsac' (64 scored hypotheses)", choices=SOLVERS
    )
    threshold_px: float = setting(10.0, "inlier threshold on the reprojection error, pixels", above=0)
    max_iterations: int = setting(4_000, "poselib: RANSAC iteration cap (bounds time per query)", minimum=1)
    min_iterations: int = setting(100, "poselib: iterations run even at a high inlier ratio", minimum=1)
    scored_points: int = setting(
        0,
        "poselib: score RANSAC's hypotheses on this many random correspondences, then refine the best pose "
        "on its inliers among all of them (0: score on all)",
        minimum=0,
    )
    hypotheses: int = setting(64, "dsac: number of pose hypotheses scored", minimum=1)
    refinement_rounds: int = setting(100, "dsac: most rounds of inlier re-selection and PnP refinement", minimum=0)
    seed: int = setting(0, "seed of the random minimal sets", minimum=0)

    def __post_init__(self) -> None:
        check_settings(self)
        check_order(self, "min_iterations", "max_iterations")


@dataclass(frozen=True)
class PoseEstimate:
    cam_to_world: np.ndarray
    inliers: int


def _world_to_cam(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = translation.ravel()
    return pose


def solve_poselib(
    pixels_n2: np.ndarray, coords_n3: np.ndarray, intrinsics: Intrinsics, config: RansacConfig
) -> PoseEstimate:
    """LO-RANSAC. With `scored_points`, on a random subset (a hypothesis costs its scoring, linear in
    the points); the winner is then refined on its inliers among all points and counts those."""
    camera = {
        "model": "PINHOLE",
        "width": intrinsics.width,
        "height": intrinsics.height,
        "params": [intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy],
    }
    ransac = {
        "max_reproj_error": config.threshold_px,
        "max_iterations": config.max_iterations,
        "min_iterations": config.min_iterations,
        "seed": config.seed,
    }
    # poselib's two entry points refine with different Cauchy scales by default (estimate_absolute_pose
    # at half the threshold, refine_absolute_pose at 1 px): one explicit scale keeps the subset's path
    # the same refinement as the full one. Tighter scales were measured and did not help.
    refinement = {"loss_type": "CAUCHY", "loss_scale": 0.5 * config.threshold_px}
    pixels_n2, coords_n3 = pixels_n2.astype(np.float64), coords_n3.astype(np.float64)
    if not 0 < config.scored_points < len(pixels_n2):
        pose, info = poselib.estimate_absolute_pose(pixels_n2, coords_n3, camera, ransac, refinement)
        return PoseEstimate(invert_pose(_poselib_world_to_cam(pose)), int(info["num_inliers"]))
    subset = np.random.default_rng(config.seed).choice(len(pixels_n2), config.scored_points, replace=False)
    pose, _ = poselib.estimate_absolute_pose(pixels_n2[subset], coords_n3[subset], camera, ransac, refinement)
    inliers = reprojects_within(pixels_n2, coords_n3, intrinsics, _poselib_world_to_cam(pose), config.threshold_px)
    if inliers.sum() > 3:
        pose, _ = poselib.refine_absolute_pose(pixels_n2[inliers], coords_n3[inliers], pose, camera, refinement)
    world_to_cam = _poselib_world_to_cam(pose)
    inliers = reprojects_within(pixels_n2, coords_n3, intrinsics, world_to_cam, config.threshold_px)
    return PoseEstimate(invert_pose(world_to_cam), int(inliers.sum()))


def _poselib_world_to_cam(pose: poselib.CameraPose) -> np.ndarray:
    return _world_to_cam(np.asarray(pose.R), np.asarray(pose.t))


def reprojects_within(
    pixels_n2: np.ndarray, coords_n3: np.ndarray, intrinsics: Intrinsics, world_to_cam: np.ndarray, max_error_px: float
) -> np.ndarray:
    """(N,) bool: the point lies in front of the camera and reprojects within `max_error_px` of its
    pixel (RANSAC's inlier rule)."""
    return _reprojection_errors(world_to_cam[None], coords_n3, pixels_n2, intrinsics.matrix)[0] < max_error_px


def _reprojection_errors(
    world_to_cam_h44: np.ndarray, coords_n3: np.ndarray, pixels_n2: np.ndarray, k: np.ndarray
) -> np.ndarray:
    """(H, N) pixel errors of N points under H world-to-camera poses; behind camera = inf."""
    cam_hn3 = coords_n3 @ world_to_cam_h44[:, :3, :3].transpose(0, 2, 1) + world_to_cam_h44[:, None, :3, 3]
    z = cam_hn3[..., 2]
    safe_z = np.where(z > 1e-6, z, 1.0)
    u = cam_hn3[..., 0] / safe_z * k[0, 0] + k[0, 2]
    v = cam_hn3[..., 1] / safe_z * k[1, 1] + k[1, 2]
    errors = np.hypot(u - pixels_n2[:, 0], v - pixels_n2[:, 1])
    return np.where(z > 1e-6, errors, np.inf)


def _hypotheses(
    pixels_n2: np.ndarray,
    coords_n3: np.ndarray,
    k: np.ndarray,
    config: RansacConfig,
    rng: np.random.Generator,
) -> np.ndarray:
    """Up to `config.hypotheses` world-to-camera poses from P3P on random minimal sets,
    each kept only if all four of its points reproject within the threshold."""
    accepted = []
    for _ in range(config.hypotheses * 100):
        if len(accepted) == config.hypotheses:
            break
        sample = rng.choice(len(pixels_n2), 4, replace=False)
        count, rvecs, tvecs = cv2.solveP3P(
            coords_n3[sample[:3]], pixels_n2[sample[:3]], k, None, flags=cv2.SOLVEPNP_P3P
        )
        for rvec, tvec in zip(rvecs[:count], tvecs[:count], strict=True):
            pose = _world_to_cam(cv2.Rodrigues(rvec)[0], tvec)
            errors = _reprojection_errors(pose[None], coords_n3[sample], pixels_n2[sample], k)[0]
            if np.all(errors < config.threshold_px):
                accepted.append(pose)
                break
    return np.array(accepted).reshape(-1, 4, 4)


def solve_dsac(
    pixels_n2: np.ndarray, coords_n3: np.ndarray, intrinsics: Intrinsics, config: RansacConfig
) -> PoseEstimate:
    """DSAC*: best of 64 hypotheses by soft inlier count, then iterative refinement."""
    rng = np.random.default_rng(config.seed)
    k = intrinsics.matrix
    pixels_n2 = pixels_n2.astype(np.float64)
    coords_n3 = coords_n3.astype(np.float64)
    hypotheses = _hypotheses(pixels_n2, coords_n3, k, config, rng)
    if len(hypotheses) == 0:
        return PoseEstimate(np.eye(4), 0)
    errors_hn = np.minimum(_reprojection_errors(hypotheses, coords_n3, pixels_n2, k), 100.0)
    beta = 5.0 / config.threshold_px
    scores = (1.0 - 1.0 / (1.0 + np.exp(-beta * (errors_hn - config.threshold_px)))).sum(1)
    world_to_cam = hypotheses[int(np.argmax(scores))]
    inliers = errors_hn[int(np.argmax(scores))] < config.threshold_px
    for _ in range(config.refinement_rounds):
        if inliers.sum() < 4:
            break
        rvec = cv2.Rodrigues(world_to_cam[:3, :3])[0]
        tvec = world_to_cam[:3, 3].copy()
        _, rvec, tvec = cv2.solvePnP(
            coords_n3[inliers],
            pixels_n2[inliers],
            k,
            None,
            rvec,
            tvec,
            useExtrinsicGuess=True,
            flags=cv2.SOLVEPNP_ITERATIVE,
        )
        refined = _world_to_cam(cv2.Rodrigues(rvec)[0], tvec)
        refined_inliers = reprojects_within(pixels_n2, coords_n3, intrinsics, refined, config.threshold_px)
        grew = refined_inliers.sum() > inliers.sum()
        if refined_inliers.sum() >= inliers.sum():
            world_to_cam, inliers = refined, refined_inliers
        if not grew:
            break
    return PoseEstimate(invert_pose(world_to_cam), int(inliers.sum()))


def estimate_pose(
    pixels_n2: np.ndarray, coords_n3: np.ndarray, intrinsics: Intrinsics, config: RansacConfig
) -> PoseEstimate:
    if config.solver == "poselib":
        return solve_poselib(pixels_n2, coords_n3, intrinsics, config)
    if config.solver == "dsac":
        return solve_dsac(pixels_n2, coords_n3, intrinsics, config)
    raise ValueError(f"unknown pose solver {config.solver!r}; choose {' or '.join(SOLVERS)}")
