"""The two training signals: a dense descriptor loss between views of one surface, and
the scene-coordinate loss of a room's regression head (ACE's encoder recipe)."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from scrpriors.nets.features_contract import OUTPUT_STRIDE
from scrpriors.nets.head import Head
from scrpriors.nets.image_input import feature_pixels


def _sample_at_pixels(features_chw: torch.Tensor, pixels_n2: torch.Tensor) -> torch.Tensor:
    """(N, C) features interpolated at image pixels; cell (i, j) sits at pixel (8j + 4, 8i + 4)."""
    _, rows, cols = features_chw.shape
    cell = (pixels_n2 - OUTPUT_STRIDE // 2) / OUTPUT_STRIDE
    grid = torch.stack([cell[:, 0] / (cols - 1), cell[:, 1] / (rows - 1)], 1) * 2 - 1
    # Matches within 4 px of the border lie outside the cell centres: clamp, not zeros.
    sampled = F.grid_sample(features_chw[None], grid[None, :, None], align_corners=True, padding_mode="border")
    return sampled[0, :, :, 0].T


def _cell_distances(features_chw: torch.Tensor, pixels_n2: torch.Tensor) -> torch.Tensor:
    """(N, h * w) pixel distance from each target pixel to every cell of the map."""
    _, rows, cols = features_chw.shape
    centres = torch.from_numpy(feature_pixels(rows * OUTPUT_STRIDE, cols * OUTPUT_STRIDE))
    return torch.cdist(pixels_n2, centres.to(pixels_n2))


def descriptor_loss(
    features_a_chw: torch.Tensor,
    features_b_chw: torch.Tensor,
    cells_a_n: torch.Tensor,
    pixels_b_n2: torch.Tensor,
    temperature: float,
    negative_radius_px: float,
) -> torch.Tensor:
    """InfoNCE: each anchor cell of A must be more similar (cosine) to B's feature at its
    true match than to every cell of B farther than `negative_radius_px` from it."""
    anchors = F.normalize(features_a_chw.flatten(1).T[cells_a_n], dim=1)
    positives = F.normalize(_sample_at_pixels(features_b_chw, pixels_b_n2), dim=1)
    candidates = F.normalize(features_b_chw.flatten(1).T, dim=1)
    negatives = (anchors @ candidates.T).masked_fill(
        _cell_distances(features_b_chw, pixels_b_n2) < negative_radius_px, float("-inf")
    )
    logits = torch.cat([(anchors * positives).sum(1, keepdim=True), negatives], 1) / temperature
    return F.cross_entropy(logits, torch.zeros(len(logits), dtype=torch.long, device=logits.device))


def match_precision(
    features_a_chw: torch.Tensor,
    features_b_chw: torch.Tensor,
    cells_a_n: torch.Tensor,
    pixels_b_n2: torch.Tensor,
    tolerance_px: float = OUTPUT_STRIDE,
) -> torch.Tensor:
    """Share of anchors whose most similar cell of B lies within `tolerance_px` (default one
    cell, 8 px) of the match."""
    anchors = F.normalize(features_a_chw.flatten(1).T[cells_a_n], dim=1)
    candidates = F.normalize(features_b_chw.flatten(1).T, dim=1)
    nearest = (anchors @ candidates.T).argmax(1)
    distance = _cell_distances(features_b_chw, pixels_b_n2).gather(1, nearest[:, None])[:, 0]
    return (distance <= tolerance_px).float().mean()


def coordinate_loss(head: Head, features_chw: torch.Tensor, coords_n3: torch.Tensor) -> torch.Tensor:
    """Mean Euclidean error (metres) of the head's scene coordinates on cells with depth."""
    valid = torch.isfinite(coords_n3).all(1)
    predicted = head(features_chw.flatten(1).T[valid])
    return (predicted.float() - coords_n3[valid]).norm(dim=1).mean()
