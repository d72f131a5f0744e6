"""Similarity alignment of an estimated trajectory to ground truth, robust to wild cameras.

Umeyama's closed form gives the least-squares similarity between two point sets. A few
cameras registered far off would tilt it, so it is fitted by RANSAC: minimal sets of 3
camera centres propose similarities, the one that brings most centres within a threshold
of their ground truth wins. The final least-squares fit on those inliers also sees each
camera's axes (its centre plus each axis times the trajectory's RMS radius, in either
frame's units), so that a nearly straight trajectory still fixes the rotation about itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

RANSAC_TRIALS = 2000


@dataclass(frozen=True)
class Similarity:
    scale: float
    rotation: np.ndarray
    translation: np.ndarray

    def apply_points(self, points_n3: np.ndarray) -> np.ndarray:
        return self.scale * points_n3 @ self.rotation.T + self.translation

    def apply_pose(self, cam_to_world: np.ndarray) -> np.ndarray:
        """A camera-to-world pose moved into the target frame (rotation and centre)."""
        aligned = np.eye(4)
        aligned[:3, :3] = self.rotation @ cam_to_world[:3, :3]
        aligned[:3, 3] = self.apply_points(cam_to_world[None, :3, 3])[0]
        return aligned


def umeyama(source_n3: np.ndarray, target_n3: np.ndarray) -> Similarity:
    """Least-squares s, R, t with target ~ s R source + t (Umeyama 1991)."""
    source_mean, target_mean = source_n3.mean(0), target_n3.mean(0)
    source_c, target_c = source_n3 - source_mean, target_n3 - target_mean
    covariance = target_c.T @ source_c / len(source_n3)
    u, singular, vt = np.linalg.svd(covariance)
    sign = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2, 2] = -1.0
    rotation = u @ sign @ vt
    variance = (source_c**2).sum() / len(source_n3)
    scale = float(np.trace(np.diag(singular) @ sign) / variance) if variance > 0 else 1.0
    return Similarity(scale, rotation, target_mean - scale * rotation @ source_mean)


def _with_axes(centres_n3: np.ndarray, rotations_n33: np.ndarray) -> np.ndarray:
    """(4N, 3): each centre and the tips of its camera's axes at the set's RMS radius."""
    radius = np.sqrt(((centres_n3 - centres_n3.mean(0)) ** 2).sum(1).mean()) or 1.0
    tips = centres_n3[:, None, :] + radius * rotations_n33.transpose(0, 2, 1)
    return np.concatenate([centres_n3, tips.reshape(-1, 3)])


def _fit_with_axes(source_n3, target_n3, source_axes, target_axes, chosen) -> Similarity:
    if source_axes is None:
        return umeyama(source_n3, target_n3)
    return umeyama(_with_axes(source_n3, source_axes[chosen]), _with_axes(target_n3, target_axes[chosen]))


def robust_similarity(
    source_n3: np.ndarray,
    target_n3: np.ndarray,
    inlier_threshold: float,
    seed: int = 0,
    source_axes: np.ndarray | None = None,
    target_axes: np.ndarray | None = None,
) -> tuple[Similarity, np.ndarray]:
    """The similarity fitted on the largest consensus set of centres, and that set's mask;
    with the cameras' (N, 3, 3) camera-to-world rotations, the final fit uses their axes too."""
    count = len(source_n3)
    if count < 3:
        raise ValueError(f"{count} registered camera(s): at least 3 are needed to align to ground truth")
    rng = np.random.default_rng(seed)
    best = np.zeros(count, dtype=bool)
    for _ in range(RANSAC_TRIALS):
        sample = rng.choice(count, 3, replace=False)
        candidate = umeyama(source_n3[sample], target_n3[sample])
        inliers = np.linalg.norm(candidate.apply_points(source_n3) - target_n3, axis=1) < inlier_threshold
        if inliers.sum() > best.sum():
            best = inliers
    if best.sum() < 3:
        best = np.ones(count, dtype=bool)
    for _ in range(3):
        fitted = umeyama(source_n3[best], target_n3[best])
        inliers = np.linalg.norm(fitted.apply_points(source_n3) - target_n3, axis=1) < inlier_threshold
        if inliers.sum() < 3 or np.array_equal(inliers, best):
            break
        best = inliers
    return _fit_with_axes(source_n3[best], target_n3[best], source_axes, target_axes, best), best
