"""A Laplace distribution over camera depth, fitted by maximum likelihood to depth maps."""

from __future__ import annotations

import json
import logging
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from scrpriors.atomic import write_text_atomically
from scrpriors.data.scene import Scene
from scrpriors.progress import track

logger = logging.getLogger(__name__)
FORMAT = "scrpriors-depth-prior"


@dataclass(frozen=True)
class LaplaceDepthPrior:
    mu: float
    """Location (median depth), metres."""
    b: float
    """Scale (mean absolute deviation from the median), metres."""
    num_depths: int
    sources: tuple[str, ...]


def fit_laplace(depths_m: np.ndarray) -> tuple[float, float]:
    """Maximum-likelihood (mu, b) of a Laplace: the median and the mean absolute deviation."""
    if depths_m.size == 0:
        raise ValueError("no valid depth values to fit a prior to")
    mu = float(np.median(depths_m))
    return mu, float(np.mean(np.abs(depths_m - mu)))


def fit_depth_prior(scenes: list[Scene], max_frames: int = 100, seed: int = 0) -> LaplaceDepthPrior:
    """Fit to the valid depths of up to `max_frames` random frames drawn from `scenes`."""
    frames = [frame for scene in scenes for frame in scene.frames if frame.depth is not None]
    if not frames:
        raise ValueError("none of the given scenes has depth maps; fit-depth-prior needs RGB-D scenes")
    rng = np.random.default_rng(seed)
    chosen = rng.choice(len(frames), size=min(max_frames, len(frames)), replace=False)
    depths = []
    for index in track(sorted(chosen), desc="depth maps", unit="map"):
        depth = frames[index].load_depth_m()
        depths.append(depth[depth > 0])
    mu, b = fit_laplace(np.concatenate(depths))
    sources = tuple(sorted({str(scene.root) for scene in scenes}))
    logger.info("Laplace depth prior: mu = %.3f m, b = %.3f m from %d maps", mu, b, len(chosen))
    return LaplaceDepthPrior(mu, b, int(sum(d.size for d in depths)), sources)


def save_depth_prior(path: Path, prior: LaplaceDepthPrior) -> Path:
    return write_text_atomically(path, json.dumps({"format": FORMAT, **asdict(prior)}, indent=2) + "\n")


def load_depth_prior(path: Path) -> LaplaceDepthPrior:
    path = Path(path)
    try:
        payload = json.loads(path.read_text())
    except FileNotFoundError as error:
        raise FileNotFoundError(
            f"{path}: depth prior file not found; make one with `scrpriors fit-depth-prior`"
        ) from error
    except json.JSONDecodeError as error:
        raise ValueError(f"{path}: not a depth prior file ({error})") from error
    if payload.get("format") != FORMAT:
        raise ValueError(f"{path}: not a depth prior file (written by `scrpriors fit-depth-prior`)")
    for name in ("mu", "b"):
        value = payload.get(name)
        if not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
            raise ValueError(f"{path}: the prior's {name} must be a finite number of metres above 0; got {value}")
    return LaplaceDepthPrior(payload["mu"], payload["b"], payload["num_depths"], tuple(payload["sources"]))
