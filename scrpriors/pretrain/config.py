"""Settings of encoder pre-training; the CLI's options are generated from them."""

from __future__ import annotations

from dataclasses import dataclass

from scrpriors.settings import setting


@dataclass(frozen=True)
class PretrainConfig:
    """How `pretrain-encoder` renders its data and trains."""

    rooms: int = setting(64, "procedural training rooms, each with its own regression head")
    frames_per_room: int = setting(80, "frames rendered along each room's camera loop")
    max_frame_gap: int = setting(4, "the two views of a room pair are at most this many frames apart")
    first_seed: int = setting(1000, "seed of the first training room (the demo's room is seed 0)")
    validation_rooms: int = setting(4, "held-out rooms, seeded after the training ones, for match precision")
    width: int = setting(320, "rendered image width, pixels")
    height: int = setting(240, "rendered image height, pixels")
    min_focal_ratio: float = setting(0.55, "smallest focal length drawn per frame, as a fraction of the width")
    max_focal_ratio: float = setting(1.1, "largest focal length drawn per frame, as a fraction of the width")
    steps: int = setting(12_000, "optimisation steps; the learning rate decays linearly to 0 at this step")
    room_pairs: int = setting(2, "pairs of views of one room per step")
    photo_pairs: int = setting(1, "pairs of homography-warped photographs per step")
    anchors: int = setting(256, "feature cells per pair in the descriptor loss")
    temperature: float = setting(0.1, "temperature of the descriptor loss's softmax")
    negative_radius_px: float = setting(8.0, "cells nearer than this to the true match are not negatives")
    coordinate_weight: float = setting(1.0, "weight of the heads' scene-coordinate loss (metres)")
    lr: float = setting(5e-4, "peak learning rate of the encoder")
    head_lr: float = setting(1e-3, "peak learning rate of the regression heads")
    warmup_steps: int = setting(500, "steps of linear learning-rate warm-up")
    weight_decay: float = setting(0.01, "AdamW weight decay")
    validate_every: int = setting(500, "steps between match-precision checks on the held-out pairs")
    checkpoint_minutes: float = setting(10.0, "minutes between checkpoints")
    max_minutes: float | None = setting(None, "stop (after a checkpoint) once this many minutes have passed")
    seed: int = setting(0, "seed of pair sampling and augmentation")
