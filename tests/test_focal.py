"""The initial focal length: read from a photograph's EXIF as COLMAP reads it, and searched
at the seed, where the candidate nearest the true focal length registers the most inliers."""

import numpy as np
import pytest
import torch
from PIL import Image

from scrpriors.data import load_scene
from scrpriors.data.exif import exif_focal_px
from scrpriors.data.synthetic.generate import SynthConfig, synthesize_scene
from scrpriors.localize.ransac import RansacConfig
from scrpriors.mapping.config import MappingConfig
from scrpriors.nets.encoder import for_inference, load_encoder
from scrpriors.sfm.config import config_from_preset
from scrpriors.sfm.features import build_feature_cache
from scrpriors.sfm.inputs import prepare_input
from scrpriors.sfm.seeding import choose_seed, search_focal

FOCAL_35MM = 28


def _photo(path, width=640, height=480, focal_35mm=FOCAL_35MM):
    pixels = np.random.default_rng(0).integers(0, 255, (height, width, 3), dtype=np.uint8)
    image = Image.fromarray(pixels)
    exif = Image.Exif()
    if focal_35mm is not None:
        exif.get_ifd(0x8769)[0xA405] = focal_35mm
    image.save(path, exif=exif.tobytes())


def test_exif_focal_is_the_35mm_equivalent_over_36mm_times_the_long_side(tmp_path):
    _photo(tmp_path / "wide.jpg")
    _photo(tmp_path / "tall.jpg", width=480, height=640)
    _photo(tmp_path / "plain.jpg", focal_35mm=None)
    assert exif_focal_px(tmp_path / "wide.jpg") == pytest.approx(28 / 36 * 640)
    assert exif_focal_px(tmp_path / "tall.jpg") == pytest.approx(28 / 36 * 640)
    assert exif_focal_px(tmp_path / "plain.jpg") is None


def test_reconstruction_starts_from_the_exif_focal_else_from_the_diagonal(tmp_path):
    photos, plain = tmp_path / "photos", tmp_path / "plain"
    photos.mkdir()
    plain.mkdir()
    for i in range(2):
        _photo(photos / f"{i}.jpg")
        _photo(plain / f"{i}.jpg", focal_35mm=None)
    inputs = prepare_input(load_scene(photos))
    assert inputs.frames[1].intrinsics.fx == pytest.approx(28 / 36 * 640) and not inputs.focal_known
    assert prepare_input(load_scene(plain)).frames[0].intrinsics.fx == pytest.approx(0.7 * 800)


@pytest.mark.slow  # three seed mappings and their registrations
def test_the_focal_search_keeps_the_candidate_nearest_the_truth(tmp_path):
    config = SynthConfig(mapping_frames=24, query_frames=0, points=1000, layout="rectangle", gaze="inward")
    room = synthesize_scene(7, tmp_path / "room", config).mapping
    true_focal = config.intrinsics.fx
    # The rendered depth seeds, so that the search is judged on exact structure (as a perfect depth network's).
    inputs = prepare_input(load_scene(room, frames="range:0:12"), focal=1.25 * true_focal,
                           seed_depth_folder=room / "depth")
    settings = config_from_preset("cpu", seed_candidates=1, seed_iterations=300, warmup_iterations=50,
                                  cooldown_iterations=100, batch_size=1024, augmented_passes=1,
                                  registration_confidence=50, focal_search=(0.8, 1.6))
    device = torch.device("cpu")
    encoder = for_inference(load_encoder("scrpriors")[0], device)
    cache = build_feature_cache(inputs, encoder, MappingConfig(), 1, 1024, device, 0)
    ransac = RansacConfig(max_iterations=200, min_iterations=50, seed=0)
    seed = choose_seed(inputs, cache, encoder, settings, ransac, device)
    searched = search_focal(seed, inputs, cache, encoder, settings, ransac, device)
    assert searched.focal_factor == 0.8, "0.8 x 1.25 x the true focal length is the truth"
    assert searched.registration.inliers_n.sum() > seed.registration.inliers_n.sum()
