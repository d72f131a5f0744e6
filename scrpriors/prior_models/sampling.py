"""`sample-prior`: point clouds drawn from a diffusion prior, as PLY files and a picture."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from scrpriors.atomic import atomic_folder
from scrpriors.eval.figures import point_cloud_gallery
from scrpriors.export.ply import write_ply
from scrpriors.nets.diffusion import POINT_SCALE, Diffusion
from scrpriors.output_paths import check_new_folder
from scrpriors.prior_models.diffusion_model import load_diffusion_model
from scrpriors.runtime import autocast


def sample_prior(prior: str, out: Path, count: int, points: int, seed: int, device: torch.device) -> Path:
    """Write OUT/sample-XX.ply (metres) and OUT/samples.png; returns the picture's path."""
    check_new_folder(out, "the samples")
    loaded = load_diffusion_model(prior)
    model = loaded.model.to(device)
    generator = torch.Generator(device=device).manual_seed(seed)
    with autocast(device):
        drawn = Diffusion().to(device).sample(model, (count, 3, points), generator)
    clouds = [cloud.T.cpu().numpy() / POINT_SCALE for cloud in drawn]
    with atomic_folder(out, "the samples") as folder:
        grey = np.full((points, 3), 160, np.uint8)
        for i, cloud in enumerate(clouds):
            write_ply(folder / f"sample-{i:02d}.ply", cloud.astype(np.float32), grey)
        point_cloud_gallery(folder / "samples.png", clouds, f"{count} samples of the diffusion prior {prior}")
    return out / "samples.png"
