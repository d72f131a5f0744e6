"""Surface materials: photographs shipped by scikit-image and procedural ones."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

TEXTURE_SIZE = 256
PHOTOS = (
    "astronaut",
    "brick",
    "camera",
    "chelsea",
    "clock",
    "coffee",
    "coins",
    "grass",
    "gravel",
    "horse",
    "hubble_deep_field",
    "immunohistochemistry",
    "moon",
    "page",
    "rocket",
    "text",
    "retina",
    "stereo_motorcycle",
)
"""scikit-image sample images that ship inside the package (no download)."""


@dataclass(frozen=True)
class Material:
    texture: np.ndarray
    """(S, S, 3) float32 RGB in [0, 1], tiled over the surface."""
    tile_m: float
    """Metres covered by one tile of the texture."""
    name: str


def _as_rgb(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image, dtype=np.float32)
    if image.max() > 1.0:
        image = image / 255.0
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    return image[..., :3]


@functools.cache
def sample_photo(name: str) -> np.ndarray:
    """A scikit-image sample photograph as float RGB, decoded once per process."""
    import skimage.data

    loaded = getattr(skimage.data, name)()
    return _as_rgb(loaded[0] if isinstance(loaded, tuple) else loaded)


def photo(name: str, rng: np.random.Generator) -> np.ndarray:
    """A random square crop of a scikit-image sample photograph."""
    image = sample_photo(name)
    side = min(image.shape[:2])
    y = rng.integers(0, image.shape[0] - side + 1)
    x = rng.integers(0, image.shape[1] - side + 1)
    return cv2.resize(image[y : y + side, x : x + side], (TEXTURE_SIZE, TEXTURE_SIZE), interpolation=cv2.INTER_AREA)


def _smooth_noise(rng: np.random.Generator, octaves: int = 4, repeats: int = 1) -> np.ndarray:
    """Tileable fractal value noise in [0, 1], `repeats` x `repeats` tiles' worth of it at the size
    of as many tiles (independent cells, so the larger texture does not repeat)."""
    size = TEXTURE_SIZE * repeats
    total = np.zeros((size, size), np.float32)
    for octave in range(octaves):
        cells = 4 * 2**octave * repeats
        grid = rng.random((cells, cells)).astype(np.float32)
        tiled = np.tile(grid, (3, 3))
        up = cv2.resize(tiled, (3 * size, 3 * size), interpolation=cv2.INTER_CUBIC)
        total += up[size : 2 * size, size : 2 * size] / 2**octave
    total -= total.min()
    return total / max(total.max(), 1e-6)


def _tint(gray: np.ndarray, colour: np.ndarray) -> np.ndarray:
    return np.clip(gray[..., None] * colour[None, None, :], 0.0, 1.0).astype(np.float32)


def _grid(repeats: int) -> tuple[np.ndarray, np.ndarray]:
    """(y, x) texture coordinates in tiles, 0 to `repeats`."""
    size = TEXTURE_SIZE * repeats
    return np.mgrid[0:size, 0:size] / TEXTURE_SIZE


def wood(rng: np.random.Generator, repeats: int = 1) -> np.ndarray:
    y, x = _grid(repeats)
    rings = np.sin(2 * np.pi * (rng.integers(6, 14) * (y + 0.15 * _smooth_noise(rng, repeats=repeats))) + 3 * x)
    grain = 0.6 + 0.25 * rings + 0.15 * _smooth_noise(rng, 6, repeats)
    return _tint(grain, np.array([0.75, 0.5, 0.3]) * rng.uniform(0.7, 1.2))


def tiles(rng: np.random.Generator, repeats: int = 1) -> np.ndarray:
    count = int(rng.integers(2, 6))
    y, x = _grid(repeats)
    y, x = y * count, x * count
    grout = (np.minimum(x % 1, y % 1) < 0.06).astype(np.float32)
    cell = (np.floor(x) + np.floor(y) * count).astype(int) % 7
    shades = 0.65 + 0.35 * rng.random(7)
    base = shades[cell] * (0.9 + 0.1 * _smooth_noise(rng, 5, repeats))
    return _tint(base * (1 - grout) + 0.3 * grout, rng.uniform(0.5, 1.0, 3))


def plaster(rng: np.random.Generator, repeats: int = 1) -> np.ndarray:
    return _tint(0.8 + 0.2 * _smooth_noise(rng, 6, repeats), rng.uniform(0.6, 1.0, 3))


def noise(rng: np.random.Generator, repeats: int = 1) -> np.ndarray:
    return np.stack([_smooth_noise(rng, 5, repeats) for _ in range(3)], axis=2)


def checker(rng: np.random.Generator) -> np.ndarray:
    count = int(rng.integers(4, 9))
    y, x = np.mgrid[0:TEXTURE_SIZE, 0:TEXTURE_SIZE] * count // TEXTURE_SIZE
    pattern = ((x + y) % 2).astype(np.float32) * 0.7 + 0.15
    return _tint(pattern, rng.uniform(0.6, 1.0, 3))


def flat(rng: np.random.Generator) -> np.ndarray:
    colour = rng.uniform(0.5, 0.95, 3).astype(np.float32)
    return np.broadcast_to(colour, (TEXTURE_SIZE, TEXTURE_SIZE, 3)).copy()


PROCEDURAL = {"wood": wood, "tiles": tiles, "plaster": plaster, "noise": noise}


def random_material(
    rng: np.random.Generator, kinds: tuple[str, ...], photo_share: float = 0.4, tile_m: tuple[float, float] = (0.4, 1.5)
) -> Material:
    """A photograph (with probability `photo_share`) or one of the procedural `kinds`,
    tiled every U(tile_m) metres."""
    tile = float(rng.uniform(*tile_m))
    if rng.random() < photo_share:
        name = PHOTOS[rng.integers(len(PHOTOS))]
        return Material(photo(name, rng), tile, f"photo:{name}")
    kind = kinds[rng.integers(len(kinds))]
    return Material(PROCEDURAL[kind](rng), tile, kind)


def unrepeated(material: Material, span_m: float, rng: np.random.Generator) -> Material:
    """The material over at least `span_m` metres without showing a texel twice: a procedural
    texture drawn anew at the size of as many tiles (the same detail per metre), a photograph at
    its own resolution stretched across the span."""
    if material.name in PROCEDURAL:
        repeats = int(np.ceil(span_m / material.tile_m))
        return Material(PROCEDURAL[material.name](rng, repeats), repeats * material.tile_m, material.name)
    name = material.name.split(":", 1)[-1]
    image = sample_photo(name) if name in PHOTOS else material.texture
    side = min(image.shape[:2])
    size = max(side, TEXTURE_SIZE)
    texture = cv2.resize(image[:side, :side], (size, size), interpolation=cv2.INTER_CUBIC)
    return Material(np.clip(texture, 0.0, 1.0), span_m, material.name)


def picture(rng: np.random.Generator, width_m: float) -> Material:
    """A photograph shown once across a picture `width_m` wide."""
    name = PHOTOS[rng.integers(len(PHOTOS))]
    return Material(photo(name, rng), width_m, f"picture:{name}")
