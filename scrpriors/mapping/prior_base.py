"""The interface every prior of the loss implements (mapping/priors.py builds them by name)."""

from __future__ import annotations

import torch

from scrpriors.mapping.batch import ScrBatch


class Prior:
    """Base of all priors: `weight * loss(batch)`; claims no samples."""

    needs_depth = False
    needs_network_depth = False

    def __init__(self, weight: float) -> None:
        self.weight = weight

    def loss(self, batch: ScrBatch) -> torch.Tensor:
        raise NotImplementedError

    def claimed_b(self, batch: ScrBatch) -> torch.Tensor | None:
        """Samples this prior supervises exclusively, or None."""
        return None

    def __call__(self, batch: ScrBatch) -> torch.Tensor:
        return self.weight * self.loss(batch)
