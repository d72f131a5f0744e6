"""The depth network as a file and as a predictor, run on the image resized to INPUT_HEIGHT
whatever resolution mapping uses. Two kinds: a depth decoder on a shipped encoder's features
(frozen), or a network that sees the image itself (`ImageDepthNet`).

A depth network file holds the network's fp16 weights, its kind and width, and for a decoder
the digest of the encoder it was trained on; a decoder runs on the shipped encoder (of any
generation) with that digest, and is refused where none has it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from scrpriors.atomic import write_atomically
from scrpriors.geometry import Intrinsics
from scrpriors.nets.depth_decoder import DepthDecoder, metric_depth_and_scale
from scrpriors.nets.encoder import SHIPPED, EncoderIdentity, for_inference, load_recorded_encoder
from scrpriors.nets.features_contract import OUTPUT_STRIDE
from scrpriors.nets.image_depth_net import ImageDepthNet
from scrpriors.nets.image_input import crop_to_stride, normalise, resize_to_short_side, to_gray
from scrpriors.runtime import inference_context

INPUT_WIDTH, INPUT_HEIGHT = 320, 240
"""The network's training image size; at prediction the shorter side is resized to INPUT_HEIGHT."""
FILE_FORMAT = 3
READABLE_FORMATS = (2, 3)
"""Format 2 files (the shipped network) hold a decoder and no kind."""
SHIPPED_DEPTH = Path(__file__).resolve().parents[1] / "weights" / "depth.pt"
"""The depth network that ships in the package, loaded by the name 'scrpriors'."""
KINDS = {"decoder": DepthDecoder, "image": ImageDepthNet}
"""What a depth network is: a decoder on the frozen encoder's features, or a network on the image."""


def kind_of(network: nn.Module) -> str:
    return next(kind for kind, cls in KINDS.items() if isinstance(network, cls))


def save_depth_network(path: Path, network: DepthDecoder | ImageDepthNet, encoder_sha256: str | None) -> Path:
    """`encoder_sha256`: digest of the encoder a decoder was trained on (None for an image network)."""
    payload = {
        "format": FILE_FORMAT,
        "what": "scrpriors depth network",
        "kind": kind_of(network),
        "weights": {name: tensor.detach().cpu().half() for name, tensor in network.state_dict().items()},
        "width": network.width,
        "encoder_sha256": encoder_sha256,
    }
    return write_atomically(path, lambda tmp: torch.save(payload, tmp))


def _read_network(path: Path) -> tuple[DepthDecoder | ImageDepthNet, str | None]:
    """The network in `path` and, for a decoder, the digest of its encoder; a clear error naming the file otherwise."""
    expected = "expected a depth network written by `scrpriors train-depth-network` (OUT/depth.pt)"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: depth network not found; pass 'scrpriors' (the shipped one) or {expected}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:
        raise ValueError(f"{path}: not a torch file ({type(error).__name__}); {expected}") from error
    if not isinstance(payload, dict) or payload.get("what") != "scrpriors depth network":
        raise ValueError(f"{path}: not a depth network (an encoder or a map?); {expected}")
    if payload.get("format") not in READABLE_FORMATS:
        raise ValueError(f"{path}: depth network format {payload.get('format')}, this version reads "
                         f"{', '.join(map(str, READABLE_FORMATS))}")
    kind = payload.get("kind", "decoder")
    if kind not in KINDS:
        raise ValueError(f"{path}: depth network of unknown kind {kind!r}; this version reads {', '.join(KINDS)}")
    network = KINDS[kind](int(payload["width"]))
    weights = payload["weights"] if "weights" in payload else payload["decoder"]
    network.load_state_dict({name: tensor.float() for name, tensor in weights.items()})
    return network.eval(), payload["encoder_sha256"]


@dataclass(frozen=True)
class DepthPrediction:
    depth_hw: np.ndarray
    """(H, W) float32 metric depth at the original image's pixels."""
    scale_hw: np.ndarray
    """(H, W) float32 Laplace scale b of that depth, metres."""


