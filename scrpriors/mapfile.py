"""The map file: a trained head with everything needed to use it later.

One torch file holding a versioned dict: head weights (fp16, as ACE stores them) and
architecture, the identity of the encoder the head was trained on, the scene's mean and
the head's other buffers (fp32: an fp16 mean moves points by centimetres 100 m from the
origin and overflows beyond 65,504 m, e.g. in UTM coordinates), the image normalisation
and the mapping config. A plain ACE head state dict, and maps written with an fp16 mean,
load as well.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from scrpriors.atomic import write_atomically
from scrpriors.nets.encoder import IMAGE_MEAN, IMAGE_STD, EncoderIdentity
from scrpriors.nets.head import Head
from scrpriors.nets.image_input import SHORT_SIDE

FORMAT = "scrpriors-map"
VERSION = 1


@dataclass
class SceneMap:
    head: Head
    encoder: EncoderIdentity | None
    """None for a bare ACE head, whose encoder is not recorded."""
    config: dict
    """The mapping settings used, as a plain dict (empty for a bare ACE head)."""
    short_side: int = SHORT_SIDE


def _stored_state(head: Head) -> dict[str, torch.Tensor]:
    buffers = {name for name, _ in head.named_buffers()}
    return {
        name: value.detach().cpu().float() if name in buffers else value.detach().cpu().half()
        for name, value in head.state_dict().items()
    }


def save_map(path: Path, head: Head, encoder: EncoderIdentity, config: dict, short_side: int = SHORT_SIDE) -> Path:
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "head": _stored_state(head),
        "encoder": asdict(encoder),
        "image": {"mean": IMAGE_MEAN, "std": IMAGE_STD, "short_side": short_side, "gray": True},
        "config": config,
    }
    return write_atomically(path, lambda tmp: torch.save(payload, tmp))


def load_map(path: Path) -> SceneMap:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: map file not found; create one with `scrpriors map`")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:
        raise ValueError(f"{path}: not a scrpriors map or ACE head ({error})") from error
    head_state = payload.get("head", payload) if isinstance(payload, dict) else None
    if isinstance(head_state, dict) and not all(
        torch.isfinite(v).all() for v in head_state.values() if isinstance(v, torch.Tensor) and v.is_floating_point()
    ):
        raise ValueError(f"{path}: the head's weights hold NaN or inf (from a training run that diverged); map again")
    if isinstance(payload, dict) and payload.get("format") == FORMAT:
        if payload["version"] > VERSION:
            raise ValueError(f"{path}: map format version {payload['version']} is newer than this scrpriors")
        return SceneMap(
            Head.from_state_dict(payload["head"]),
            EncoderIdentity(**payload["encoder"]),
            payload["config"],
            payload["image"]["short_side"],
        )
    if isinstance(payload, dict) and "fc3.weight" in payload:
        return SceneMap(Head.from_state_dict(payload), None, {})
    raise ValueError(f"{path}: not a scrpriors map or ACE head state dict")
