from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"


@pytest.fixture(scope="session")
def data_dir() -> Path:
    if not DATA.is_dir():
        pytest.skip(
            f"needs the real data of ../shared/data (7-Scenes RedKitchen and stairs frames, a ScanNet room), "
            f"not found at {DATA}; see README, 'Tests'"
        )
    return DATA


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Every test that reads ../shared/data is `slow`: the default run then does the same work
    whether or not the data lies beside the clone, and its time does not grow with it (on a CPU
    without bf16 in hardware the real-data tests take over an hour)."""
    for item in items:
        if "data_dir" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.slow)


TILTED_PLANE = (np.array([0.3, -0.2, -1.0]) / np.linalg.norm([0.3, -0.2, -1.0]), -2.0)
"""(unit normal n, offset d) of the world plane n . X = d that ScanNet-style fixtures see."""


def _poses_facing_the_plane(count: int) -> list[np.ndarray]:
    poses = []
    for i in range(count):
        angle = 0.05 * i
        rotation = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]])
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = rotation, [0.1 * i, 0.05 * i, 0.0]
        poses.append(pose)
    return poses


def plane_depth_m(cam_to_world: np.ndarray, k: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H, W) depth of the tilted plane seen through pixel centres (u, v integer indices)."""
    normal, offset = TILTED_PLANE
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    rays_cam = np.stack([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], np.ones_like(u)], -1)
    rays_world = rays_cam @ cam_to_world[:3, :3].T
    depth = (offset - normal @ cam_to_world[:3, 3]) / (rays_world @ normal)
    return np.where(depth > 0, depth, 0.0)


@pytest.fixture
def scannet_export(tmp_path):
    """Writes a ScanNet SensReader export of the tilted plane: 1296x968-like colour (here
    320x240, principal point off-centre), 160x120 depth, 4x4 intrinsics; frame 2's pose is
    inf, as ScanNet writes tracking failures. Returns a function(name, depth=True, frames=6)."""
    import cv2

    def write(name: str = "scene0001_00", depth: bool = True, frames: int = 6, color_size=(320, 240)) -> Path:
        root = tmp_path / name
        for part in ("color", "depth", "pose", "intrinsic"):
            (root / part).mkdir(parents=True, exist_ok=True)
        width, height = color_size
        k_color = np.array([[300.0, 0, 0.55 * width], [0, 300.0, 0.45 * height], [0, 0, 1]])
        k_depth = k_color.copy()
        k_depth[:2] *= 0.5
        for file, k in (("intrinsic_color.txt", k_color), ("intrinsic_depth.txt", k_depth)):
            k4 = np.eye(4)
            k4[:3, :3] = k
            np.savetxt(root / "intrinsic" / file, k4)
        rng = np.random.default_rng(0)
        for i, pose in enumerate(_poses_facing_the_plane(frames)):
            texture = cv2.resize(rng.integers(0, 255, (height // 8, width // 8, 3), dtype=np.uint8), (width, height))
            cv2.imwrite(str(root / "color" / f"{i}.jpg"), texture)
            written = np.full((4, 4), np.inf) if i == 2 else pose
            np.savetxt(root / "pose" / f"{i}.txt", written)
            if depth:
                depth_m = plane_depth_m(pose, k_depth, width // 2, height // 2)
                cv2.imwrite(str(root / "depth" / f"{i}.png"), np.round(depth_m * 1000).astype(np.uint16))
        return root

    return write
