"""A COLMAP text model (cameras.txt, images.txt, points3D.txt) of registered images.

COLMAP stores world-to-camera poses with the quaternion scalar first, in OpenCV camera
axes, and pixel coordinates in the same convention as its intrinsics (the principal point
at W/2 is the image centre), which is ours. Each 3D point is one image's confident
prediction, so its track holds that one observation.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scrpriors.atomic import write_text_atomically
from scrpriors.geometry import Intrinsics, invert_pose, rotation_to_quaternion


@dataclass(frozen=True)
class ColmapImage:
    name: str
    cam_to_world: np.ndarray
    intrinsics: Intrinsics
    pixels_k2: np.ndarray
    """(K, 2) pixels of the image's points, original image pixels."""
    coords_k3: np.ndarray
    """(K, 3) their world coordinates."""
    colours_k3: np.ndarray
    """(K, 3) uint8 RGB."""


def _camera_key(k: Intrinsics) -> tuple:
    return (k.width, k.height, round(k.fx, 6), round(k.fy, 6), round(k.cx, 6), round(k.cy, 6))


def write_colmap_text(folder: Path, images: list[ColmapImage]) -> Path:
    """Write the model into `folder` (created if needed); one PINHOLE camera per distinct intrinsics."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    cameras: dict[tuple, int] = {}
    camera_lines, image_lines, point_lines = [], [], []
    point_id = 1
    for image_id, image in enumerate(images, 1):
        if " " in image.name:
            raise ValueError(f"{image.name!r}: COLMAP image names cannot contain spaces")
        k = image.intrinsics
        key = _camera_key(k)
        if key not in cameras:
            cameras[key] = len(cameras) + 1
            params = f"{k.fx:.6f} {k.fy:.6f} {k.cx:.6f} {k.cy:.6f}"
            camera_lines.append(f"{cameras[key]} PINHOLE {k.width} {k.height} {params}")
        world_to_cam = invert_pose(image.cam_to_world)
        qw, qx, qy, qz = rotation_to_quaternion(world_to_cam[:3, :3])
        tx, ty, tz = world_to_cam[:3, 3]
        image_lines.append(
            f"{image_id} {qw:.9f} {qx:.9f} {qy:.9f} {qz:.9f} {tx:.9f} {ty:.9f} {tz:.9f} {cameras[key]} {image.name}"
        )
        observations = []
        for index, ((u, v), (x, y, z), (r, g, b)) in enumerate(
            zip(image.pixels_k2, image.coords_k3, image.colours_k3, strict=True)
        ):
            observations.append(f"{u:.2f} {v:.2f} {point_id}")
            point_lines.append(f"{point_id} {x:.6f} {y:.6f} {z:.6f} {r} {g} {b} 0 {image_id} {index}")
            point_id += 1
        image_lines.append(" ".join(observations))

    def text(header: str, lines: list[str]) -> str:
        return header + "".join(line + "\n" for line in lines)

    write_text_atomically(
        folder / "cameras.txt",
        text("# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n",
             camera_lines),
    )
    write_text_atomically(
        folder / "images.txt",
        text("# Image list with two lines of data per image:\n"
             "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n#   POINTS2D[] as (X, Y, POINT3D_ID)\n",
             image_lines),
    )
    write_text_atomically(
        folder / "points3D.txt",
        text("# 3D point list with one line of data per point:\n"
             "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n", point_lines),
    )
    return folder
