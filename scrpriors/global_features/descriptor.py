"""What a GLACE map records about its global descriptors, and how a query gets its own."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import torch

from scrpriors.global_features.features_file import read_features_file
from scrpriors.global_features.pooled import PcaProjection, pool

POOLED = "pooled"
FILE = "file"


@dataclass
class GlobalDescriptor:
    """`pooled`: computed from the encoder's own features of each image; `file`: read from
    a features.npy beside each split (mapping and queries alike)."""

    source: str
    dimensions: int
    projection: PcaProjection | None = None
    """The pooled descriptor's PCA, fitted on the mapping images; None for a file."""

    def from_features(self, features_bchw: torch.Tensor) -> torch.Tensor:
        """(B, D) descriptors of images from their (B, 512, h, w) encoder features."""
        if self.source != POOLED:
            raise ValueError("this map's global descriptors come from a features.npy; pass --global-features FILE")
        return self.projection(pool(features_bchw))

    def read_file(self, path: Path | None, frame_names: Sequence[str]) -> torch.Tensor:
        """(frames, D) descriptors of a split's frames, named in order, from its features.npy."""
        if path is None:
            raise ValueError(
                "this GLACE map was trained on global features from a file; pass the queries' features.npy "
                "with --global-features"
            )
        return torch.from_numpy(read_features_file(Path(path), frame_names, self.dimensions))

    def state(self) -> dict:
        projection = None if self.projection is None else [self.projection.mean_c, self.projection.projection_cd]
        return {"source": self.source, "dimensions": self.dimensions, "projection": projection}

    @classmethod
    def from_state(cls, state: dict) -> GlobalDescriptor:
        projection = state.get("projection")
        return cls(state["source"], state["dimensions"], None if projection is None else PcaProjection(*projection))
