"""Training pairs: two views of one surface with the pixel where each of the first
view's feature cells appears in the second, from rendered depth or a homography."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from scrpriors.data.synthetic.textures import PHOTOS, sample_photo
from scrpriors.geometry import Intrinsics, backproject
from scrpriors.nets.image_input import feature_pixels
from scrpriors.pretrain.views import SceneViews

MIN_MATCH_SHARE = 0.125
"""Pairs in which fewer of A's cells have a match in B are redrawn."""
MAX_DRAWS = 1000


@dataclass(frozen=True)
class Pair:
    gray_a: np.ndarray
    """(H, W) float32 in [0, 1]."""
    gray_b: np.ndarray
    cells_a: np.ndarray
    """(N,) int64 row-major indices of A's feature cells seen in B."""
    pixels_b: np.ndarray
    """(N, 2) float32 pixel (u, v) in B where those cells' surface points appear."""
    scene: int = -1
    """Index of the scene (and its head), -1 for photographs."""
    coords_a: np.ndarray | None = None
    """(h * w, 3) float32 world coordinates of A's cells (NaN without depth)."""
    coords_b: np.ndarray | None = None


def cell_coordinates(scene: SceneViews, frame: int) -> np.ndarray:
    """(h * w, 3) world coordinates of a view's feature cells, NaN where depth is missing."""
    height, width = scene.depth.shape[1:]
    pixels = feature_pixels(height, width)
    depth = scene.depth[frame][pixels[:, 1].astype(int), pixels[:, 0].astype(int)].astype(np.float64)
    cam = backproject(pixels[:, 0], pixels[:, 1], depth, scene.intrinsics(frame))
    pose = scene.cam_to_world[frame]
    world = cam @ pose[:3, :3].T + pose[:3, 3]
    world[depth <= 0] = np.nan
    return world.astype(np.float32)


