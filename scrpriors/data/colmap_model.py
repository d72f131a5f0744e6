"""A COLMAP model with its images, as posed input: ROOT/images/ and a text or binary model.

The model (cameras, images, points3D as .bin or .txt) is found in ROOT/sparse/0/ (where
COLMAP's mapper writes the first reconstruction), ROOT/sparse/ (where `colmap
image_undistorter` writes) or ROOT itself, and read through pycolmap; image names are paths
under ROOT/images/. COLMAP stores world-to-camera poses (cam_from_world), OpenCV axes; they
are inverted here. Its principal point is taken as written, the convention our COLMAP
export writes too (export/colmap.py). Images the model holds without a pose are skipped.

Only pinhole images can be mapped: PINHOLE and SIMPLE_PINHOLE cameras, and the distorting
models whose distortion parameters are all zero (SIMPLE_RADIAL, RADIAL, OPENCV,
FULL_OPENCV); any other camera is refused with the way to undistort the images.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from scrpriors.data.images import image_size
from scrpriors.data.scene import DatasetError, Frame, Scene
from scrpriors.geometry import Intrinsics, check_rigid, invert_pose

logger = logging.getLogger(__name__)

MODEL_FOLDERS = ("sparse/0", "sparse", ".")
"""Where, under the project folder, the model is looked for, in this order."""
PINHOLE_MODELS = ("SIMPLE_PINHOLE", "PINHOLE")
PINHOLE_WHEN_UNDISTORTED = ("SIMPLE_RADIAL", "RADIAL", "OPENCV", "FULL_OPENCV")
"""Models that project as a pinhole when their distortion parameters are zero (fisheye
models do not: their projection is not perspective even then)."""


def _holds_model(folder: Path) -> bool:
    return all(any((folder / f"{part}{ext}").is_file() for ext in (".bin", ".txt")) for part in ("cameras", "images"))


def model_folder(root: Path) -> Path | None:
    """The folder of the model under a COLMAP project folder, or None."""
    return next((root / sub for sub in MODEL_FOLDERS if _holds_model(root / sub)), None)


def is_colmap_project(folder: Path) -> bool:
    return (folder / "images").is_dir() and model_folder(folder) is not None


def _load_reconstruction(model: Path):
    try:
        import pycolmap
    except ImportError as error:
        raise RuntimeError(f"{model}: reading COLMAP models needs pycolmap: pip install 'scrpriors[colmap]'") from error
    try:
        return pycolmap.Reconstruction(model)
    except (RuntimeError, ValueError) as error:
        raise DatasetError(
            f"{model}: not a readable COLMAP model (cameras, images, points3D as .bin or .txt): {error}"
        ) from error


def _intrinsics(camera, camera_id: int, model: Path, images: Path) -> Intrinsics:
    """Pinhole intrinsics of a pycolmap camera; refuses a camera that distorts."""
    name = camera.model.name
    params = np.asarray(camera.params, dtype=np.float64)
    distortion = params[list(camera.extra_params_idxs())]
    if name not in PINHOLE_MODELS and not (name in PINHOLE_WHEN_UNDISTORTED and not np.any(distortion)):
        raise DatasetError(
            f"{model}: camera {camera_id} is {name} with parameters {params.tolist()}; mapping needs "
            f"undistorted pinhole images ({', '.join(PINHOLE_MODELS)}, or a model whose distortion is zero). "
            f"Undistort them first: colmap image_undistorter --image_path {images} --input_path {model} "
            "--output_path OUT, then read OUT (its images/ and sparse/)"
        )
    fx, fy = float(camera.focal_length_x), float(camera.focal_length_y)
    cx, cy = float(camera.principal_point_x), float(camera.principal_point_y)
    if not (np.isfinite([fx, fy, cx, cy]).all() and fx > 0 and fy > 0):
        raise DatasetError(f"{model}: camera {camera_id} has focal lengths {fx:g}, {fy:g}; expected positive pixels")
    return Intrinsics(fx, fy, cx, cy, int(camera.width), int(camera.height))


def read_colmap_project(folder: Path) -> Scene:
    """The images with a pose, sorted by name, with their cameras' intrinsics."""
    folder = Path(folder)
    model = model_folder(folder)
    if model is None:
        raise DatasetError(f"{folder}: no COLMAP model (cameras and images .bin or .txt) in sparse/0/, sparse/ or here")
    if model.name == "0" and sum(p.is_dir() for p in model.parent.iterdir()) > 1:
        logger.info("%s: reading the model in sparse/0; the other models in sparse/ are ignored", folder)
    reconstruction = _load_reconstruction(model)
    images = folder / "images"
    intrinsics: dict[int, Intrinsics] = {}
    frames, unposed = [], 0
    for image in sorted(reconstruction.images.values(), key=lambda image: image.name):
        if not image.has_pose:
            unposed += 1
            continue
        path = images / image.name
        if not path.is_file():
            raise DatasetError(f"{path}: image {image.name} of the COLMAP model {model} is missing")
        if image.camera_id not in intrinsics:
            camera = reconstruction.cameras[image.camera_id]
            intrinsics[image.camera_id] = _intrinsics(camera, image.camera_id, model, images)
        k = intrinsics[image.camera_id]
        width, height = image_size(path)
        if (width, height) != (k.width, k.height):
            raise DatasetError(
                f"{path}: {width}x{height}, but its COLMAP camera {image.camera_id} in {model} is "
                f"{k.width}x{k.height}; the images must be those the model was made from"
            )
        world_to_cam = np.eye(4)
        world_to_cam[:3] = image.cam_from_world().matrix()
        cam_to_world = check_rigid(invert_pose(world_to_cam), f"{model}: image {image.name}")
        frames.append(Frame(name=image.name, image_path=path, intrinsics=k, cam_to_world=cam_to_world))
    if unposed:
        logger.info("%s: %d images without a pose in the model skipped", folder, unposed)
    if not frames:
        raise DatasetError(f"{model}: the COLMAP model holds no image with a pose")
    return Scene(folder, tuple(frames))
