"""The map file: trained heads with everything needed to use them later.

One torch file holding a versioned dict: the heads' weights (fp16, as ACE stores them) and
architecture, the identity of the encoder they were trained on, the scene's mean (or
GLACE's cluster centres) and the heads' other buffers (fp32: an fp16 mean moves points by
centimetres 100 m from the origin and overflows beyond 65,504 m, e.g. in UTM coordinates),
the image normalisation, the mapping config, a GLACE map's global descriptor, and an
ensemble's cluster centres and gate. Version 1 maps (one head), version 2 maps (an
ensemble without a gate: every head runs), a plain ACE head state dict, and maps written
with an fp16 mean load as well.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from scrpriors.atomic import write_atomically
from scrpriors.global_features.descriptor import GlobalDescriptor
from scrpriors.localize.head_gate import HeadGate
from scrpriors.nets.encoder import EncoderIdentity
from scrpriors.nets.features_contract import IMAGE_MEAN, IMAGE_STD
from scrpriors.nets.head import Head
from scrpriors.nets.image_input import SHORT_SIDE

FORMAT = "scrpriors-map"
VERSION = 3
"""2: a list of heads (an ensemble), the global descriptor and the cluster centres;
3: an ensemble's gate."""


@dataclass
class SceneMap:
    heads: list[Head]
    """One head, or an ensemble's heads, one per cluster of mapping cameras."""
    encoder: EncoderIdentity | None
    """None for a bare ACE head, whose encoder is not recorded."""
    config: dict
    """The mapping settings used, as a plain dict (empty for a bare ACE head)."""
    short_side: int = SHORT_SIDE
    global_descriptor: GlobalDescriptor | None = None
    """How a GLACE map's images get their global descriptor; None for ACE heads."""
    cluster_centres_k3: np.ndarray | None = None
    """An ensemble's k-means centres of the mapping cameras, one per head; None for one head."""
    gate: HeadGate | None = None
    """An ensemble's mapping images' descriptors and heads, which choose the heads a query
    runs; None for one head and for ensembles mapped before format 3 (every head runs)."""


def _stored_state(head: Head) -> dict[str, torch.Tensor]:
    buffers = {name for name, _ in head.named_buffers()}
    return {
        name: value.detach().cpu().float() if name in buffers else value.detach().cpu().half()
        for name, value in head.state_dict().items()
    }


def save_map(
    path: Path,
    heads: list[Head],
    encoder: EncoderIdentity,
    config: dict,
    short_side: int = SHORT_SIDE,
    global_descriptor: GlobalDescriptor | None = None,
    cluster_centres_k3: np.ndarray | None = None,
    gate: HeadGate | None = None,
) -> Path:
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "heads": [_stored_state(head) for head in heads],
        "encoder": asdict(encoder),
        "image": {"mean": IMAGE_MEAN, "std": IMAGE_STD, "short_side": short_side, "gray": True},
        "config": config,
        "global": None if global_descriptor is None else global_descriptor.state(),
        "clusters": None if cluster_centres_k3 is None else torch.from_numpy(np.asarray(cluster_centres_k3)).double(),
        "gate": None if gate is None else gate.state(),
    }
    return write_atomically(path, lambda tmp: torch.save(payload, tmp))


def _finite(state: dict) -> bool:
    return all(torch.isfinite(v).all() for v in state.values() if isinstance(v, torch.Tensor) and v.is_floating_point())


def load_map(path: Path) -> SceneMap:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: map file not found; create one with `scrpriors map`")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:
        raise ValueError(f"{path}: not a scrpriors map or ACE head ({error})") from error
    if not isinstance(payload, dict):
        raise ValueError(f"{path}: not a scrpriors map or ACE head state dict")
    if payload.get("format") == FORMAT:
        if payload["version"] > VERSION:
            raise ValueError(f"{path}: map format version {payload['version']} is newer than this scrpriors")
        head_states = payload["heads"] if "heads" in payload else [payload["head"]]
    else:
        head_states = [payload]
    if not all(_finite(state) for state in head_states):
        raise ValueError(f"{path}: the head's weights hold NaN or inf (from a training run that diverged); map again")
    if payload.get("format") == FORMAT:
        descriptor, clusters, gate = payload.get("global"), payload.get("clusters"), payload.get("gate")
        return SceneMap(
            [Head.from_state_dict(state) for state in head_states],
            EncoderIdentity(**payload["encoder"]),
            payload["config"],
            payload["image"]["short_side"],
            None if descriptor is None else GlobalDescriptor.from_state(descriptor),
            None if clusters is None else clusters.numpy(),
            None if gate is None else HeadGate.from_state(gate),
        )
    if "fc3.weight" in payload:
        return SceneMap([Head.from_state_dict(payload)], None, {})
    raise ValueError(f"{path}: not a scrpriors map or ACE head state dict")
