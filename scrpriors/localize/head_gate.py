"""An ensemble's gate: which of its heads a query runs, chosen by its nearest mapping images.

Each head of an ensemble maps one k-means cluster of the mapping cameras. A query that head
has not seen gets few inliers from it and runs RANSAC to its iteration cap, so running every
head costs about one head's time per head. The mapping images whose global descriptors are
nearest the query's see what it sees, and their heads are the ones that can place it: each
head is ranked by its mapping image nearest the query, and the first few run. A query at a
cluster border needs the neighbouring cluster's head as well; a vote among the few nearest
images, the gate before this one, nearly always chose one head and lost those queries
(docs/results.md, "The gate by nearest clusters").
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from scrpriors.global_features.descriptor import GlobalDescriptor


def nearest_heads(similarity_f: torch.Tensor, head_f: torch.Tensor, heads: int) -> list[int]:
    """The `heads` heads whose nearest mapping image is nearest the query, nearest first:
    `similarity_f` the query's similarity to each mapping image, `head_f` each image's head.
    The same as taking the heads of the query's nearest images in turn, each head once."""
    best_h = torch.full((int(head_f.max()) + 1,), -torch.inf).scatter_reduce(
        0, head_f, similarity_f.float(), "amax"
    )
    ranked = torch.argsort(best_h, descending=True, stable=True)[:heads]
    return [int(head) for head in ranked if torch.isfinite(best_h[head])]


@dataclass
class HeadGate:
    """What an ensemble map records to choose its heads: each mapping image's global
    descriptor and the head its camera's cluster trained."""

    descriptor: GlobalDescriptor
    """The pooled descriptor with the mapping images' PCA: a query computes its own from the
    encoder features it has already."""
    rows_fd: torch.Tensor
    """(F, D) L2-normalised descriptors of the F mapping images (fp16 in the map file)."""
    head_f: torch.Tensor
    """(F,) the head of each mapping image."""

    def similarity(self, features_1chw: torch.Tensor) -> torch.Tensor:
        """(F,) cosine similarity of a query with (1, 512, h, w) encoder features to each mapping image."""
        return self.rows_fd.float() @ self.descriptor.from_features(features_1chw)[0].cpu()

    def choose(self, features_1chw: torch.Tensor, heads: int) -> list[int]:
        """The heads a query with these encoder features runs, as `nearest_heads` chooses them."""
        return nearest_heads(self.similarity(features_1chw), self.head_f, heads)

    def state(self) -> dict:
        return {"descriptor": self.descriptor.state(), "rows": self.rows_fd.half(), "heads": self.head_f.long()}

    @classmethod
    def from_state(cls, state: dict) -> HeadGate:
        return cls(GlobalDescriptor.from_state(state["descriptor"]), state["rows"].float(), state["heads"])
