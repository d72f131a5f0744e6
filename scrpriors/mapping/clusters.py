"""k-means on camera centres: ACE's spatial clusters for an ensemble of heads, and GLACE's
position-decoder centres."""

from __future__ import annotations

import numpy as np

ITERATIONS = 100


def kmeans(points_n3: np.ndarray, k: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(k, 3) centres and (N,) labels of Lloyd's k-means from a k-means++ start, the same
    for the same seed. A cluster left empty is restarted at the point farthest from its centre."""
    points_n3 = np.asarray(points_n3, dtype=np.float64)
    if not 1 <= k <= len(points_n3):
        raise ValueError(f"cannot form {k} clusters from {len(points_n3)} cameras; choose 1 to {len(points_n3)}")
    rng = np.random.default_rng(seed)
    centres = [points_n3[rng.integers(len(points_n3))]]
    for _ in range(1, k):
        squared = ((points_n3[:, None] - np.array(centres)[None]) ** 2).sum(2).min(1)
        total = squared.sum()
        chosen = rng.choice(len(points_n3), p=squared / total) if total > 0 else rng.integers(len(points_n3))
        centres.append(points_n3[chosen])
    centres_k3 = np.array(centres)
    labels_n = np.zeros(len(points_n3), dtype=int)
    for _ in range(ITERATIONS):
        distances_nk = ((points_n3[:, None] - centres_k3[None]) ** 2).sum(2)
        labels_n = distances_nk.argmin(1)
        moved = centres_k3.copy()
        for cluster in range(k):
            members = labels_n == cluster
            if members.any():
                moved[cluster] = points_n3[members].mean(0)
            else:
                moved[cluster] = points_n3[distances_nk.min(1).argmax()]
        if np.allclose(moved, centres_k3):
            break
        centres_k3 = moved
    return centres_k3, labels_n
