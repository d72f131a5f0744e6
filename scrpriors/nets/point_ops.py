"""Point-cloud operations of PVCNN in plain PyTorch, so they run on CPU and GPU with
nothing to compile. Clouds are (B, 3, N) coordinates with (B, C, N) features."""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F


def voxel_coordinates(coords_b3n: torch.Tensor, resolution: int) -> torch.Tensor:
    """(B, 3, N) continuous voxel coordinates in [0, R - 1]: the cloud centred on its mean
    and scaled so that its farthest point lies half a grid from the centre."""
    centred = coords_b3n - coords_b3n.mean(2, keepdim=True)
    radius = centred.norm(dim=1, keepdim=True).amax(2, keepdim=True)
    normalised = centred / (2.0 * radius + 1e-6) + 0.5
    return (normalised * resolution).clamp(0, resolution - 1)


def average_voxelize(features_bcn: torch.Tensor, voxel_coords_b3n: torch.Tensor, resolution: int) -> torch.Tensor:
    """(B, C, R, R, R) mean feature of the points falling in each voxel (0 where none)."""
    batch, channels, _ = features_bcn.shape
    index = voxel_coords_b3n.round().long()
    flat_bn = (index[:, 0] * resolution + index[:, 1]) * resolution + index[:, 2]
    cells = resolution**3
    sums = features_bcn.new_zeros(batch, channels, cells).scatter_add_(
        2, flat_bn[:, None].expand(-1, channels, -1), features_bcn
    )
    counts = features_bcn.new_zeros(batch, 1, cells).scatter_add_(
        2, flat_bn[:, None], torch.ones_like(flat_bn[:, None], dtype=features_bcn.dtype)
    )
    return (sums / counts.clamp(min=1)).view(batch, channels, resolution, resolution, resolution)


def trilinear_devoxelize(grid_bcrrr: torch.Tensor, voxel_coords_b3n: torch.Tensor) -> torch.Tensor:
    """(B, C, N) grid features interpolated trilinearly at the points' voxel coordinates."""
    resolution = grid_bcrrr.shape[-1]
    # grid_sample's last axis is (x, y, z) = (W, H, D): the grid is indexed [D=0][H=1][W=2].
    normalised = voxel_coords_b3n.flip(1) / (resolution - 1) * 2 - 1
    sampled = F.grid_sample(
        grid_bcrrr, normalised.transpose(1, 2)[:, :, None, None].to(grid_bcrrr.dtype), align_corners=True
    )
    return sampled[:, :, :, 0, 0]


def farthest_point_sample(coords_b3n: torch.Tensor, count: int) -> torch.Tensor:
    """(B, count) indices: starting from point 0, each next point farthest from those chosen."""
    if coords_b3n.device.type == "cpu" and coords_b3n.dtype == torch.float32:
        return _farthest_point_sample_numpy(coords_b3n, count)
    return _farthest_point_sample_torch(coords_b3n, count)


def _farthest_point_sample_torch(coords_b3n: torch.Tensor, count: int) -> torch.Tensor:
    batch, _, points = coords_b3n.shape
    chosen = torch.zeros(batch, count, dtype=torch.long, device=coords_b3n.device)
    nearest_sq = torch.full((batch, points), float("inf"), device=coords_b3n.device)
    rows = torch.arange(batch, device=coords_b3n.device)
    current = torch.zeros(batch, dtype=torch.long, device=coords_b3n.device)
    for i in range(count):
        chosen[:, i] = current
        centre_b31 = coords_b3n[rows, :, current][:, :, None]
        nearest_sq = torch.minimum(nearest_sq, (coords_b3n - centre_b31).square().sum(1))
        current = nearest_sq.argmax(1)
    return chosen


