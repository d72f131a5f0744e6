"""An ensemble's gate: which of its heads a query runs, chosen by its nearest mapping images.

Each head of an ensemble maps one k-means cluster of the mapping cameras. A query that head
has not seen gets few inliers from it and runs RANSAC to its iteration cap, so running every
head costs about one head's time per head. The mapping images whose global descriptors are
nearest the query's see what it sees, and their heads are the ones that can place it: each
of the nearest images votes for its own head, and only the heads with the most votes run.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import torch

from scrpriors.global_features.descriptor import GlobalDescriptor


def vote(similarity_f: torch.Tensor, head_f: torch.Tensor, heads: int, neighbours: int) -> list[int]:
    """At most `heads` heads, most votes first, of the `neighbours` mapping images most
    similar to the query (`similarity_f`, one per image), each voting for its head `head_f`;
    on a tie, the head of the more similar image comes first."""
    nearest = torch.topk(similarity_f, min(neighbours, len(similarity_f))).indices
    # Counter keeps the order of first votes, nearest image first, and most_common keeps it on ties.
    return [head for head, _ in Counter(head_f[nearest].tolist()).most_common(heads)]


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

    def choose(self, features_1chw: torch.Tensor, heads: int, neighbours: int) -> list[int]:
        """The heads a query with (1, 512, h, w) encoder features runs, as `vote` chooses them."""
        query_d = self.descriptor.from_features(features_1chw)[0].cpu()
        return vote(self.rows_fd.float() @ query_d, self.head_f, heads, neighbours)

    def state(self) -> dict:
        return {"descriptor": self.descriptor.state(), "rows": self.rows_fd.half(), "heads": self.head_f.long()}

    @classmethod
    def from_state(cls, state: dict) -> HeadGate:
        return cls(GlobalDescriptor.from_state(state["descriptor"]), state["rows"].float(), state["heads"])
