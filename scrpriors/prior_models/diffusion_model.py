"""The diffusion prior's file: PVCNN2 weights (fp16), its width, and how it was made.
Loadable by name ('rooms': the prior shipped in scrpriors/weights/) or by path."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from scrpriors.atomic import write_atomically
from scrpriors.nets.pvcnn import PVCNN2

FORMAT = "scrpriors-diffusion-prior"
WEIGHTS = Path(__file__).resolve().parents[1] / "weights"
SHIPPED = {"rooms": WEIGHTS / "diffusion-rooms.pt"}
"""Names of the shipped priors and their files."""


@dataclass(frozen=True)
class DiffusionModel:
    model: PVCNN2
    record: dict
    """Data, steps, wall time and command that produced the weights."""


def save_diffusion_model(path: Path, model: PVCNN2, record: dict) -> Path:
    state = {k: v.half() if v.is_floating_point() else v for k, v in model.state_dict().items()}
    payload = {"format": FORMAT, "width": model.width, "embed_dim": model.embed_dim, "model": state, "record": record}
    return write_atomically(Path(path), lambda target: torch.save(payload, target))


def diffusion_prior_file(source: str | Path) -> Path:
    """The file `source` reads: a shipped name's, else the path it is."""
    return SHIPPED.get(str(source), Path(source))


def load_diffusion_model(source: str | Path) -> DiffusionModel:
    """A prior by shipped name or file path, in eval mode with fp32 weights."""
    path = diffusion_prior_file(source)
    if not path.is_file():
        names = ", ".join(SHIPPED)
        raise FileNotFoundError(
            f"{path}: diffusion prior not found; pass a file written by train-diffusion-prior or one of: {names}"
        )
    try:
        # weights_only: a downloaded prior file cannot run code when it is read.
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:
        raise ValueError(
            f"{path}: not a scrpriors diffusion prior, or one holding more than weights and plain values "
            f"({type(error).__name__}); train one with train-diffusion-prior"
        ) from error
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ValueError(f"{path}: not a scrpriors diffusion prior (written by train-diffusion-prior)")
    model = PVCNN2(width=payload["width"], embed_dim=payload["embed_dim"])
    model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in payload["model"].items()})
    return DiffusionModel(model.eval(), payload["record"])
