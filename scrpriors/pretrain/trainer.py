"""The pre-training loop: one shared encoder, one regression head per room, resumable."""

from __future__ import annotations

import json
import logging
import platform
import shlex
import sys
from dataclasses import asdict, dataclass
from datetime import date
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from scrpriors.atomic import write_atomically, write_text_atomically
from scrpriors.data.synthetic.textures import PHOTOS
from scrpriors.nets.encoder import OUTPUT_STRIDE, Encoder, random_encoder
from scrpriors.nets.head import Head
from scrpriors.nets.image_input import normalise
from scrpriors.output_paths import check_output_file
from scrpriors.pretrain.config import PretrainConfig
from scrpriors.pretrain.losses import coordinate_loss, descriptor_loss, match_precision
from scrpriors.pretrain.pairs import Pair, photo_pair, room_pair
from scrpriors.pretrain.views import RoomViews, load_rooms
from scrpriors.resumable import (
    RunClock,
    check_finite,
    restore_torch_rng,
    torch_rng_state,
    warmup_then_linear_decay,
)
from scrpriors.runtime import autocast

logger = logging.getLogger(__name__)

VALIDATION_PAIRS = (24, 8)
"""Held-out room pairs and photograph pairs on which match precision is measured."""
DATA_SETTINGS = ("rooms", "frames_per_room", "first_seed", "validation_rooms", "width", "height")
"""Settings that define the training data; a run resumes only with the same values."""


@dataclass(frozen=True)
class PretrainResult:
    weights: Path
    """fp16 encoder state dict, loadable by `--encoder`."""
    record: Path
    """JSON record of how the weights were made."""
    step: int
    precision: float
    """Match precision on the held-out pairs at the last validation."""


