"""evaluate-depth on an image that the network input resizes: predictions that are the
truth score zero error, and the written PNG follows its documented pixel convention."""

import cv2
import numpy as np
import pytest

from scrpriors.data import load_scene
from scrpriors.eval import depth_evaluation
from scrpriors.geometry import backproject
from scrpriors.nets.image_input import crop_to_stride, feature_pixels, resize_to_short_side, to_gray

WIDTH, HEIGHT, FOCAL = 320, 240, 250.0


def _plane_depth_m(u, v):
    """A slanted wall: any mix-up of pixels shows as depth error."""
    return 1.0 + u / WIDTH + 0.5 * v / HEIGHT


def _scene(root):
    for sub in ("rgb", "poses", "calibration", "depth"):
        (root / sub).mkdir(parents=True)
    cv2.imwrite(str(root / "rgb" / "f.png"), np.full((HEIGHT, WIDTH, 3), 128, np.uint8))
    (root / "poses" / "f.txt").write_text("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    (root / "calibration" / "f.txt").write_text(f"{FOCAL}\n")
    v, u = np.mgrid[0:HEIGHT, 0:WIDTH] + 0.5
    cv2.imwrite(str(root / "depth" / "f.png"), np.round(_plane_depth_m(u, v) * 1000).astype(np.uint16))
    return load_scene(root)


class TruthPredictor:
    """The real input resize and feature-pixel layout, with the true scene coordinates."""

    def __init__(self, *args, **kwargs) -> None:
        pass

    def predict(self, frame):
        gray, intrinsics = resize_to_short_side(to_gray(frame.load_rgb()), frame.intrinsics)
        gray = crop_to_stride(gray)
        intrinsics = intrinsics.with_size(gray.shape[1], gray.shape[0])
        pixels_n2 = feature_pixels(*gray.shape)
        scale = intrinsics.fx / frame.intrinsics.fx
        u, v = pixels_n2[:, 0] / scale, pixels_n2[:, 1] / scale
        return pixels_n2, backproject(u, v, _plane_depth_m(u, v), frame.intrinsics), intrinsics


def test_true_predictions_on_a_resized_image_score_zero_and_png_pixels_follow_the_convention(tmp_path, monkeypatch):
    scene = _scene(tmp_path / "scene")
    monkeypatch.setattr(depth_evaluation, "ScenePredictor", TruthPredictor)
    report = depth_evaluation.evaluate_depth(tmp_path / "unused.pt", scene, tmp_path / "depth")
    metrics = report.map
    assert report.network is None
    assert metrics["abs_rel"] < 2e-3 and metrics["delta1"] == pytest.approx(1.0)
    png = cv2.imread(str(tmp_path / "depth" / "f.png"), cv2.IMREAD_UNCHANGED)
    scale = 480 / HEIGHT
    assert png.shape == (480 // 8, 640 // 8)
    for i, j in [(0, 0), (10, 70), (59, 79)]:
        u, v = (8 * j + 4) / scale, (8 * i + 4) / scale
        assert png[i, j] == pytest.approx(1000 * _plane_depth_m(u, v), abs=1.0), (i, j)
