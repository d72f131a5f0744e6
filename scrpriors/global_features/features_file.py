"""features.npy as GLACE's extractor writes it: one L2-normalised float32 row per image,
in the scene's sorted frame order.

The array says nothing of which image each row belongs to: rows in another order than the
scene's frames would be used unseen, each image with another image's descriptor. A names
file beside it (features.npy -> features.names.txt: the frame name of each row, one a line,
as pose files name the frames) lets that order be checked; `write_features_file` writes
both. A file without one (GLACE's own) is still read, with a warning.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from scrpriors.atomic import write_atomically, write_text_atomically

logger = logging.getLogger(__name__)

NORM_TOLERANCE = 1e-3


def names_file(path: Path) -> Path:
    """Where the frame names of the rows of features file `path` are kept."""
    return Path(path).with_suffix(".names.txt")


def write_features_file(path: Path, features_fd: np.ndarray, frame_names: Sequence[str]) -> Path:
    """Write (frames, D) descriptors to `path` and each row's frame name beside it."""
    if len(features_fd) != len(frame_names):
        raise ValueError(f"{path}: {len(features_fd)} rows of global features for {len(frame_names)} frame names")

    def save(tmp: Path) -> None:
        with tmp.open("wb") as file:  # np.save would add .npy to the temporary file's name
            np.save(file, np.asarray(features_fd, np.float32))

    # Names last, an old names file gone first: a write cut short leaves rows without names
    # (read with a warning), never names that describe other rows.
    names_file(path).unlink(missing_ok=True)
    write_atomically(Path(path), save)
    write_text_atomically(names_file(path), "".join(f"{name}\n" for name in frame_names))
    return Path(path)


def _check_row_order(path: Path, frame_names: Sequence[str]) -> None:
    """Refuse rows whose names file disagrees with the scene's frames, row by row."""
    names_path = names_file(path)
    if not names_path.is_file():
        logger.warning(
            "%s: no %s beside it, so the order of its rows cannot be checked; they are taken to follow the "
            "scene's sorted frame order",
            path,
            names_path.name,
        )
        return
    names = names_path.read_text().splitlines()
    if len(names) != len(frame_names):
        raise ValueError(f"{names_path}: {len(names)} frame names for the {len(frame_names)} rows of {path.name}")
    row = next((i for i, (name, frame) in enumerate(zip(names, frame_names, strict=True)) if name != frame), None)
    if row is not None:
        raise ValueError(
            f"{path}: row {row} holds the features of {names[row]} (as {names_path.name} says), but the scene's "
            f"frame {row} is {frame_names[row]}; write one row per frame in the scene's frame order"
        )


def read_features_file(path: Path, frame_names: Sequence[str], width: int | None = None) -> np.ndarray:
    """(frames, D) float32 descriptors from `path`, one per name of `frame_names` (the scene's
    frames, in order), checked row count, row order (where a names file says it), width,
    finiteness and norm."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: global features file not found; pass a features.npy (--global-features)")
    try:
        features = np.load(path, allow_pickle=False)
    except (ValueError, OSError) as error:
        raise ValueError(f"{path}: not a .npy array of global features ({error})") from error
    if features.ndim != 2:
        raise ValueError(f"{path}: global features must be a 2-D array (images, D); it has shape {features.shape}")
    if features.shape[0] != len(frame_names):
        raise ValueError(
            f"{path}: {features.shape[0]} rows of global features for {len(frame_names)} images; "
            "it needs one row per image, in the scene's sorted order"
        )
    _check_row_order(path, frame_names)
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
