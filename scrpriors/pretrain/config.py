"""Settings of encoder pre-training; the CLI's options are generated from them."""

from __future__ import annotations

from dataclasses import dataclass

from scrpriors.settings import check_order, check_settings, setting


@dataclass(frozen=True)
class PretrainConfig:
    """How `pretrain-encoder` renders its data and trains."""

    init_encoder: str | None = setting(
        None,
        "start the encoder from these weights ('scrpriors' for the shipped ones, 'scrpriors-v1' for the first, "
        "or an encoder.pt) instead of He initialisation; the heads start afresh",
    )
    rooms: int = setting(64, "procedural training rooms, each with its own regression head", minimum=0)
    scenes: tuple[str, ...] = setting(
        (), "real RGB-D scans with poses (folders in any layout `map` reads), each with its own regression head"
    )
    scene_frames: int = setting(200, "at most this many evenly spaced frames of each real scan", minimum=2)
    real_share: float = setting(
        0.5, "share of the scene pairs drawn from the real scans when there are rooms too", minimum=0, maximum=1
    )
    frames_per_room: int = setting(80, "frames rendered along each room's camera loop", minimum=2)
    max_frame_gap: int = setting(4, "the two views of a room pair are at most this many frames apart", minimum=1)
    first_seed: int = setting(1000, "seed of the first training room (the demo's room is seed 0)", minimum=0)
    validation_rooms: int = setting(4, "held-out rooms, seeded after the training ones, for match precision", minimum=0)
    width: int = setting(320, "rendered image width, pixels", minimum=64)
    height: int = setting(240, "rendered image height, pixels", minimum=64)
    min_focal_ratio: float = setting(0.55, "smallest focal length drawn per frame, as a fraction of the width", above=0)
    max_focal_ratio: float = setting(1.1, "largest focal length drawn per frame, as a fraction of the width", above=0)
    steps: int = setting(12_000, "optimisation steps; the learning rate decays linearly to 0 at this step", minimum=1)
    room_pairs: int = setting(2, "pairs of views of one scene (room or scan) per step and process", minimum=0)
    photo_pairs: int = setting(1, "pairs of homography-warped photographs per step and process", minimum=0)
    anchors: int = setting(256, "feature cells per pair in the descriptor loss", minimum=1)
    temperature: float = setting(0.1, "temperature of the descriptor loss's softmax", above=0)
    negative_radius_px: float = setting(8.0, "cells nearer than this to the true match are not negatives", minimum=0)
    coordinate_weight: float = setting(1.0, "weight of the heads' scene-coordinate loss (metres)", minimum=0)
    lr: float = setting(5e-4, "peak learning rate of the encoder", above=0)
    head_lr: float = setting(1e-3, "peak learning rate of the regression heads", above=0)
    warmup_steps: int = setting(500, "steps of linear learning-rate warm-up", minimum=1)
    weight_decay: float = setting(0.01, "AdamW weight decay", minimum=0)
    validate_every: int = setting(500, "steps between match-precision checks on the held-out pairs", minimum=1)
    checkpoint_minutes: float = setting(10.0, "minutes between checkpoints", above=0)
    max_minutes: float | None = setting(None, "stop (after a checkpoint) once this many minutes have passed", minimum=0)
    seed: int = setting(0, "seed of pair sampling and augmentation", minimum=0)

    def __post_init__(self) -> None:
        check_settings(self)
        check_order(self, "min_focal_ratio", "max_focal_ratio")
        if not self.rooms and not self.scenes:
            raise ValueError("--rooms 0 needs --scenes: pre-training needs at least one room or real scan")
        if self.room_pairs + self.photo_pairs == 0:
            raise ValueError("--room-pairs 0 needs --photo-pairs 1 or more: each step needs at least one pair")