def project_visible(
    world_n3: np.ndarray, depth_hw: np.ndarray, cam_to_world: np.ndarray, intrinsics: Intrinsics
) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (N, 2) of world points in a view and whether each is visible there (in the
    image, in front, and not hidden: the view's depth agrees within 2 cm + 3 %)."""
    cam = (world_n3 - cam_to_world[:3, 3]) @ cam_to_world[:3, :3]
    z = cam[:, 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        u = intrinsics.fx * cam[:, 0] / z + intrinsics.cx
        v = intrinsics.fy * cam[:, 1] / z + intrinsics.cy
    height, width = depth_hw.shape
    inside = np.isfinite(z) & (z > 0.1) & (u >= 0) & (u <= width - 1) & (v >= 0) & (v <= height - 1)
    seen = np.zeros_like(inside)
    rows, cols = np.round(v[inside]).astype(int), np.round(u[inside]).astype(int)
    seen_depth = depth_hw[rows, cols].astype(np.float64)
    seen[inside] = (seen_depth > 0) & (np.abs(seen_depth - z[inside]) < 0.02 + 0.03 * z[inside])
    return np.stack([u, v], 1).astype(np.float32), seen


def photometric(gray_hw: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Camera-like changes: gamma, contrast, brightness, defocus blur and sensor noise."""
    image = gray_hw.astype(np.float32) ** rng.uniform(0.7, 1.4)
    image = (image - 0.5) * rng.uniform(0.7, 1.3) + 0.5 + rng.uniform(-0.1, 0.1)
    if rng.random() < 0.5:
        image = cv2.GaussianBlur(image, (0, 0), rng.uniform(0.3, 1.5))
    image = image + rng.normal(0, rng.uniform(0, 0.03), image.shape).astype(np.float32)
    return np.clip(image, 0, 1)


def scene_pair(scenes: list[SceneViews], rng: np.random.Generator, max_gap: int, among: range | None = None) -> Pair:
    """Two nearby views of a random scene (of those indexed by `among`, default all), at
    most `max_gap` frames apart along its camera path."""
    among = range(len(scenes)) if among is None else among
    for _ in range(MAX_DRAWS):
        index = among[int(rng.integers(len(among)))]
        scene = scenes[index]
        frames = len(scene.gray)
        a = int(rng.integers(frames))
        b = (a + int(rng.integers(1, max_gap + 1)) * int(rng.choice([-1, 1]))) % frames
        coords_a, coords_b = cell_coordinates(scene, a), cell_coordinates(scene, b)
        pixels_b, seen = project_visible(coords_a, scene.depth[b], scene.cam_to_world[b], scene.intrinsics(b))
        cells = np.flatnonzero(seen)
        if len(cells) >= MIN_MATCH_SHARE * len(seen):
            return Pair(
                photometric(scene.gray[a] / 255.0, rng),
                photometric(scene.gray[b] / 255.0, rng),
                cells,
                pixels_b[cells],
                index,
                coords_a,
                coords_b,
            )
    raise RuntimeError(
        f"no two views {max_gap} frames apart overlap in {len(among)} scenes; "
        "use more frames per room or scan (--frames-per-room, --scene-frames)"
    )


def _random_view(
    photo_shape: tuple[int, int], size: tuple[int, int], rng: np.random.Generator, around: tuple | None = None
) -> tuple[np.ndarray, tuple]:
    """(3, 3) homography from image pixels to photo pixels: a similarity (centre, scale,
    angle) with its corners jittered by up to 8 % of the image size for perspective."""
    height, width = size
    if around is None:
        centre = rng.uniform(0.3, 0.7, 2) * np.array(photo_shape[::-1])
        scale, angle = rng.uniform(0.5, 1.5), rng.uniform(-0.3, 0.3)
    else:
        centre = around[0] + rng.normal(0, 20, 2)
        scale, angle = around[1] * rng.uniform(0.7, 1.4), around[2] + rng.uniform(-0.5, 0.5)
    corners = np.array([[0, 0], [width, 0], [width, height], [0, height]], np.float64)
    rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    target = (corners - [width / 2, height / 2]) @ rotation.T * scale + centre
    jittered = corners + rng.uniform(-0.08, 0.08, (4, 2)) * [width, height]
    homography = cv2.getPerspectiveTransform(jittered.astype(np.float32), target.astype(np.float32))
    return homography, (centre, scale, angle)


def _apply(homography: np.ndarray, points_n2: np.ndarray) -> np.ndarray:
    mapped = np.c_[points_n2, np.ones(len(points_n2))] @ homography.T
    with np.errstate(invalid="ignore", divide="ignore"):
        return mapped[:, :2] / mapped[:, 2:]


def _warp(photo_hw: np.ndarray, to_photo: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    return cv2.warpPerspective(photo_hw, to_photo, size[::-1], flags=flags, borderMode=cv2.BORDER_REFLECT)


def photo_pair(rng: np.random.Generator, size: tuple[int, int], photo_rgb: np.ndarray | None = None) -> Pair:
    """Two homography-warped views of `photo_rgb` ((H, W, 3) float32 RGB in [0, 1]), or of a
    scikit-image photograph drawn at random."""
    height, width = size
    for _ in range(MAX_DRAWS):
        rgb = sample_photo(str(rng.choice(PHOTOS))) if photo_rgb is None else photo_rgb
        photo = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        to_photo_a, view = _random_view(photo.shape, size, rng)
        to_photo_b, _ = _random_view(photo.shape, size, rng, around=view)
        pixels_a = feature_pixels(height, width)
        in_photo = _apply(to_photo_a, pixels_a)
        pixels_b = _apply(np.linalg.inv(to_photo_b), in_photo)
        inside = (
            (in_photo[:, 0] >= 0) & (in_photo[:, 0] <= photo.shape[1] - 1)
            & (in_photo[:, 1] >= 0) & (in_photo[:, 1] <= photo.shape[0] - 1)
            & (pixels_b[:, 0] >= 0) & (pixels_b[:, 0] <= width - 1)
            & (pixels_b[:, 1] >= 0) & (pixels_b[:, 1] <= height - 1)
        )  # fmt: skip
        cells = np.flatnonzero(inside)
        if len(cells) >= MIN_MATCH_SHARE * len(inside):
            return Pair(
                photometric(_warp(photo, to_photo_a, size), rng),
                photometric(_warp(photo, to_photo_b, size), rng),
                cells,
                pixels_b[cells].astype(np.float32),
            )
    raise RuntimeError(f"no overlapping photograph views of {width}x{height} pixels drawn")
