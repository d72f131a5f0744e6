"""Hand-held-scan-like camera paths through a room's free floor area."""

from __future__ import annotations

import numpy as np

from scrpriors.data.synthetic.rooms import Room


def _smooth_noise(rng: np.random.Generator, count: int, knots: int) -> np.ndarray:
    """(count,) smooth random signal with zero mean and unit scale, periodic."""
    values = rng.normal(size=knots)
    t = np.linspace(0, knots, count, endpoint=False)
    i = np.floor(t).astype(int)
    f = t - i
    f = f * f * (3 - 2 * f)
    return values[i % knots] * (1 - f) + values[(i + 1) % knots] * f


def _loop(waypoints: list[tuple[float, float]], count: int) -> np.ndarray:
    """(count, 2) points along the closed Catmull-Rom spline through the waypoints."""
    p = np.array(waypoints, dtype=np.float64)
    n = len(p)
    s = np.linspace(0, n, count, endpoint=False)
    i = np.floor(s).astype(int)
    t = (s - i)[:, None]
    p0, p1, p2, p3 = p[(i - 1) % n], p[i % n], p[(i + 1) % n], p[(i + 2) % n]
    return 0.5 * (
        2 * p1 + (-p0 + p2) * t + (2 * p0 - 5 * p1 + 4 * p2 - p3) * t**2 + (-p0 + 3 * p1 - 3 * p2 + p3) * t**3
    )


def look_at_pose(position: np.ndarray, yaw: float, pitch: float, roll: float) -> np.ndarray:
    """Camera-to-world (OpenCV axes) at `position`, looking along yaw / pitch, z up."""
    forward = np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)])
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    c, s = np.cos(roll), np.sin(roll)
    right, down = c * right + s * down, -s * right + c * down
    pose = np.eye(4)
    pose[:3, :3] = np.stack([right, down, forward], axis=1)
    pose[:3, 3] = position
    return pose


GAZES = ("around", "inward")


def camera_path(room: Room, count: int, rng: np.random.Generator, gaze: str = "around") -> list[np.ndarray]:
    """`count` camera-to-world poses along one loop through the room: height 1.1-1.8 m,
    slightly down. Gaze 'around' sweeps the yaw about the direction of travel (walls are
    often seen from close by); 'inward' sweeps it about the direction to the middle of the
    floor, so each frame sees across the room, as in a scan of a room from its edges."""
    if gaze not in GAZES:
        raise ValueError(f"unknown gaze {gaze!r}; choose one of {', '.join(GAZES)}")
    if count == 0:
        return []
    xy = _loop(room.waypoints, count) + 0.25 * np.stack([_smooth_noise(rng, count, 6) for _ in range(2)], 1)
    height = 1.45 + 0.2 * np.clip(_smooth_noise(rng, count, 5), -1.7, 1.7)
    if gaze == "around":
        heading = np.arctan2(*np.gradient(xy, axis=0)[:, ::-1].T)
        amplitude = np.radians(70)
    else:
        floor = np.array(room.rectangles, dtype=np.float64)
        middle = (floor[:, :2].min(0) + floor[:, 2:].max(0)) / 2
        heading = np.arctan2(*(middle - xy)[:, ::-1].T)
        amplitude = np.radians(50)
    sweep = amplitude * np.sin(np.linspace(0, 2 * np.pi * rng.uniform(2, 4), count) + rng.uniform(0, 6.3))
    yaw = np.unwrap(heading) + sweep + 0.2 * _smooth_noise(rng, count, 9)
    pitch = np.radians(-12) + np.radians(8) * _smooth_noise(rng, count, 7)
    roll = np.radians(3) * _smooth_noise(rng, count, 8)
    return [
        look_at_pose(np.array([x, y, z]), a, p, r)
        for (x, y), z, a, p, r in zip(xy, height, yaw, pitch, roll, strict=True)
    ]
