"""The ACE encoder: grayscale image -> 512-channel features at output stride 8.

Parameter names and shapes equal those of ACE's `ace_encoder_pretrained.pt`, so that file
loads unchanged.
"""

from __future__ import annotations

import hashlib
import logging
import re
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from scrpriors.nets.fused_relu import conv_relu
from scrpriors.runtime import autocast_dtype

logger = logging.getLogger(__name__)

SHIPPED = "scrpriors"
"""Name of the encoder weights that ship in the package (scrpriors/weights/encoder.pt)."""
WEIGHTS = Path(__file__).resolve().parents[1] / "weights"
SHIPPED_WEIGHTS = WEIGHTS / "encoder.pt"
SHIPPED_GENERATIONS = {SHIPPED: SHIPPED_WEIGHTS, "scrpriors-v1": WEIGHTS / "encoder-v1.pt"}
"""Every encoder the package has shipped, by name: the current one, and the earlier ones that
maps and depth networks trained on them still need (found by the digest they record)."""


class Encoder(nn.Module):
    """Fully convolutional feature extractor; feature (i, j) sees pixel (8j + 4, 8i + 4)."""

    def __init__(self) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(1, 32, 3, 1, 1)
        self.conv2 = nn.Conv2d(32, 64, 3, 2, 1)
        self.conv3 = nn.Conv2d(64, 128, 3, 2, 1)
        self.conv4 = nn.Conv2d(128, 256, 3, 2, 1)
        self.res1_conv1 = nn.Conv2d(256, 256, 3, 1, 1)
        self.res1_conv2 = nn.Conv2d(256, 256, 1, 1, 0)
        self.res1_conv3 = nn.Conv2d(256, 256, 3, 1, 1)
        self.res2_conv1 = nn.Conv2d(256, 512, 3, 1, 1)
        self.res2_conv2 = nn.Conv2d(512, 512, 1, 1, 0)
        self.res2_conv3 = nn.Conv2d(512, 512, 3, 1, 1)
        self.res2_skip = nn.Conv2d(256, 512, 1, 1, 0)

    def forward(self, image_b1hw: torch.Tensor) -> torch.Tensor:
        """(B, 1, H, W) normalised grayscale -> (B, 512, H/8, W/8) features."""
        x = conv_relu(self.conv1, image_b1hw)
        x = conv_relu(self.conv2, x)
        x = conv_relu(self.conv3, x)
        res = conv_relu(self.conv4, x)
        x = conv_relu(self.res1_conv1, res)
        x = conv_relu(self.res1_conv2, x)
        x = conv_relu(self.res1_conv3, x)
        res = res + x
        x = conv_relu(self.res2_conv1, res)
        x = conv_relu(self.res2_conv2, x)
        x = conv_relu(self.res2_conv3, x)
        return self.res2_skip(res) + x


def for_inference(encoder: nn.Module, device: torch.device) -> nn.Module:
    """`encoder` ready for prediction on `device`: channels-last, in eval mode, and for ACE's
    encoder its weights stored in the device's autocast type (no weight casts on every call,
    and on the CPU each convolution fuses its ReLU). In place."""
    encoder = encoder.to(device, memory_format=torch.channels_last)
    if isinstance(encoder, Encoder):
        encoder.to(autocast_dtype(device))
    return encoder.eval()


@dataclass(frozen=True)
class EncoderIdentity:
    """What a map records about the encoder its head was trained on."""

    source: str
    """A shipped name ('scrpriors', 'scrpriors-v1'), the path the weights were read from,
    'random:SEED' or 'dense-sift'."""
    sha256: str
    """Digest of the weights (fp16), to refuse a map paired with the wrong encoder."""


def weights_digest(encoder: Encoder) -> str:
    digest = hashlib.sha256()
    for name, tensor in sorted(encoder.state_dict().items()):
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().half().numpy().tobytes())
    return digest.hexdigest()