class _Run:
    """The encoder, the heads and their optimizer, saved and restored together."""

    def __init__(self, rooms: list[RoomViews], config: PretrainConfig) -> None:
        self.config = config
        torch.manual_seed(config.seed)  # the heads' initialisation and the anchor draws
        self.encoder: Encoder = random_encoder(config.seed).train()
        self.heads = nn.ModuleList(Head(torch.from_numpy(room.centre).float()) for room in rooms)
        self.optimizer = torch.optim.AdamW(
            [
                {"params": self.encoder.parameters(), "lr": config.lr, "peak": config.lr},
                {"params": self.heads.parameters(), "lr": config.head_lr, "peak": config.head_lr},
            ],
            weight_decay=config.weight_decay,
        )
        self.step = 0
        self.seconds = 0.0
        self.history: list[dict] = []
        self.rng = np.random.default_rng(config.seed)

    def set_learning_rate(self) -> float:
        """Linear warm-up, then linear decay to 0 at the last step."""
        factor = warmup_then_linear_decay(self.step, self.config.warmup_steps, self.config.steps)
        for group in self.optimizer.param_groups:
            group["lr"] = group["peak"] * factor
        return factor * self.config.lr

    def state(self) -> dict:
        return {
            "step": self.step,
            "seconds": self.seconds,
            "history": self.history,
            "encoder": self.encoder.state_dict(),
            "heads": self.heads.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "numpy_rng": self.rng.bit_generator.state,
            **torch_rng_state(),
            "data": {name: getattr(self.config, name) for name in DATA_SETTINGS},
        }

    def restore(self, state: dict, path: Path) -> None:
        for name, value in state["data"].items():
            if getattr(self.config, name) != value:
                raise ValueError(
                    f"{path}: this run was trained with {name} = {value}, not {getattr(self.config, name)}; "
                    f"resume with --{name.replace('_', '-')} {value} or start in a new --out folder"
                )
        self.encoder.load_state_dict(state["encoder"])
        self.heads.load_state_dict(state["heads"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.step, self.seconds, self.history = state["step"], state["seconds"], state["history"]
        self.rng.bit_generator.state = state["numpy_rng"]
        restore_torch_rng(state)
        for group, peak in zip(self.optimizer.param_groups, (self.config.lr, self.config.head_lr), strict=True):
            group["peak"] = peak


def _features(encoder: Encoder, pairs: list[Pair], device: torch.device) -> torch.Tensor:
    """(2P, 512, h, w) fp32 features of every pair's two images."""
    images = torch.cat([normalise(image) for pair in pairs for image in (pair.gray_a, pair.gray_b)])
    with autocast(device):
        return encoder(images.to(device, memory_format=torch.channels_last)).float()


def _pair_tensors(pair: Pair, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    return torch.from_numpy(pair.cells_a).to(device), torch.from_numpy(pair.pixels_b).to(device)


def _step_losses(run: _Run, pairs: list[Pair], device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    features = _features(run.encoder, pairs, device)
    config = run.config
    descriptor, coordinate = [], []
    for i, pair in enumerate(pairs):
        features_a, features_b = features[2 * i], features[2 * i + 1]
        cells, pixels = _pair_tensors(pair, device)
        keep = torch.randperm(len(cells), device=device)[: config.anchors]
        descriptor.append(
            descriptor_loss(
                features_a, features_b, cells[keep], pixels[keep], config.temperature, config.negative_radius_px
            )
        )
        if pair.room >= 0:
            head = run.heads[pair.room]
            with autocast(device):
                for view_features, coords in ((features_a, pair.coords_a), (features_b, pair.coords_b)):
                    coordinate.append(coordinate_loss(head, view_features, torch.from_numpy(coords).to(device)))
    zero = torch.zeros((), device=device)
    return torch.stack(descriptor).mean(), torch.stack(coordinate).mean() if coordinate else zero


@torch.no_grad()
def _validate(encoder: Encoder, pairs: list[Pair], device: torch.device) -> dict[str, float]:
    encoder.eval()
    precision = {"rooms": [], "photos": []}
    for pair in pairs:
        features = _features(encoder, [pair], device)
        cells, pixels = _pair_tensors(pair, device)
        precision["rooms" if pair.room >= 0 else "photos"].append(float(match_precision(*features, cells, pixels)))
    encoder.train()
    return {f"precision_{kind}": float(np.mean(values)) for kind, values in precision.items()}


def _validation_pairs(rooms: list[RoomViews], config: PretrainConfig) -> list[Pair]:
    rng = np.random.default_rng(config.first_seed)
    size = (config.height, config.width)
    return [room_pair(rooms, rng, config.max_frame_gap) for _ in range(VALIDATION_PAIRS[0])] + [
        photo_pair(rng, size) for _ in range(VALIDATION_PAIRS[1])
    ]


def _record(run: _Run, rooms: list[RoomViews], config: PretrainConfig) -> dict:
    return {
        "what": "ACE-architecture encoder pre-trained by scrpriors (fp16 state dict, ACE key names)",
        "command": shlex.join(["scrpriors", *sys.argv[1:]]),
        "steps": run.step,
        "wall_time_hours": round(run.seconds / 3600, 3),
        "machine": f"{platform.processor() or platform.machine()}, {torch.get_num_threads()} threads",
        "torch": str(torch.__version__),
        "date": str(date.today()),
        "data": {
            "procedural_rooms": len(rooms),
            "room_seeds": [rooms[0].seed, rooms[-1].seed],
            "frames_per_room": config.frames_per_room,
            "image_size": [config.width, config.height],
            "photographs": list(PHOTOS),
            "seven_scenes_used": False,
        },
        "config": asdict(config),
        "validation": run.history[-1] if run.history else None,
        "validation_at_start": run.history[0] if run.history else None,
    }


def _save(run: _Run, out: Path, rooms: list[RoomViews], config: PretrainConfig) -> Path:
    write_atomically(out / "checkpoint.pt", lambda path: torch.save(run.state(), path))
    weights = {name: tensor.half() for name, tensor in run.encoder.state_dict().items()}
    write_atomically(out / "encoder.pt", lambda path: torch.save(weights, path))
    write_text_atomically(out / "encoder.json", json.dumps(_record(run, rooms, config), indent=2) + "\n")
    return out / "encoder.pt"


def pretrain_encoder(out: Path, config: PretrainConfig, device: torch.device) -> PretrainResult:
    """Train (or resume training) in `out`; writes checkpoint.pt, encoder.pt and encoder.json."""
    out = Path(out)
    check_output_file(out / "checkpoint.pt", "the run's checkpoints")
    if config.width % OUTPUT_STRIDE or config.height % OUTPUT_STRIDE:
        raise ValueError(
            f"--width and --height must be multiples of {OUTPUT_STRIDE}, not {config.width}x{config.height}"
        )
    seeds = list(range(config.first_seed, config.first_seed + config.rooms))
    rooms = load_rooms(out / "views", seeds, config)
    held_out = load_rooms(out / "views", [seeds[-1] + 1 + i for i in range(config.validation_rooms)], config)
    validation = _validation_pairs(held_out, config)
    run = _Run(rooms, config)
    # On the device before restoring, so that the optimizer's saved moments follow the
    # parameters there, whichever device the checkpoint was written on.
    run.encoder.to(device, memory_format=torch.channels_last)
    run.heads.to(device)
    checkpoint = out / "checkpoint.pt"
    if checkpoint.is_file():
        run.restore(torch.load(checkpoint, map_location="cpu", weights_only=True), checkpoint)
        logger.info("resuming from step %d of %d (%s)", run.step, config.steps, checkpoint)
    if not run.history:
        run.history.append({"step": 0, **_validate(run.encoder, validation, device)})
    clock = RunClock(run.seconds, config.checkpoint_minutes, config.max_minutes)
    size = (config.height, config.width)
    progress = tqdm(total=config.steps, initial=run.step, desc="pretrain", unit="step", disable=None)

    def save() -> None:
        run.seconds = clock.saved()
        _save(run, out, rooms, config)

    try:
        while run.step < config.steps:
            lr = run.set_learning_rate()
            pairs = [room_pair(rooms, run.rng, config.max_frame_gap) for _ in range(config.room_pairs)]
            pairs += [photo_pair(run.rng, size) for _ in range(config.photo_pairs)]
            descriptor, coordinate = _step_losses(run, pairs, device)
            loss = descriptor + config.coordinate_weight * coordinate
            check_finite(loss.item(), run.step, "pre-training", "a lower --lr or --head-lr, or another --seed")
            run.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            run.optimizer.step()
            run.step += 1
            progress.update()
            if run.step % 50 == 0:
                progress.set_postfix(descriptor=f"{descriptor.item():.3f}", coordinate_m=f"{coordinate.item():.3f}")
                logger.info(
                    "step %d lr %.2e descriptor %.4f coordinate %.4f m",
                    run.step,
                    lr,
                    descriptor.item(),
                    coordinate.item(),
                )
            if run.step % config.validate_every == 0 or run.step == config.steps:
                losses = {"descriptor_loss": descriptor.item(), "coordinate_m": coordinate.item()}
                run.history.append({"step": run.step, **losses, **_validate(run.encoder, validation, device)})
                logger.info("validation %s", run.history[-1])
            out_of_time = clock.out_of_time()
            if clock.checkpoint_due() or out_of_time or run.step == config.steps:
                save()
                if out_of_time:
                    logger.warning("stopping at step %d after --max-minutes; run again to resume", run.step)
                    break
    except KeyboardInterrupt:
        save()
        raise
    progress.close()
    if run.step == 0 or not (out / "encoder.pt").is_file():
        _save(run, out, rooms, config)
    latest = run.history[-1]
    return PretrainResult(out / "encoder.pt", out / "encoder.json", run.step, latest.get("precision_rooms", 0.0))
