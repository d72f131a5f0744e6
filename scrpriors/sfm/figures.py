"""Figures of a reconstruction: cameras and points from above, progress per round."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from scrpriors.eval.figures import pyplot, save_figure

MAX_DRAWN_POINTS = 40_000


def _ground_axes(centres_n3: np.ndarray) -> tuple[int, int]:
    """The two world axes along which the cameras spread most: a top view for a walk."""
    spread = centres_n3.std(0) if len(centres_n3) > 1 else np.array([1.0, 0.0, 1.0])
    first, second = np.argsort(spread)[::-1][:2]
    return int(first), int(second)


def top_view(path: Path, centres_n3: np.ndarray, points_n3: np.ndarray, colours_n3: np.ndarray) -> Path:
    """Registered camera centres over the point cloud, seen along the axis they vary least in."""
    plt = pyplot()
    a, b = _ground_axes(centres_n3)
    figure, (cameras_axis, cloud_axis) = plt.subplots(1, 2, figsize=(11, 5))
    rng = np.random.default_rng(0)
    drawn = rng.permutation(len(points_n3))[:MAX_DRAWN_POINTS]
    cameras_axis.plot(centres_n3[:, a], centres_n3[:, b], "-", color="0.7", lw=0.8)
    cameras_axis.scatter(centres_n3[:, a], centres_n3[:, b], c=np.arange(len(centres_n3)), cmap="viridis", s=8)
    cameras_axis.set(aspect="equal", title="Registered cameras (top view)", xlabel=f"axis {a}", ylabel=f"axis {b}")
    if len(drawn):
        cloud_axis.scatter(points_n3[drawn, a], points_n3[drawn, b], c=colours_n3[drawn] / 255.0, s=0.3)
    cloud_axis.plot(centres_n3[:, a], centres_n3[:, b], "r.", ms=2)
    low, high = centres_n3[:, [a, b]].min(0), centres_n3[:, [a, b]].max(0)
    if len(drawn):
        low = np.minimum(low, np.percentile(points_n3[:, [a, b]], 1, axis=0))
        high = np.maximum(high, np.percentile(points_n3[:, [a, b]], 99, axis=0))
    cloud_axis.set(aspect="equal", title="Point cloud (top view)", xlabel=f"axis {a}", ylabel=f"axis {b}",
                   xlim=(low[0] - 0.5, high[0] + 0.5), ylim=(low[1] - 0.5, high[1] + 0.5))
    return save_figure(figure, path)


def rounds_plot(path: Path, rounds: list[int], registered_percent: list[float], focal_px: list[float]) -> Path:
    plt = pyplot()
    figure, (left, right) = plt.subplots(1, 2, figsize=(10, 3.5))
    left.plot(rounds, registered_percent, "o-")
    left.set(xlabel="round (0 = seed, last = final refit)", ylabel="images above the round threshold (%)",
             ylim=(0, 100))
    left.grid(alpha=0.3)
    right.plot(rounds, focal_px, "o-")
    right.set(xlabel="round", ylabel="focal length (px)")
    right.grid(alpha=0.3)
    return save_figure(figure, path)
