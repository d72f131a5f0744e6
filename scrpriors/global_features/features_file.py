"""features.npy as GLACE's extractor writes it: one L2-normalised float32 row per image,
in the scene's sorted frame order."""

from __future__ import annotations

from pathlib import Path

import numpy as np

NORM_TOLERANCE = 1e-3


def read_features_file(path: Path, frames: int, width: int | None = None) -> np.ndarray:
    """(frames, D) float32 descriptors from `path`, checked row count, width, finiteness and norm."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: global features file not found; pass a features.npy (--global-features)")
    try:
        features = np.load(path, allow_pickle=False)
    except (ValueError, OSError) as error:
        raise ValueError(f"{path}: not a .npy array of global features ({error})") from error
    if features.ndim != 2:
        raise ValueError(f"{path}: global features must be a 2-D array (images, D); it has shape {features.shape}")
    if features.shape[0] != frames:
        raise ValueError(
            f"{path}: {features.shape[0]} rows of global features for {frames} images; "
            "it needs one row per image, in the scene's sorted order"
        )
    if width is not None and features.shape[1] != width:
        raise ValueError(
            f"{path}: global features are {features.shape[1]}-d, but the map was trained on {width}-d ones; "
            "extract the queries' features with the mapping images' extractor"
        )
    features = features.astype(np.float32)
    bad_rows = np.flatnonzero(~np.isfinite(features).all(1))
    if bad_rows.size:
        raise ValueError(f"{path}: row {bad_rows[0]} of the global features holds NaN or inf")
    norms = np.linalg.norm(features, axis=1)
    off = np.flatnonzero(np.abs(norms - 1) > NORM_TOLERANCE)
    if off.size:
        raise ValueError(f"{path}: global features must be L2-normalised; row {off[0]} has norm {norms[off[0]]:.4g}")
    return features
