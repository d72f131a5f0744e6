"""Settings of `train-depth-network`; the CLI's options are generated from them."""

from __future__ import annotations

from dataclasses import dataclass

from scrpriors.monodepth.network import INPUT_HEIGHT, INPUT_WIDTH
from scrpriors.settings import check_order, check_settings, setting


@dataclass(frozen=True)
class DepthTrainConfig:
    """What `train-depth-network` renders and how it trains the depth network."""

    rooms: int = setting(96, "procedural training rooms", minimum=0)
    frames_per_room: int = setting(12, "frames rendered along each room's camera loop", minimum=2)
    first_seed: int = setting(5000, "seed of the first training room (the encoder trained on 1000-1067)", minimum=0)
    validation_rooms: int = setting(4, "held-out rooms, seeded after the training ones, for the depth error", minimum=0)
    scenes: tuple[str, ...] = setting((), "real RGB-D scans (folders in any layout `map` reads) to train on as well")
    scene_frames: int = setting(200, "at most this many evenly spaced frames of each real scan", minimum=2)
    min_focal_ratio: float = setting(0.55, "smallest focal length drawn per frame, as a fraction of the width", above=0)
    max_focal_ratio: float = setting(1.1, "largest focal length drawn per frame, as a fraction of the width", above=0)
    variants: int = setting(
        2, "encoded variants of each frame: the frame, then flipped and photometrically jittered ones", minimum=1
    )
    network: str = setting(
        "decoder", "what learns depth: a decoder on the frozen encoder's features, or a network that sees the image",
        choices=("decoder", "image"),
    )
    decoder_width: int = setting(128, "channels of the decoder's layers (--network image: of its top-down path)",
                                 minimum=8)
    steps: int = setting(4000, "optimisation steps; the learning rate decays linearly to 0 at this step", minimum=1)
    batch_size: int = setting(16, "frames per step", minimum=1)
    lr: float = setting(1e-3, "peak learning rate", above=0)
    warmup_steps: int = setting(200, "steps of linear learning-rate warm-up", minimum=1)
    weight_decay: float = setting(0.01, "AdamW weight decay", minimum=0)
    validate_every: int = setting(500, "steps between depth-error checks on the held-out rooms", minimum=1)
    checkpoint_minutes: float = setting(5.0, "minutes between checkpoints", above=0)
    max_minutes: float | None = setting(None, "stop (after a checkpoint) once this many minutes have passed", minimum=0)
    seed: int = setting(0, "seed of batch sampling and augmentation", minimum=0)

    def __post_init__(self) -> None:
        check_settings(self)
        check_order(self, "min_focal_ratio", "max_focal_ratio")
        if not self.rooms and not self.scenes:
            raise ValueError("--rooms 0 needs --scenes: the depth network needs at least one room or real scan")

    @property
    def width(self) -> int:
        """Training images are the network's input size (rendered rooms and resized scans alike)."""
        return INPUT_WIDTH

    @property
    def height(self) -> int:
        return INPUT_HEIGHT
