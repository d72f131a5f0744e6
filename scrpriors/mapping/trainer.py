"""`map`: train a regression head on a scene's posed images, resumably."""

from __future__ import annotations

import hashlib
import json
import logging
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from scrpriors.atomic import write_atomically
from scrpriors.data.scene import DatasetError, Scene
from scrpriors.mapfile import save_map
from scrpriors.mapping.batch import ScrBatch, make_batch
from scrpriors.mapping.buffer import TrainingBuffer, build_buffer
from scrpriors.mapping.config import MappingConfig
from scrpriors.mapping.losses import LOSS_STRUCTURES, mapping_loss
from scrpriors.mapping.priors import PRIORS, Prior, build_prior
from scrpriors.nets.encoder import EncoderIdentity, load_encoder
from scrpriors.nets.head import Head
from scrpriors.output_paths import check_output_file
from scrpriors.priors.depth_prior import load_depth_prior
from scrpriors.resumable import WorkFolder, check_finite
from scrpriors.runtime import autocast, resolve_device

logger = logging.getLogger(__name__)

BUFFER, STATE = "buffer.pt", "state.pt"
"""The work folder's files: the training buffer, written once, and the training state."""


@dataclass
class MappingResult:
    map_path: Path
    iterations: int
    buffer_seconds: float
    """Time spent building the buffer in this run (0 when resumed from a saved one)."""
    training_seconds: float
    final_loss: float
    encoder: str
    resumed_from: int
    """Iteration this run resumed from (0 for a fresh start)."""


def _prior_and_structure(config: MappingConfig) -> tuple[Prior | None, str]:
    mu, b = config.laplace_mu, config.laplace_b
    if config.depth_prior is not None:
        fitted = load_depth_prior(Path(config.depth_prior))
        mu, b = fitted.mu, fitted.b
    prior = build_prior(config.prior, config.prior_weight, mu, b, config.diffusion_prior)
    structure = config.loss_structure
    if structure == "auto":
        structure = PRIORS[config.prior].default_structure
    if structure not in LOSS_STRUCTURES:
        raise ValueError(f"unknown loss structure {structure!r}; choose auto, {', '.join(LOSS_STRUCTURES)}")
    return prior, structure


def _file_stamp(path: Path | None) -> list | None:
    if path is None:
        return None
    stat = path.stat()
    return [stat.st_size, stat.st_mtime_ns]


def _fingerprint(scene: Scene, config: MappingConfig, encoder: EncoderIdentity) -> str:
    """What an interrupted run must share to be resumed: the settings, each frame's pose and
    intrinsics as read, its image and depth files by size and modification time (a fixed
    pose or replaced image must not reuse the old buffer), and the encoder by its weights,
    since a name such as 'scrpriors' outlives a change of the shipped weights."""
    settings = {k: v for k, v in asdict(config).items() if k not in ("checkpoint_seconds", "device")}
    frames = [
        [
            f.name,
            None if f.cam_to_world is None else np.round(f.cam_to_world, 9).tolist(),
            asdict(f.intrinsics),
            _file_stamp(f.image_path),
            _file_stamp(None if f.depth is None else f.depth.path),
        ]
        for f in scene.frames
    ]
    payload = json.dumps({"config": settings, "frames": frames, "encoder": encoder.sha256}, sort_keys=True)
    return hashlib.sha256(payload.encode()).hexdigest()


def _check_scene(scene: Scene, prior: Prior | None) -> None:
    if not scene.has_poses:
        missing = next(f.name for f in scene.frames if f.cam_to_world is None)
        raise DatasetError(f"{scene.root}: mapping needs a pose for every frame; {missing} has none")
    if prior is not None and prior.needs_depth and not scene.has_depth:
        missing = next(f.name for f in scene.frames if f.depth is None)
        raise DatasetError(
            f"{scene.root}: this prior needs depth maps, but {missing} has none; "
            "use an RGB-only prior (laplace-nll, laplace-wd) or add depth/"
        )
    if prior is not None and prior.needs_depth:
        probes = [scene.frames[i] for i in np.linspace(0, len(scene) - 1, min(5, len(scene))).astype(int)]
        if not any((frame.load_depth_m() > 0).any() for frame in probes):
            raise DatasetError(
                f"{scene.root}: the depth maps of {', '.join(f.name for f in probes)} hold no valid depth "
                "(all 0); expected 16-bit PNGs in millimetres"
            )


def _buffer(
    work: WorkFolder,
    scene: Scene,
    config: MappingConfig,
    encoder: nn.Module,
    use_depth: bool,
    device: torch.device,
) -> tuple[TrainingBuffer, float]:
    """The saved buffer of an interrupted run, or a new one; and the seconds spent building it."""
    if work.path(BUFFER).is_file():
        logger.info("resuming with the saved buffer in %s", work.folder)
        return TrainingBuffer.load(work.path(BUFFER)), 0.0
    start = time.perf_counter()
    encoder = encoder.to(device, memory_format=torch.channels_last)
    buffer = build_buffer(scene, encoder, config, use_depth, device, np.random.default_rng(config.seed))
    write_atomically(work.path(BUFFER), buffer.save)
    return buffer, time.perf_counter() - start