def _he_initialise(encoder: Encoder) -> None:
    """He initialisation keeps untrained features at unit scale; PyTorch's default init
    shrinks them ~25x over the 11 layers, which slows the head's training badly."""
    for module in encoder.modules():
        if isinstance(module, nn.Conv2d):
            nn.init.kaiming_normal_(module.weight, mode="fan_in", nonlinearity="relu")
            nn.init.zeros_(module.bias)


def random_encoder(seed: int) -> Encoder:
    """A He-initialised encoder, the same for the same seed; the global RNG is untouched."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        encoder = Encoder()
        _he_initialise(encoder)
    return encoder


def encoder_file(source: str | Path) -> Path:
    """The weights file `source` reads: a shipped name's, else the path it is."""
    return SHIPPED_GENERATIONS.get(str(source), Path(source))


def load_encoder(source: str | Path) -> tuple[nn.Module, EncoderIdentity]:
    """An encoder from a state-dict file, 'scrpriors' for the shipped weights ('scrpriors-v1'
    for the first ones), 'random[:SEED]' for a seeded random init, or 'dense-sift' for the
    training-free dense RootSIFT features."""
    source = str(source)
    if source in SHIPPED_GENERATIONS:
        encoder, identity = load_encoder(encoder_file(source))
        return encoder, EncoderIdentity(source, identity.sha256)
    if source == "dense-sift":
        from scrpriors.nets.dense_sift import PATCH_SIZES, DenseSift

        identity = hashlib.sha256(f"dense-sift {PATCH_SIZES}".encode()).hexdigest()
        return DenseSift().eval(), EncoderIdentity(source, identity)
    random_source = re.fullmatch(r"random(?::(\d+))?", source)
    if random_source:
        seed = int(random_source.group(1) or 0)
        encoder = random_encoder(seed)
        source = f"random:{seed}"
        logger.warning("using a randomly initialised encoder (%s): accuracy will be poor", source)
    else:
        path = Path(source)
        if not path.is_file():
            raise FileNotFoundError(
                f"{path}: encoder weights not found; pass --encoder scrpriors (the shipped weights), the "
                "path to a state dict such as ace_encoder_pretrained.pt, dense-sift, or random[:SEED]"
            )
        encoder = Encoder()
        expected = "expected an encoder state dict such as ace_encoder_pretrained.pt or pretrain-encoder's output"
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as error:
            raise ValueError(f"{path}: not a torch weights file ({type(error).__name__}); {expected}") from error
        state = state.get("encoder", state) if isinstance(state, dict) else state
        if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
            raise ValueError(f"{path}: holds no encoder weights (a map file?); {expected}")
        try:
            encoder.load_state_dict({k: v.float() for k, v in state.items()})
        except RuntimeError as error:
            raise ValueError(f"{path}: not an ACE encoder state dict ({error}); {expected}") from error
        source = str(path)
    encoder.eval()
    return encoder, EncoderIdentity(source, weights_digest(encoder))


def load_recorded_encoder(recorded: EncoderIdentity) -> nn.Module:
    """The encoder that `recorded` (a map's or a depth network's record) names, with the digest
    it records: for a shipped name whose weights have changed since, the shipped generation
    with that digest."""
    encoder, identity = load_encoder(recorded.source)
    if identity.sha256 == recorded.sha256:
        return encoder
    if recorded.source in SHIPPED_GENERATIONS:
        for name, path in SHIPPED_GENERATIONS.items():
            if name == recorded.source or not path.is_file():
                continue
            encoder, generation = load_encoder(name)
            if generation.sha256 == recorded.sha256:
                logger.info("trained with the shipped encoder of that time: using %s", name)
                return encoder
        raise ValueError(
            f"no shipped encoder ({', '.join(SHIPPED_GENERATIONS)}) has the recorded digest "
            f"{recorded.sha256[:12]}; pass the encoder it was trained with by its file with --encoder"
        )
    raise ValueError(
        f"encoder {recorded.source} (digest {identity.sha256[:12]}) is not the one recorded "
        f"(digest {recorded.sha256[:12]}); pass the encoder it was trained with by its file with --encoder"
    )
