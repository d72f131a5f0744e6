"""Figures of a relocalization run, drawn with matplotlib (headless)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from scrpriors.atomic import write_atomically


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(figure, path: Path) -> Path:
    plt = pyplot()
    write_atomically(path, lambda tmp: figure.savefig(tmp, format="png", dpi=110, bbox_inches="tight"))
    plt.close(figure)
    return path


def error_cdf(path: Path, translation_errors_cm: dict[str, np.ndarray], max_cm: float = 50.0) -> Path:
    """Fraction of queries below each translation error, one curve per method."""
    plt = pyplot()
    figure, axis = plt.subplots(figsize=(5, 3.5))
    for name, errors in translation_errors_cm.items():
        ordered = np.sort(np.nan_to_num(errors, nan=np.inf))
        axis.step(ordered, np.arange(1, len(ordered) + 1) / len(ordered) * 100, where="post", label=name)
    axis.set(xlim=(0, max_cm), ylim=(0, 100), xlabel="translation error (cm)", ylabel="queries (%)")
    axis.set_title("Cumulative error distribution")
    axis.grid(alpha=0.3)
    axis.legend()
    return save_figure(figure, path)


def trajectories(
    path: Path, mapping_xyz: np.ndarray, query_xyz: np.ndarray, estimated_xyz: dict[str, np.ndarray]
) -> Path:
    """Top view (x, y) of mapping cameras, query ground truth and each method's estimates.

    The view is the ground truth's extent plus a margin, so that a few wild estimates do
    not shrink the scene to a dot; each legend entry counts the estimates left outside."""
    plt = pyplot()
    figure, axis = plt.subplots(figsize=(8, 5))
    known_xy = np.concatenate([mapping_xyz[:, :2], query_xyz[:, :2]])
    low, high = known_xy.min(0) - 1.0, known_xy.max(0) + 1.0
    axis.plot(*mapping_xyz[:, :2].T, "-", color="0.6", lw=1, label="mapping cameras")
    axis.plot(*query_xyz[:, :2].T, "k-", lw=1.5, label="query ground truth")
    for name, xyz in estimated_xyz.items():
        outside = int(np.sum(np.any((xyz[:, :2] < low) | (xyz[:, :2] > high), axis=1)))
        label = f"estimated ({name})" + (f", {outside} outside the view" if outside else "")
        axis.plot(*xyz[:, :2].T, ".", ms=4, label=label)
    axis.set(aspect="equal", xlabel="x (m)", ylabel="y (m)", title="Camera trajectories (top view)")
    axis.set(xlim=(low[0], high[0]), ylim=(low[1], high[1]))
    axis.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1))
    return save_figure(figure, path)


def point_cloud_errors(path: Path, clouds: dict[str, tuple[np.ndarray, np.ndarray]], max_error_m: float = 0.5) -> Path:
    """Top view of each map's predicted points, coloured by distance to the true surface."""
    plt = pyplot()
    figure, axes = plt.subplots(1, len(clouds), figsize=(5 * len(clouds), 4.6), squeeze=False)
    for axis, (name, (points, errors)) in zip(axes[0], clouds.items(), strict=True):
        order = np.argsort(-errors)
        shown = axis.scatter(
            points[order, 0], points[order, 1], c=errors[order], s=1, cmap="viridis_r", vmin=0, vmax=max_error_m
        )
        within = 100 * np.mean(errors < 0.1)
        axis.set(aspect="equal", xlabel="x (m)", ylabel="y (m)", title=f"{name}: {within:.0f}% within 10 cm")
    figure.colorbar(shown, ax=axes[0].tolist(), label="error (m)")
    return save_figure(figure, path)


def frame_and_depth(path: Path, rgb: np.ndarray, depths_m: dict[str, np.ndarray]) -> Path:
    """One frame beside its measured depth and each map's predicted depth."""
    plt = pyplot()
    figure, axes = plt.subplots(1, 1 + len(depths_m), figsize=(3.6 * (1 + len(depths_m)), 3))
    axes[0].imshow(rgb)
    axes[0].set_title("frame")
    top = max(float(np.percentile(d[d > 0], 98)) for d in depths_m.values() if np.any(d > 0))
    for axis, (name, depth) in zip(axes[1:], depths_m.items(), strict=True):
        shown = axis.imshow(depth, cmap="magma", vmin=0, vmax=top)
        axis.set_title(name)
    for axis in axes:
        axis.axis("off")
    figure.colorbar(shown, ax=axes.tolist(), label="depth (m)", shrink=0.8)
    return save_figure(figure, path)


def point_cloud_gallery(path: Path, clouds_n3: list[np.ndarray], title: str) -> Path:
    """Each cloud in 3D, coloured by the coordinate with the least spread (height for rooms)."""
    plt = pyplot()
    columns = min(4, len(clouds_n3))
    rows = -(-len(clouds_n3) // columns)
    figure = plt.figure(figsize=(3.2 * columns, 3.2 * rows))
    for i, cloud in enumerate(clouds_n3):
        axis = figure.add_subplot(rows, columns, i + 1, projection="3d")
        flattest = int(np.argmin(cloud.std(0)))
        axis.scatter(*cloud.T, c=cloud[:, flattest], s=0.3, cmap="viridis", linewidths=0)
        axis.set_box_aspect(np.ptp(cloud, axis=0) + 1e-6)
        axis.set_axis_off()
    figure.suptitle(title)
    return save_figure(figure, path)
