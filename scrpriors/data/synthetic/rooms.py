"""Room-scale indoor layouts in the spirit of ScanNet rooms, built from primitives.

World frame: metres, z up, floor at z = 0. Every surface is a triangle mesh with one
material; the union is what the renderer ray-casts and the point cloud samples.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from scrpriors.data.synthetic.textures import Material, checker, flat, picture, random_material, unrepeated

VARIANTS = ("textured", "unique", "textureless", "plain-walls", "repeated")
"""'textured': photo and procedural textures, each repeated every 0.4-4 m; 'unique': the same
room with no texture shown twice (procedural ones drawn at the size of their surface,
photographs stretched across it), so that nothing a view sees is anywhere else;
'textureless': plain walls and floor, furniture mostly plain; 'plain-walls': plain walls, floor
and ceiling around textured furniture and pictures (the paper's teaser case); 'repeated': the
same pattern on every surface."""
LAYOUTS = ("rectangle", "l-shape", "two-rooms")
WALL_CLEARANCE = 1.1
"""Metres kept free of tall furniture in front of the camera path."""
WALL_KINDS = ("plaster", "noise")
WALL_TILE_M = (2.0, 4.0)
"""Procedural wall materials and the range of their tile sizes, metres."""


@dataclass
class Room:
    surfaces: list[tuple[trimesh.Trimesh, int]] = field(default_factory=list)
    """(mesh, material index) pairs."""
    materials: list[Material] = field(default_factory=list)
    rectangles: list[tuple[float, float, float, float]] = field(default_factory=list)
    """Floor area as (x0, y0, x1, y1) rectangles."""
    height: float = 2.7
    waypoints: list[tuple[float, float]] = field(default_factory=list)
    """A closed loop through the free floor area, for camera paths."""
    layout: str = "rectangle"
    variant: str = "textured"

    def add(self, mesh: trimesh.Trimesh, material: int) -> None:
        self.surfaces.append((mesh, material))

    def material(self, value: Material) -> int:
        self.materials.append(value)
        return len(self.materials) - 1

    def mesh(self) -> tuple[trimesh.Trimesh, np.ndarray]:
        """All surfaces as one mesh, and the (F,) material index of every face."""
        meshes = [m for m, _ in self.surfaces]
        face_material = np.concatenate([np.full(len(m.faces), i) for m, i in self.surfaces])
        return trimesh.util.concatenate(meshes), face_material


def _quad(corners: np.ndarray) -> trimesh.Trimesh:
    """Two triangles over four corners given counter-clockwise as seen from the front."""
    return trimesh.Trimesh(corners, [[0, 1, 2], [0, 2, 3]], process=False)


def _box(centre: tuple[float, float, float], size: tuple[float, float, float], yaw: float = 0.0) -> trimesh.Trimesh:
    transform = trimesh.transformations.rotation_matrix(yaw, [0, 0, 1])
    transform[:3, 3] = centre
    return trimesh.creation.box(extents=size, transform=transform)


def _floor_and_ceiling(room: Room, floor: int, ceiling: int) -> None:
    for x0, y0, x1, y1 in room.rectangles:
        room.add(_quad(np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]], float)), floor)
        h = room.height
        room.add(_quad(np.array([[x0, y0, h], [x0, y1, h], [x1, y1, h], [x1, y0, h]], float)), ceiling)


def _edges(polygon: list[tuple[float, float]]) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    """(start, end) of every side of a closed polygon."""
    return list(zip(polygon, polygon[1:] + polygon[:1], strict=True))


def _walls(room: Room, polygon: list[tuple[float, float]], materials: list[int]) -> None:
    """Inward-facing wall quads along a counter-clockwise floor polygon, the i-th wall in
    materials[i % len(materials)]."""
    for i, ((xa, ya), (xb, yb)) in enumerate(_edges(polygon)):
        h = room.height
        corners = np.array([[xb, yb, 0], [xa, ya, 0], [xa, ya, h], [xb, yb, h]], float)
        room.add(_quad(corners), materials[i % len(materials)])


def _pictures(room: Room, polygon: list[tuple[float, float]], rng: np.random.Generator) -> None:
    """Framed photographs hung on the walls, 1 cm in front of them, as rooms have."""
    for (xa, ya), (xb, yb) in _edges(polygon):
        length = float(np.hypot(xb - xa, yb - ya))
        along = np.array([xb - xa, yb - ya]) / length
        inward = np.array([-along[1], along[0]])
        for _ in range(int(rng.integers(0, 3)) if length > 1.5 else 0):
            width, height = rng.uniform(0.5, min(1.4, length - 0.4)), rng.uniform(0.4, 1.0)
            centre = np.array([xa, ya]) + along * rng.uniform(width / 2 + 0.1, length - width / 2 - 0.1)
            centre += inward * 0.01
            z = rng.uniform(1.2, min(1.9, room.height - height / 2 - 0.1))
            left, right = centre - along * width / 2, centre + along * width / 2
            corners = np.array(
                [[*right, z - height / 2], [*left, z - height / 2], [*left, z + height / 2], [*right, z + height / 2]]
            )
            room.add(_quad(corners), room.material(picture(rng, width)))


def _layout(room: Room, rng: np.random.Generator, wall: int) -> list[tuple[float, float]]:
    """Floor rectangles, outer polygon and camera waypoints of the chosen layout."""
    width, depth = rng.uniform(3.5, 7.0), rng.uniform(3.5, 6.5)
    if room.layout == "rectangle":
        room.rectangles = [(0, 0, width, depth)]
        cx, cy = width / 2, depth / 2
        rx, ry = max(width / 2 - WALL_CLEARANCE - 0.3, 0.3), max(depth / 2 - WALL_CLEARANCE - 0.3, 0.3)
        angles = np.linspace(0, 2 * np.pi, 8, endpoint=False)
        room.waypoints = [(cx + rx * np.cos(a), cy + ry * np.sin(a)) for a in angles]
        return [(0, 0), (width, 0), (width, depth), (0, depth)]
    if room.layout == "l-shape":
        cut_w, cut_d = width * rng.uniform(0.35, 0.5), depth * rng.uniform(0.35, 0.5)
        room.rectangles = [(0, 0, width, depth - cut_d), (0, depth - cut_d, width - cut_w, depth)]
        low, left = (depth - cut_d) / 2, (width - cut_w) / 2
        room.waypoints = [
            (left, low),
            (width - WALL_CLEARANCE - 0.3, low),
            (left, low + 0.3),
            (left, depth - WALL_CLEARANCE - 0.3),
            (left - 0.3, low),
        ]
        return [
            (0, 0),
            (width, 0),
            (width, depth - cut_d),
            (width - cut_w, depth - cut_d),
            (width - cut_w, depth),
            (0, depth),
        ]
    split = width * rng.uniform(0.4, 0.6)
    total = width + rng.uniform(3.0, 5.0)
    room.rectangles = [(0, 0, total, depth)]
    door_y = rng.uniform(1.0, depth - 1.9)
    for y0, y1 in ((0.0, door_y), (door_y + 0.9, depth)):
        room.add(_box((split, (y0 + y1) / 2, room.height / 2), (0.12, y1 - y0, room.height)), wall)
    room.add(_box((split, door_y + 0.45, (room.height + 2.1) / 2), (0.12, 0.9, room.height - 2.1)), wall)
    door = door_y + 0.45
    room.waypoints = [
        (split / 2, depth / 2),
        (split - 0.6, door + 0.15),
        (split + 0.6, door + 0.15),
        ((split + total) / 2, depth / 2),
        (split + 0.6, door - 0.15),
        (split - 0.6, door - 0.15),
    ]
    return [(0, 0), (total, 0), (total, depth), (0, depth)]


def _furniture(kind: str, x: float, y: float, yaw: float, rng: np.random.Generator) -> list[trimesh.Trimesh]:
    """Boxes making up one piece of furniture standing at (x, y), in its local frame."""
    parts = []
    if kind == "table":
        w, d, h = rng.uniform(0.8, 1.8), rng.uniform(0.6, 1.0), rng.uniform(0.7, 0.78)
        parts.append(((0, 0, h - 0.02), (w, d, 0.04)))
        parts += [
            ((sx * (w / 2 - 0.05), sy * (d / 2 - 0.05), (h - 0.04) / 2), (0.05, 0.05, h - 0.04))
            for sx in (-1, 1)
            for sy in (-1, 1)
        ]
    elif kind == "chair":
        s, h = rng.uniform(0.4, 0.5), rng.uniform(0.42, 0.48)
        parts.append(((0, 0, h), (s, s, 0.04)))
        parts += [
            ((sx * (s / 2 - 0.03), sy * (s / 2 - 0.03), h / 2), (0.035, 0.035, h)) for sx in (-1, 1) for sy in (-1, 1)
        ]
        parts.append(((0, s / 2 - 0.02, h + 0.25), (s, 0.04, 0.5)))
    elif kind == "bed":
        w, d = rng.uniform(1.0, 1.8), rng.uniform(1.9, 2.1)
        parts += [
            ((0, 0, 0.2), (w, d, 0.4)),
            ((0, 0.05, 0.48), (w - 0.05, d - 0.15, 0.16)),
            ((0, d / 2, 0.55), (w, 0.06, 1.1)),
        ]
    elif kind == "sofa":
        w, d = rng.uniform(1.5, 2.4), rng.uniform(0.8, 1.0)
        parts += [
            ((0, 0, 0.22), (w, d, 0.44)),
            ((0, d / 2 - 0.1, 0.6), (w, 0.2, 0.75)),
            ((-w / 2 + 0.1, 0, 0.4), (0.2, d, 0.4)),
            ((w / 2 - 0.1, 0, 0.4), (0.2, d, 0.4)),
        ]
    elif kind == "shelf":
        w, d, h = rng.uniform(0.6, 1.4), rng.uniform(0.3, 0.45), rng.uniform(1.2, 2.2)
        parts += [((sx * w / 2, 0, h / 2), (0.03, d, h)) for sx in (-1, 1)]
        parts.append(((0, d / 2, h / 2), (w, 0.02, h)))
        boards = int(rng.integers(3, 6))
        parts += [((0, 0, 0.0125 + (h - 0.025) * i / boards), (w, d, 0.025)) for i in range(boards + 1)]
    else:
        w, d, h = rng.uniform(0.5, 1.5), rng.uniform(0.4, 0.6), rng.uniform(0.6, 1.4)
        parts += [((0, 0, h / 2), (w, d, h)), ((0, -d / 2 - 0.01, h * 0.8), (0.3, 0.02, 0.03))]
    rotation = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    meshes = []
    for (px, py, pz), size in parts:
        wx, wy = rotation @ np.array([px, py]) + [x, y]
        meshes.append(_box((wx, wy, pz), size, yaw))
    return meshes


def _inside(rectangles, x: float, y: float, margin: float) -> bool:
    return any(x0 + margin <= x <= x1 - margin and y0 + margin <= y <= y1 - margin for x0, y0, x1, y1 in rectangles)


def _near_path(room: Room, x: float, y: float, distance: float) -> bool:
    points = np.array(room.waypoints + room.waypoints[:1])
    for a, b in zip(points[:-1], points[1:], strict=True):
        t = np.clip(np.dot([x, y] - a, b - a) / max(np.dot(b - a, b - a), 1e-9), 0, 1)
        if np.linalg.norm(a + t * (b - a) - [x, y]) < distance:
            return True
    return False


def _place_furniture(room: Room, rng: np.random.Generator, kinds: tuple[str, ...]) -> None:
    """Tall pieces stand against the walls, off the camera path; tables and chairs, lower
    than the camera, may stand anywhere."""
    placed: list[tuple[float, float, float]] = []
    area = sum((x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in room.rectangles)
    wanted = int(rng.integers(4, 8) + area // 8)
    for _ in range(wanted * 20):
        if len(placed) >= wanted:
            break
        kind = ("table", "chair", "bed", "sofa", "shelf", "cabinet")[rng.integers(6)]
        x0, y0, x1, y1 = room.rectangles[rng.integers(len(room.rectangles))]
        x, y = rng.uniform(x0, x1), rng.uniform(y0, y1)
        radius = 1.1 if kind in ("bed", "sofa") else 0.6
        if not _inside(room.rectangles, x, y, radius * 0.7):
            continue
        tall = kind not in ("table", "chair")
        if tall and _near_path(room, x, y, radius + 0.5):
            continue
        if any(np.hypot(x - px, y - py) < radius + pr for px, py, pr in placed):
            continue
        yaw = rng.choice([0, np.pi / 2, np.pi, 3 * np.pi / 2]) + rng.normal(0, 0.15)
        material = room.material(random_material(rng, kinds))
        for mesh in _furniture(kind, x, y, yaw, rng):
            room.add(mesh, material)
        placed.append((x, y, radius))


def generate_room(seed: int, layout: str | None = None, variant: str = "textured") -> Room:
    """A seeded room: layout, wall/floor/ceiling materials and furniture."""
    rng = np.random.default_rng(seed)
    if variant not in VARIANTS:
        raise ValueError(f"unknown room variant {variant!r}; choose one of {', '.join(VARIANTS)}")
    layout = layout or LAYOUTS[rng.integers(len(LAYOUTS))]
    if layout not in LAYOUTS:
        raise ValueError(f"unknown room layout {layout!r}; choose one of {', '.join(LAYOUTS)}")
    room = Room(height=float(rng.uniform(2.5, 3.0)), layout=layout, variant=variant)
    if variant in ("textureless", "plain-walls"):
        surface = [room.material(Material(flat(rng), 1.0, "flat")) for _ in range(3)]
        kinds = ("plaster",) if variant == "textureless" else ("wood", "tiles", "noise")
    elif variant == "repeated":
        pattern = room.material(Material(checker(rng), float(rng.uniform(0.3, 0.8)), "checker"))
        surface, kinds = [pattern] * 3, ("tiles",)
    else:
        surface = [
            room.material(random_material(rng, WALL_KINDS, photo_share=0.6, tile_m=WALL_TILE_M)),
            room.material(random_material(rng, ("wood", "tiles"), photo_share=0.5, tile_m=(0.8, 2.0))),
            room.material(random_material(rng, ("plaster",), photo_share=0.2, tile_m=(1.5, 4.0))),
        ]
        kinds = ("wood", "tiles", "plaster", "noise")
    wall, floor, ceiling = surface
    polygon = _layout(room, rng, wall)
    walls = [wall]
    if variant in ("textured", "unique"):
        # One material per wall: a texture shared by every wall repeats the same patches
        # all around the room, which no scene coordinate regressor can tell apart.
        walls += [room.material(random_material(rng, WALL_KINDS, 0.6, WALL_TILE_M)) for _ in polygon[1:]]
    _walls(room, polygon, walls)
    if variant in ("textured", "unique", "plain-walls"):
        _pictures(room, polygon, rng)
    _floor_and_ceiling(room, floor, ceiling)
    _place_furniture(room, rng, kinds)
    if variant == "unique":
        _unrepeat_textures(room, rng)
    return room


def _unrepeat_textures(room: Room, rng: np.random.Generator) -> None:
    """Each material whose surfaces span more than one tile of its texture made to span them once.
    The renderer repeats a texture every `tile_m` metres of world coordinates, and each repeat is a
    second place where a patch truly belongs: a block of views of the textured room that face a
    wall with a 2.47 m period was reconstructed 2.45 m off (docs/results.md)."""
    mesh, face_material = room.mesh()
    for index, material in enumerate(room.materials):
        corners = mesh.vertices[mesh.faces[face_material == index]].reshape(-1, 3)
        span_m = float(np.ptp(corners, axis=0).max()) + 0.01 if len(corners) else 0.0
        if span_m > material.tile_m:
            room.materials[index] = unrepeated(material, span_m, rng)
