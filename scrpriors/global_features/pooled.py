"""The default global descriptor, which needs no download: our encoder's feature map,
mean-pooled, centred on the mapping images' mean and projected onto their 256 principal
directions (GLACE's width), then L2-normalised. Centring removes what every view of the
scene shares. Whitening the directions as well (`whiten`) did worse on RedKitchen
(benchmarks/retrieval.py): it lifts the noise of the weak directions to the strong ones'."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

DIMENSIONS = 256
"""GLACE's descriptor width (R2Former's)."""
EIGENVALUE_FLOOR = 1e-6


def pool(features_bchw: torch.Tensor) -> torch.Tensor:
    """(B, C, H, W) encoder features -> (B, C) mean over the cells, in fp32."""
    return features_bchw.float().mean((2, 3))


@dataclass
class PcaProjection:
    """Centring and projection fitted on the mapping images' pooled features."""

    mean_c: torch.Tensor
    projection_cd: torch.Tensor

    @property
    def dimensions(self) -> int:
        return self.projection_cd.shape[1]

    def __call__(self, pooled_bc: torch.Tensor) -> torch.Tensor:
        """(B, C) pooled features -> (B, D) L2-normalised descriptors."""
        projected = (pooled_bc.float() - self.mean_c.to(pooled_bc.device)) @ self.projection_cd.to(pooled_bc.device)
        return F.normalize(projected, dim=1)


def fit_pca(pooled_nc: torch.Tensor, dimensions: int = DIMENSIONS, whiten: bool = False) -> PcaProjection:
    """PCA of N images' pooled features (at most N - 1 dimensions carry variance), each
    principal direction scaled to unit variance when `whiten`."""
    pooled_nc = pooled_nc.double()
    mean_c = pooled_nc.mean(0)
    covariance = torch.cov((pooled_nc - mean_c).T)
    eigenvalues, eigenvectors = torch.linalg.eigh(covariance)
    keep = min(dimensions, pooled_nc.shape[0] - 1, pooled_nc.shape[1])
    if keep < 1:
        raise ValueError("the pooled global descriptor's PCA needs at least 2 mapping images")
    order = torch.argsort(eigenvalues, descending=True)[:keep]
    scale = eigenvalues[order].clamp(min=EIGENVALUE_FLOOR).rsqrt() if whiten else torch.ones(keep, dtype=torch.float64)
    return PcaProjection(mean_c.float(), (eigenvectors[:, order] * scale).float())
