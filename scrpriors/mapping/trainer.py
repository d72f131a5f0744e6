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

from scrpriors.atomic import write_atomically
from scrpriors.data.scene import DatasetError, Scene
from scrpriors.global_features.descriptor import FILE, POOLED, GlobalDescriptor
from scrpriors.global_features.features_file import read_features_file
from scrpriors.global_features.pooled import fit_pca, pool
from scrpriors.localize.head_gate import HeadGate
from scrpriors.mapfile import save_map
from scrpriors.mapping.batch import ScrBatch, make_batch
from scrpriors.mapping.buffer import TrainingBuffer, build_buffer
from scrpriors.mapping.clusters import kmeans
from scrpriors.mapping.config import MappingConfig
from scrpriors.mapping.losses import LOSS_STRUCTURES, mapping_loss
from scrpriors.mapping.prior_base import Prior
from scrpriors.mapping.priors import PRIORS, build_prior
from scrpriors.monodepth.network import DepthNetwork, load_depth_network
from scrpriors.nets.encoder import EncoderIdentity, for_inference, load_encoder
from scrpriors.nets.features_contract import FEATURE_DIM
from scrpriors.nets.global_input import head_input
from scrpriors.nets.head import GLACE_WIDTH, HEAD_WIDTH, Head
from scrpriors.nets.image_input import image_features
from scrpriors.output_paths import check_output_file
from scrpriors.prior_models.depth_prior import load_depth_prior
from scrpriors.progress import progress, track
from scrpriors.resumable import WorkFolder, check_finite
from scrpriors.runtime import autocast, resolve_device

logger = logging.getLogger(__name__)

BUFFER, STATE, HEAD, DESCRIPTORS = "buffer.pt", "state.pt", "head.pt", "descriptors.pt"
"""The work folder's files: the training buffer, written once, the training state, an
ensemble's finished heads, and the mapping images' pooled global descriptors (for a GLACE
head or an ensemble's gate)."""


@dataclass(frozen=True)
class _Part:
    """One head of the map: the only one, or head `index` of an ensemble of `count`."""

    index: int
    count: int

    def file(self, name: str) -> str:
        """The work-folder file of this head: buffer-2.pt for head 2 of an ensemble."""
        if self.count == 1:
            return name
        stem, suffix = name.split(".")
        return f"{stem}-{self.index}.{suffix}"


@dataclass
class MappingResult:
    map_path: Path
    iterations: int
    """Training iterations of all heads together."""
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
    descriptors = None if config.global_features == POOLED else _file_stamp(Path(config.global_features))
    payload = {"config": settings, "frames": frames, "encoder": encoder.sha256, "global_features": descriptors}
    payload = json.dumps(payload, sort_keys=True)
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
    first = scene.frames[0].intrinsics
    other = next((f for f in scene.frames if (f.intrinsics.width, f.intrinsics.height) != (first.width, first.height)),
                 None)
    if other is not None:
        logger.warning("%s: %s is %dx%d but %s is %dx%d; each image is used with its own intrinsics", scene.root,
                       other.name, other.intrinsics.width, other.intrinsics.height, scene.frames[0].name,
                       first.width, first.height)
    if prior is not None and prior.needs_depth:
        probes = [scene.frames[i] for i in np.linspace(0, len(scene) - 1, min(5, len(scene))).astype(int)]
        if not any((frame.load_depth_m() > 0).any() for frame in probes):
            raise DatasetError(
                f"{scene.root}: the depth maps of {', '.join(f.name for f in probes)} hold no valid depth "
                "(all 0); expected 16-bit PNGs in millimetres"
            )