def _farthest_point_sample_numpy(coords_b3n: torch.Tensor, count: int) -> torch.Tensor:
    """The same indices as the torch loop (same float32 arithmetic, same first-maximum
    ties), 3-6x faster on the CPU, where each of the loop's tiny torch ops costs more in
    dispatch than in arithmetic and a score at mapping time runs 1,360 steps."""
    # Mapping passes a transposed (N, 3) view; strided NumPy steps would cost 2x.
    clouds_b3n = np.ascontiguousarray(coords_b3n.detach().numpy())
    chosen = np.zeros((len(clouds_b3n), count), dtype=np.int64)
    for b, cloud_3n in enumerate(clouds_b3n):
        nearest_sq_n = np.full(cloud_3n.shape[1], np.inf, dtype=np.float32)
        offsets_3n = np.empty_like(cloud_3n)
        distance_sq_n = np.empty_like(nearest_sq_n)
        current = 0
        for i in range(count):
            chosen[b, i] = current
            np.subtract(cloud_3n, cloud_3n[:, current : current + 1], out=offsets_3n)
            np.square(offsets_3n, out=offsets_3n)
            np.sum(offsets_3n, axis=0, out=distance_sq_n)
            np.minimum(nearest_sq_n, distance_sq_n, out=nearest_sq_n)
            current = int(nearest_sq_n.argmax())
    return torch.from_numpy(chosen)


def gather_points(values_bcn: torch.Tensor, index_bm: torch.Tensor) -> torch.Tensor:
    """(B, C, M) values at the indices; an index of shape (B, M, K) gives (B, C, M, K)."""
    batch, channels, _ = values_bcn.shape
    flat = index_bm.reshape(batch, 1, -1).expand(-1, channels, -1)
    return values_bcn.gather(2, flat).view(batch, channels, *index_bm.shape[1:])


def _distance_sq(a_b3m: torch.Tensor, b_b3n: torch.Tensor) -> torch.Tensor:
    """(B, M, N) squared distances, computed directly: the matrix-product shortcut leaves
    ~1e-7 where points coincide, which inverse-distance weights blow up."""
    return torch.cdist(
        a_b3m.transpose(1, 2), b_b3n.transpose(1, 2), compute_mode="donot_use_mm_for_euclid_dist"
    ).square()


def ball_query(centres_b3m: torch.Tensor, coords_b3n: torch.Tensor, radius: float, neighbours: int) -> torch.Tensor:
    """(B, M, K) indices of the first K points (in index order) within `radius` of each
    centre, padded with the first one found (the centre itself when it is in the cloud)."""
    points = coords_b3n.shape[2]
    distance_sq = _distance_sq(centres_b3m, coords_b3n)
    # Ranks as float32 (exact below 2^24 points): torch.where is ~3x faster on them than on int64.
    order_n = torch.arange(points, device=coords_b3n.device, dtype=torch.float32)
    ranked = torch.where(distance_sq < radius**2, order_n, float(points))
    first = ranked.topk(min(neighbours, points), dim=2, largest=False).values.sort(dim=2).values.long()
    if first.shape[2] < neighbours:
        first = torch.cat([first, first.new_full((*first.shape[:2], neighbours - first.shape[2]), points)], 2)
    found = first < points
    return torch.where(found, first, first[:, :, :1].clamp(max=points - 1))


def three_nn_interpolate(
    dense_b3n: torch.Tensor, sparse_b3m: torch.Tensor, sparse_features_bcm: torch.Tensor
) -> torch.Tensor:
    """(B, C, N) features of the sparse cloud at the dense points: inverse squared distance
    weights of the 3 nearest sparse points (d^2 clamped to [1e-10, 1e10])."""
    distance_sq = _distance_sq(dense_b3n, sparse_b3m)
    nearest_sq, index_bn3 = distance_sq.topk(min(3, sparse_b3m.shape[2]), dim=2, largest=False)
    weights = 1.0 / nearest_sq.clamp(1e-10, 1e10)
    weights = weights / weights.sum(2, keepdim=True)
    neighbours = gather_points(sparse_features_bcm, index_bn3)
    return (neighbours * weights[:, None].to(neighbours.dtype)).sum(3)
