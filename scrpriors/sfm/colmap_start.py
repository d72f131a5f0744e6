"""Starting a reconstruction from COLMAP (`reconstruct --init colmap`): pycolmap's SIFT
structure-from-motion registers what it can, and its poses and focal length take the place
of ACE0's seed; the mapping rounds then add the images COLMAP left out. COLMAP's poses and
focal are held (not refined, not re-registered): PnP against a head fitted to them is less
accurate than the bundle adjustment that made them (docs/results.md, "Texture-poor rooms from
COLMAP's start").

COLMAP's scale is arbitrary while the priors and ACE's depth limits are in metres, so the
model is scaled to metric: the median depth of its points in the cameras that see them is
set to the depth network's median there, or without one to the Laplace prior's location.
"""

from __future__ import annotations

import logging
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scrpriors.geometry import Intrinsics
from scrpriors.monodepth.network import DepthNetwork
from scrpriors.sfm.inputs import ReconstructionInput

logger = logging.getLogger(__name__)

EXHAUSTIVE_UP_TO = 250
"""Images up to which every pair is matched; above it, sequential matching (video order)."""


def require_pycolmap() -> None:
    """Refuse --init colmap without pycolmap, before any work."""
    try:
        import pycolmap  # noqa: F401
    except ImportError as error:
        raise RuntimeError(
            "reconstruct --init colmap needs pycolmap: pip install 'scrpriors[colmap]'"
        ) from error


@dataclass(frozen=True)
class ColmapStart:
    world_to_cam_n44: np.ndarray
    """(N, 4, 4) metric poses of the images COLMAP registered; identity for the others."""
    registered_n: np.ndarray
    """(N,) bool."""
    focal_px: float
    """COLMAP's focal length, original pixels."""


def _metric_scale(model, names: dict[str, int], inputs: ReconstructionInput, depth_network: DepthNetwork | None,
                  fallback_depth_m: float) -> float:
    """Factor that makes the model metric (see the module's docstring)."""
    model_depths, network_depths = [], []
    for image in model.images.values():
        world_to_cam = image.cam_from_world().matrix()
        observed = [p for p in image.points2D if p.has_point3D()]
        if not observed:
            continue
        points_k3 = np.array([model.points3D[p.point3D_id].xyz for p in observed])
        depth_k = points_k3 @ world_to_cam[2, :3] + world_to_cam[2, 3]
        model_depths.append(depth_k)
        if depth_network is not None:
            frame = inputs.frames[names[image.name]]
            predicted_hw = depth_network.predict(frame.load_rgb(), frame.intrinsics).depth_hw
            pixels_k2 = np.array([p.xy for p in observed])
            rows = np.clip(pixels_k2[:, 1].astype(int), 0, predicted_hw.shape[0] - 1)
            cols = np.clip(pixels_k2[:, 0].astype(int), 0, predicted_hw.shape[1] - 1)
            network_depths.append(predicted_hw[rows, cols])
    if not model_depths:
        return 1.0
    model_median = float(np.median(np.concatenate(model_depths)))
    target = float(np.median(np.concatenate(network_depths))) if network_depths else fallback_depth_m
    return target / max(model_median, 1e-9)


def run_pycolmap(image_paths: list[Path], intrinsics: Intrinsics, folder: Path, refine_focal: bool,
                 exhaustive: bool, threads: int, seed: int) -> tuple[object | None, dict[str, int]]:
    """pycolmap's SIFT structure-from-motion on the images, in `folder` (a scratch folder, replaced):
    SIMPLE_PINHOLE starting at `intrinsics`, features extracted and matched (every pair, or neighbours
    in the given order) on `threads` threads (0: all), incremental mapping, every RANSAC of matching
    and mapping drawn from `seed`. Returns the model with the most images (None if none) and the
    index of each image by its name in the model."""
    import pycolmap

    if folder.exists():
        shutil.rmtree(folder)
    images = folder / "images"
    images.mkdir(parents=True)
    # Frame names may hold folders (seq-01/frame-000000.color.png): COLMAP sees flat, numbered links.
    names = {}
    for index, path in enumerate(image_paths):
        name = f"{index:06d}{path.suffix}"
        (images / name).symlink_to(path.resolve())
        names[name] = index
    k = intrinsics
    database = folder / "database.db"
    reader = pycolmap.ImageReaderOptions(camera_model="SIMPLE_PINHOLE", camera_params=f"{k.fx},{k.cx},{k.cy}")
    # Seeded, COLMAP still placed a view differently from one call to the next unless both its extraction
    # and its matching ran on one thread (docs/results.md, "Why pycolmap seeded varies").
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = threads or -1
    pycolmap.extract_features(database, images, camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader,
                              extraction_options=extraction, device=pycolmap.Device.cpu)
    # COLMAP seeds its RANSAC from the clock unless told: its registrations varied between runs
    # (76 and 84 of the same 100 views).
    verification = pycolmap.TwoViewGeometryOptions()
    verification.ransac.random_seed = seed
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = threads or -1
    match = pycolmap.match_exhaustive if exhaustive else pycolmap.match_sequential
    match(database, matching_options=matching, verification_options=verification, device=pycolmap.Device.cpu)
    options = pycolmap.IncrementalPipelineOptions(ba_refine_focal_length=refine_focal, ba_refine_principal_point=False,
                                                  random_seed=seed)
    options.mapper.random_seed = seed
    models = pycolmap.incremental_mapping(database, images, folder / "sparse", options)
    model = max(models.values(), key=lambda m: m.num_reg_images()) if models else None
    return model, names


def poses_of_model(model, names: dict[str, int], count: int, scale: float,
                   focal_without_model: float) -> tuple[np.ndarray, np.ndarray, float]:
    """(count, 4, 4) world-to-camera poses of the model's images with translations times `scale`
    (identity for the others), (count,) bool registered, and the model's focal length
    (`focal_without_model` when `model` is None: nothing registered)."""
    world_to_cam = np.tile(np.eye(4), (count, 1, 1))
    registered = np.zeros(count, bool)
    if model is None:
        return world_to_cam, registered, focal_without_model
    for image in model.images.values():
        index = names[image.name]
        world_to_cam[index, :3] = image.cam_from_world().matrix()
        world_to_cam[index, :3, 3] *= scale
        registered[index] = True
    return world_to_cam, registered, float(next(iter(model.cameras.values())).focal_length)


def colmap_start(inputs: ReconstructionInput, folder: Path, refine_focal: bool,
                 depth_network: DepthNetwork | None, fallback_depth_m: float, threads: int,
                 seed: int) -> ColmapStart:
    """Run pycolmap (its RANSAC seeded by `seed`, extracting and matching on `threads`) on the images in
    `folder` (a scratch folder, replaced) and return its metric poses."""
    k = inputs.frames[0].intrinsics
    model, names = run_pycolmap([f.image_path for f in inputs.frames], k, folder, refine_focal,
                                exhaustive=len(inputs) <= EXHAUSTIVE_UP_TO, threads=threads,
                                seed=seed)
    if model is None:
        logger.warning("COLMAP registered no image; the rounds start from nothing")
        return ColmapStart(*poses_of_model(None, names, len(inputs), 1.0, k.fx))
    scale = _metric_scale(model, names, inputs, depth_network, fallback_depth_m)
    world_to_cam, registered, focal = poses_of_model(model, names, len(inputs), scale, k.fx)
    logger.info("COLMAP registered %d of %d images, focal %.1f px; scaled x%.3f to metric", registered.sum(),
                len(inputs), focal, scale)
    return ColmapStart(world_to_cam, registered, focal)