class _Optimisation:
    """The head with its optimizer, schedule and loss scaler, saved and restored together."""

    PARTS = ("head", "optimizer", "schedule", "scaler")

    def __init__(self, head: Head, config: MappingConfig, device: torch.device) -> None:
        self.head = head
        self.optimizer = torch.optim.AdamW(head.parameters(), lr=config.max_lr / 25)
        self.schedule = torch.optim.lr_scheduler.OneCycleLR(
            self.optimizer, config.max_lr, total_steps=config.iterations, cycle_momentum=config.cycle_beta1
        )
        self.scaler = torch.amp.GradScaler(enabled=device.type == "cuda")

    def step(self, loss: torch.Tensor) -> None:
        """One optimizer step; the schedule advances only when the loss scaler did not skip
        the step for infinite gradients (it then lowers its scale), as the optimizer did not move."""
        self.optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(loss).backward()
        self.scaler.step(self.optimizer)
        scale = self.scaler.get_scale()
        self.scaler.update()
        if self.scaler.get_scale() >= scale:
            self.schedule.step()

    def state(self, iteration: int) -> dict:
        return {"iteration": iteration} | {name: getattr(self, name).state_dict() for name in self.PARTS}

    def restore(self, state: dict) -> int:
        """Continue from `state`, saved on this device or another: a CPU run's loss scaler is
        disabled and saves nothing, so a CUDA run resumed from it starts a fresh scale, and a
        CPU run ignores a CUDA run's scale."""
        for name in self.PARTS:
            if name != "scaler":
                getattr(self, name).load_state_dict(state[name])
        if self.scaler.is_enabled() and state["scaler"]:
            self.scaler.load_state_dict(state["scaler"])
        return state["iteration"]


def _batch(
    buffer: TrainingBuffer,
    index: torch.Tensor,
    head: Head,
    device: torch.device,
    iteration: int,
    total_iterations: int,
) -> ScrBatch:
    view = buffer.view_n[index]
    with autocast(device):
        coords_world_b3 = head(buffer.features_nc[index].float())
    return make_batch(
        coords_world_b3.float(),
        buffer.world_to_cam_m34[view],
        buffer.cam_to_world_m34[view],
        buffer.calibration_m33[view],
        buffer.pixels_n2[index],
        None if buffer.measured_depth_n is None else buffer.measured_depth_n[index],
        iteration,
        total_iterations,
    )


DIVERGENCE_ADVICE = "a lower --max-lr, a smaller --prior-weight, or another --seed"


def _epoch_order(length: int, seed: int, epoch: int, device: torch.device) -> torch.Tensor:
    """The buffer's shuffle for one epoch, a function of (seed, epoch) alone so that a
    resumed run sees the batches an uninterrupted one would."""
    generator = torch.Generator().manual_seed(seed * 100_003 + epoch)
    return torch.randperm(length, generator=generator).to(device)


def map_scene(scene: Scene, map_path: Path, config: MappingConfig) -> MappingResult:
    """Train a head on `scene` and write it to `map_path`; resume if a run was interrupted."""
    map_path = check_output_file(map_path, "the map")
    prior, structure = _prior_and_structure(config)
    _check_scene(scene, prior)
    device = resolve_device(config.device)
    torch.manual_seed(config.seed)
    encoder, encoder_identity = load_encoder(config.encoder)
    work = WorkFolder(map_path, _fingerprint(scene, config, encoder_identity))
    use_depth = prior is not None and prior.needs_depth
    buffer, buffer_seconds = _buffer(work, scene, config, encoder, use_depth, device)
    buffer = buffer.to(device)

    centres = np.stack([frame.cam_to_world[:3, 3] for frame in scene.frames])
    head = Head(torch.from_numpy(centres.mean(0)).float(), config.num_head_blocks).to(device)
    optimisation = _Optimisation(head, config, device)
    state = work.load(STATE)
    iteration = resumed_from = optimisation.restore(state) if state is not None else 0
    if resumed_from:
        logger.info("resuming mapping at iteration %d of %d", iteration, config.iterations)

    batches_per_epoch = max(len(buffer) // config.batch_size, 1)
    order, order_epoch = None, -1
    last_checkpoint = train_start = time.perf_counter()
    loss_value = float("nan")
    progress = tqdm(total=config.iterations, initial=iteration, desc="mapping", unit="it", leave=False, disable=None)
    try:
        while iteration < config.iterations:
            epoch, position = divmod(iteration, batches_per_epoch)
            if epoch != order_epoch:
                order, order_epoch = _epoch_order(len(buffer), config.seed, epoch, device), epoch
            index = order[position * config.batch_size : (position + 1) * config.batch_size]
            loss = mapping_loss(_batch(buffer, index, head, device, iteration, config.iterations), structure, prior)
            loss_value = float(loss.detach())
            check_finite(loss_value, iteration, "mapping", DIVERGENCE_ADVICE)
            optimisation.step(loss)
            iteration += 1
            progress.update(1)
            checkpoint_due = time.perf_counter() - last_checkpoint > config.checkpoint_seconds
            if iteration % 100 == 0:
                progress.set_postfix(loss=f"{loss_value:.2f}")
            if checkpoint_due:
                work.save(STATE, optimisation.state(iteration))
                last_checkpoint = time.perf_counter()
    except KeyboardInterrupt:
        work.save(STATE, optimisation.state(iteration))
        logger.warning("interrupted at iteration %d; checkpoint saved in %s", iteration, work.folder)
        raise
    progress.close()
    training_seconds = time.perf_counter() - train_start
    save_map(map_path, head.cpu(), encoder_identity, asdict(config), config.short_side)
    work.remove()
    logger.info("map written to %s (%d iterations, %.0f s training)", map_path, iteration, training_seconds)
    return MappingResult(
        map_path,
        iteration,
        buffer_seconds,
        training_seconds,
        loss_value,
        encoder_identity.source,
        resumed_from,
    )