def _buffer(
    work: WorkFolder,
    part: _Part,
    scene: Scene,
    config: MappingConfig,
    encoder: nn.Module,
    use_depth: bool,
    device: torch.device,
    depth_network: DepthNetwork | None,
) -> tuple[TrainingBuffer, float]:
    """The saved buffer of an interrupted run, or a new one; and the seconds spent building it."""
    path = work.path(part.file(BUFFER))
    if path.is_file():
        logger.info("resuming with the saved buffer %s", path)
        return TrainingBuffer.load(path), 0.0
    start = time.perf_counter()
    rng = np.random.default_rng(config.seed + part.index)
    buffer = build_buffer(scene, encoder, config, use_depth, device, rng, depth_network)
    write_atomically(path, buffer.save)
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


@dataclass
class _GlobalInput:
    """A GLACE head's global descriptors for the frames of its buffer, and their training noise."""

    descriptors_fd: torch.Tensor
    noise_std: float
    seed: int

    def rows(self, buffer: TrainingBuffer, view_b: torch.Tensor, local_bc: torch.Tensor, iteration: int):
        """[noisy global, local] input of a batch; the noise depends on (seed, iteration) alone,
        so that a resumed run draws what an uninterrupted one would."""
        generator = torch.Generator(local_bc.device).manual_seed(self.seed * 100_003 + iteration)
        global_bd = self.descriptors_fd[buffer.frame_m[view_b]]
        return head_input(local_bc, global_bd, self.noise_std, generator)


def _batch(
    buffer: TrainingBuffer,
    index: torch.Tensor,
    head: Head,
    global_input: _GlobalInput | None,
    device: torch.device,
    iteration: int,
    total_iterations: int,
) -> ScrBatch:
    view = buffer.view_n[index]
    features_bc = buffer.features_nc[index].float()
    if global_input is not None:
        features_bc = global_input.rows(buffer, view, features_bc, iteration)
    with autocast(device):
        coords_world_b3 = head(features_bc)
    return make_batch(
        coords_world_b3.float(),
        buffer.world_to_cam_m34[view],
        buffer.cam_to_world_m34[view],
        buffer.calibration_m33[view],
        buffer.pixels_n2[index],
        None if buffer.measured_depth_n is None else buffer.measured_depth_n[index],
        iteration,
        total_iterations,
        None if buffer.network_depth_n2 is None else buffer.network_depth_n2[index],
    )


DIVERGENCE_ADVICE = "a lower --max-lr, a smaller --prior-weight, or another --seed"


def _epoch_order(length: int, seed: int, epoch: int, device: torch.device) -> torch.Tensor:
    """The buffer's shuffle for one epoch, a function of (seed, epoch) alone so that a
    resumed run sees the batches an uninterrupted one would."""
    generator = torch.Generator().manual_seed(seed * 100_003 + epoch)
    return torch.randperm(length, generator=generator).to(device)


MIN_CLUSTER_FRAMES = 2


def _ensemble(scene: Scene, config: MappingConfig) -> tuple[list[np.ndarray], np.ndarray | None]:
    """Frame indices of each head (all frames for one head) and an ensemble's (N, 3) centres."""
    if config.clusters == 1:
        return [np.arange(len(scene))], None
    cluster_centres, labels = kmeans(scene.camera_centres_n3(), config.clusters, config.seed)
    groups = [np.flatnonzero(labels == cluster) for cluster in range(config.clusters)]
    if min(len(group) for group in groups) < MIN_CLUSTER_FRAMES:
        sizes = ", ".join(str(len(group)) for group in groups)
        raise ValueError(
            f"--clusters {config.clusters}: the clusters of {scene.root}'s cameras hold {sizes} frames; "
            f"each needs at least {MIN_CLUSTER_FRAMES}: choose fewer clusters"
        )
    return groups, cluster_centres