class DepthNetwork:
    """Predicts metric depth and its uncertainty for an RGB image of known intrinsics."""

    file_stamp: list | None
    """[path, size, modification time] of the file it was read from, for resume fingerprints."""

    def __init__(self, network: DepthDecoder | ImageDepthNet, encoder: nn.Module | None, device: torch.device,
                 file_stamp: list | None = None) -> None:
        """`encoder`: the frozen encoder a decoder reads (None for an image network)."""
        self.device = device
        self.file_stamp = file_stamp
        self.encoder = None if encoder is None else for_inference(encoder, device)
        self.network = network.to(device).eval()

    def predict_grid(self, rgb_hw3: np.ndarray, intrinsics: Intrinsics) -> tuple[torch.Tensor, torch.Tensor, float]:
        """(h, w) depth and scale at the network's stride-8 cells, and the input's resize factor."""
        gray, resized = resize_to_short_side(to_gray(rgb_hw3), intrinsics, INPUT_HEIGHT)
        gray = crop_to_stride(gray)
        focal = torch.tensor([resized.fx], device=self.device)
        image = normalise(gray).to(self.device, memory_format=torch.channels_last)
        with inference_context(self.device):
            inputs = image if self.encoder is None else self.encoder(image)
            output = self.network(inputs.float(), focal)
        depth, _, scale = metric_depth_and_scale(output.float(), focal)
        return depth[0], scale[0], resized.fx / intrinsics.fx

    def predict(self, rgb_hw3: np.ndarray, intrinsics: Intrinsics) -> DepthPrediction:
        """Depth and scale at every pixel of the image, interpolated between the cells."""
        depth_hw, scale_hw, factor = self.predict_grid(rgb_hw3, intrinsics)
        height, width = rgb_hw3.shape[:2]
        rows, cols = depth_hw.shape
        # Original pixel p lies at input pixel (p + 0.5) * factor - 0.5; cell j at input pixel 8j + 4.
        u = ((np.arange(width) + 0.5) * factor - 0.5 - OUTPUT_STRIDE // 2) / OUTPUT_STRIDE
        v = ((np.arange(height) + 0.5) * factor - 0.5 - OUTPUT_STRIDE // 2) / OUTPUT_STRIDE
        grid_u = torch.from_numpy(u / max(cols - 1, 1) * 2 - 1).float()
        grid_v = torch.from_numpy(v / max(rows - 1, 1) * 2 - 1).float()
        grid = torch.stack(torch.meshgrid(grid_v, grid_u, indexing="ij")[::-1], dim=2)[None].to(self.device)
        maps = torch.stack([depth_hw, scale_hw])[None]
        sampled = F.grid_sample(maps, grid, mode="bilinear", padding_mode="border", align_corners=True)[0]
        depth, scale = sampled.cpu().numpy().astype(np.float32)
        return DepthPrediction(depth, scale)


def predicted_maps(network: DepthNetwork, rgb_hw3: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """(H, W, 2) float16 depth and Laplace scale, compact enough to keep for every image."""
    prediction = network.predict(rgb_hw3, intrinsics)
    return np.stack([prediction.depth_hw, prediction.scale_hw], axis=2).astype(np.float16)


def append_network_maps(depth: np.ndarray | None, network_hw2: np.ndarray | None) -> np.ndarray | None:
    """Depth maps (H, W) or (H, W, C) with the network's two maps appended as the last
    channels (resized to them by nearest neighbour), so that augmentation warps all alike."""
    if network_hw2 is None:
        return depth
    maps = network_hw2.astype(np.float32)
    if depth is None:
        return maps
    depth = depth[:, :, None] if depth.ndim == 2 else depth
    if depth.shape[:2] != maps.shape[:2]:
        maps = cv2.resize(maps, depth.shape[1::-1], interpolation=cv2.INTER_NEAREST)
    return np.concatenate([depth, maps], axis=2)


def depth_network_file(source: str | Path) -> Path:
    """The file `source` reads: the shipped network's for 'scrpriors', else the path it is."""
    return SHIPPED_DEPTH if str(source) == SHIPPED else Path(source)


def load_depth_network(source: str | Path, device: torch.device) -> DepthNetwork:
    """The depth network `source` ('scrpriors' for the shipped one, or a file); a decoder runs on
    the shipped encoder it was trained on (whichever encoder a map uses), and is refused when no
    shipped encoder has the weights it records."""
    path = depth_network_file(source)
    network, trained_on = _read_network(path)
    encoder = None
    if isinstance(network, DepthDecoder):
        try:
            encoder = load_recorded_encoder(EncoderIdentity(SHIPPED, str(trained_on)))
        except ValueError as error:
            raise ValueError(
                f"{path}: this depth network was trained on other encoder weights (digest {str(trained_on)[:12]}) "
                "than any shipped encoder; train one for these weights with `scrpriors train-depth-network`"
            ) from error
    stat = path.stat()
    return DepthNetwork(network, encoder, device, [str(path), stat.st_size, stat.st_mtime_ns])
