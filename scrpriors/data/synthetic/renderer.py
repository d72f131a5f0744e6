"""Ray-cast RGB and depth of a room on the CPU (trimesh + Embree), no display needed.

Colour is the surface's texture, looked up by the point's position on the plane of its
dominant normal axis (no UV unwrapping), times view-independent Lambertian shading from
a light under the ceiling, so a 3D point has the same colour from every view.
"""

from __future__ import annotations

import numpy as np
import trimesh

from scrpriors.data.synthetic.rooms import Room
from scrpriors.geometry import Intrinsics, backproject


class Renderer:
    def __init__(self, room: Room) -> None:
        self.mesh, self.face_material = room.mesh()
        self.face_normals = self.mesh.face_normals
        self.materials = room.materials
        self.light = np.array([*np.mean([[r[0], r[1]] for r in room.rectangles], axis=0), room.height - 0.3])
        self.intersector = trimesh.ray.ray_pyembree.RayMeshIntersector(self.mesh)

    def colours(self, points_n3: np.ndarray, faces_n: np.ndarray) -> np.ndarray:
        """(N, 3) float RGB in [0, 1] of surface points on the given faces."""
        normals = self.face_normals[faces_n]
        axis = np.abs(normals).argmax(1)
        plane_axes = np.array([[1, 2], [0, 2], [0, 1]])[axis]
        uv = np.take_along_axis(points_n3, plane_axes, axis=1)
        rgb = np.zeros((len(points_n3), 3), np.float32)
        material_n = self.face_material[faces_n]
        for index in np.unique(material_n):
            rows = material_n == index
            material = self.materials[index]
            size = material.texture.shape[0]
            pixel = np.floor(uv[rows] / material.tile_m * size).astype(np.int64) % size
            rgb[rows] = material.texture[pixel[:, 1], pixel[:, 0]]
        to_light = self.light - points_n3
        to_light /= np.linalg.norm(to_light, axis=1, keepdims=True)
        lambert = np.abs(np.sum(normals * to_light, axis=1))
        return rgb * (0.45 + 0.55 * lambert)[:, None]

    def render(self, cam_to_world: np.ndarray, intrinsics: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
        """(H, W, 3) uint8 RGB and (H, W) float32 depth in metres (0 where nothing is hit)."""
        h, w = intrinsics.height, intrinsics.width
        v, u = np.mgrid[0:h, 0:w]
        rays_cam = backproject(u.ravel(), v.ravel(), np.ones(h * w), intrinsics)
        directions = rays_cam @ cam_to_world[:3, :3].T
        origins = np.broadcast_to(cam_to_world[:3, 3], directions.shape)
        points, ray_index, faces = self.intersector.intersects_location(origins, directions, multiple_hits=False)
        depth = np.zeros(h * w, np.float32)
        depth[ray_index] = (points - cam_to_world[:3, 3]) @ cam_to_world[:3, 2]
        rgb = np.zeros((h * w, 3), np.float32)
        rgb[ray_index] = self.colours(points, faces)
        image = np.clip(np.round(rgb * 255), 0, 255).astype(np.uint8).reshape(h, w, 3)
        return image, depth.reshape(h, w)