def _pooled_descriptors(
    work: WorkFolder, scene: Scene, config: MappingConfig, encoder: nn.Module, device: torch.device
) -> tuple[GlobalDescriptor, torch.Tensor]:
    """The pooled descriptor and each mapping frame's (F, D) row: the encoder's features of the
    un-augmented images, pooled, with the PCA fitted on them."""
    saved = work.load(DESCRIPTORS)
    if saved is not None:
        return GlobalDescriptor.from_state(saved["descriptor"]), saved["rows"]
    pooled_fc = torch.cat(
        [
            pool(image_features(encoder, frame.load_rgb(), frame.intrinsics, device, config.short_side)[0]).cpu()
            for frame in track(scene.frames, desc="global descriptors", unit="img")
        ]
    )
    projection = fit_pca(pooled_fc)
    descriptor = GlobalDescriptor(POOLED, projection.dimensions, projection)
    rows_fd = projection(pooled_fc)
    work.save(DESCRIPTORS, {"descriptor": descriptor.state(), "rows": rows_fd})
    return descriptor, rows_fd


def _gate(
    work: WorkFolder,
    scene: Scene,
    config: MappingConfig,
    encoder: nn.Module,
    device: torch.device,
    groups: list[np.ndarray],
) -> HeadGate:
    """An ensemble's gate: each mapping frame's pooled descriptor (a GLACE map's own, when it
    pools) and the head of its cluster `groups`."""
    descriptor, rows_fd = _pooled_descriptors(work, scene, config, encoder, device)
    head_f = torch.empty(len(scene), dtype=torch.long)
    for head, frames in enumerate(groups):
        head_f[torch.from_numpy(frames)] = head
    return HeadGate(descriptor, rows_fd, head_f)


def _new_head(scene: Scene, config: MappingConfig, global_dimensions: int) -> Head:
    centres = scene.camera_centres_n3()
    if config.head == "ace":
        width = config.head_width or HEAD_WIDTH
        return Head(torch.from_numpy(centres.mean(0)).float(), config.num_head_blocks, width=width)
    origin = (
        centres.mean(0) if config.decoder_clusters == 1 else kmeans(centres, config.decoder_clusters, config.seed)[0]
    )
    in_channels = global_dimensions + FEATURE_DIM
    width = config.head_width or GLACE_WIDTH
    return Head(torch.from_numpy(origin).float(), config.num_head_blocks, in_channels=in_channels, width=width)


@dataclass
class _HeadRun:
    head: Head
    buffer_seconds: float
    training_seconds: float
    final_loss: float
    resumed_from: int


def _train_head(
    work: WorkFolder,
    part: _Part,
    scene: Scene,
    config: MappingConfig,
    prior: Prior | None,
    structure: str,
    encoder: nn.Module,
    descriptors_fd: torch.Tensor | None,
    device: torch.device,
    depth_network: DepthNetwork | None,
) -> _HeadRun:
    """Train one head on `scene` (an ensemble's cluster, or the whole scene), resumably."""
    finished = work.load(part.file(HEAD)) if part.count > 1 else None
    if finished is not None:
        return _HeadRun(Head.from_state_dict(finished["head"]), 0.0, 0.0, finished["loss"], config.iterations)
    use_depth = prior is not None and prior.needs_depth
    buffer, buffer_seconds = _buffer(work, part, scene, config, encoder, use_depth, device, depth_network)
    buffer = buffer.to(device)
    global_dimensions = 0 if descriptors_fd is None else descriptors_fd.shape[1]
    global_input = None
    if descriptors_fd is not None:
        global_input = _GlobalInput(descriptors_fd.to(device), config.global_noise, config.seed)
    head = _new_head(scene, config, global_dimensions).to(device)
    optimisation = _Optimisation(head, config, device)
    state = work.load(part.file(STATE))
    iteration = resumed_from = optimisation.restore(state) if state is not None else 0
    if resumed_from:
        logger.info("resuming mapping at iteration %d of %d", iteration, config.iterations)

    batches_per_epoch = max(len(buffer) // config.batch_size, 1)
    order, order_epoch = None, -1
    last_checkpoint = train_start = time.perf_counter()
    loss_value = float("nan")
    label = "mapping" if part.count == 1 else f"head {part.index + 1}/{part.count}"
    bar = progress(config.iterations, label, "it", initial=iteration)
    try:
        while iteration < config.iterations:
            epoch, position = divmod(iteration, batches_per_epoch)
            if epoch != order_epoch:
                order, order_epoch = _epoch_order(len(buffer), config.seed, epoch, device), epoch
            index = order[position * config.batch_size : (position + 1) * config.batch_size]
            batch = _batch(buffer, index, head, global_input, device, iteration, config.iterations)
            loss = mapping_loss(batch, structure, prior)
            loss_value = float(loss.detach())
            check_finite(loss_value, iteration, "mapping", DIVERGENCE_ADVICE)
            optimisation.step(loss)
            iteration += 1
            bar.update(1)
            checkpoint_due = time.perf_counter() - last_checkpoint > config.checkpoint_seconds
            if iteration % 100 == 0:
                bar.set_postfix(loss=f"{loss_value:.2f}")
            if checkpoint_due:
                work.save(part.file(STATE), optimisation.state(iteration))
                last_checkpoint = time.perf_counter()
    except KeyboardInterrupt:
        work.save(part.file(STATE), optimisation.state(iteration))
        logger.warning("interrupted at iteration %d; checkpoint saved in %s", iteration, work.folder)
        raise
    bar.close()
    head = head.cpu()
    if part.count > 1:
        work.save(part.file(HEAD), {"head": head.state_dict(), "loss": loss_value})
        for name in (BUFFER, STATE):
            work.path(part.file(name)).unlink(missing_ok=True)
    return _HeadRun(head, buffer_seconds, time.perf_counter() - train_start, loss_value, resumed_from)


def map_scene(scene: Scene, map_path: Path, config: MappingConfig) -> MappingResult:
    """Train a head (or an ensemble's heads) on `scene` and write the map to `map_path`;
    resume if a run was interrupted."""
    map_path = check_output_file(map_path, "the map")
    prior, structure = _prior_and_structure(config)
    _check_scene(scene, prior)
    descriptor, descriptors_fd = None, None
    if config.global_features != POOLED:  # read before any work: a bad file stops the run here
        names = [frame.name for frame in scene.frames]
        descriptors_fd = torch.from_numpy(read_features_file(Path(config.global_features), names))
        descriptor = GlobalDescriptor(FILE, descriptors_fd.shape[1])
    groups, cluster_centres = _ensemble(scene, config)
    smallest = min(len(group) for group in groups)
    if config.decoder_clusters > smallest:
        raise ValueError(
            f"--decoder-clusters {config.decoder_clusters}: a head maps {smallest} cameras; choose at most {smallest}"
        )
    device = resolve_device(config.device)
    torch.manual_seed(config.seed)
    encoder, encoder_identity = load_encoder(config.encoder)
    encoder = for_inference(encoder, device)  # frozen: it only predicts
    depth_network = None
    if prior is not None and prior.needs_network_depth:
        depth_network = load_depth_network(config.depth_network, device)
    work = WorkFolder(map_path, _fingerprint(scene, config, encoder_identity))
    if config.head == "glace" and descriptor is None:
        descriptor, descriptors_fd = _pooled_descriptors(work, scene, config, encoder, device)
    gate = None if len(groups) == 1 else _gate(work, scene, config, encoder, device, groups)
    runs = []
    for index, frames in enumerate(groups):
        rows = None if descriptors_fd is None else descriptors_fd[torch.from_numpy(frames)]
        part = _Part(index, len(groups))
        runs.append(
            _train_head(work, part, scene.subset(frames.tolist()), config, prior, structure, encoder, rows, device,
                        depth_network)
        )
    heads = [run.head for run in runs]
    save_map(map_path, heads, encoder_identity, asdict(config), config.short_side, descriptor, cluster_centres, gate)
    work.remove()
    training_seconds = sum(run.training_seconds for run in runs)
    logger.info("map written to %s (%d heads, %.0f s training)", map_path, len(heads), training_seconds)
    return MappingResult(
        map_path,
        config.iterations * len(heads),
        sum(run.buffer_seconds for run in runs),
        training_seconds,
        runs[-1].final_loss,
        encoder_identity.source,
        sum(run.resumed_from for run in runs),
    )
