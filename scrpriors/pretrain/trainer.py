"""The pre-training loop: one shared encoder, one regression head per scene (procedural
room or real scan), resumable, on one process or several (`torchrun`)."""

from __future__ import annotations

import json
import logging
import platform
import shlex
from dataclasses import asdict, dataclass
from datetime import date
from pathlib import Path

import numpy as np
import torch
from torch import nn

from scrpriors.atomic import write_atomically, write_text_atomically
from scrpriors.data.loader import SEVEN_SCENES_LAYOUTS, detect_layout
from scrpriors.data.synthetic.textures import PHOTOS
from scrpriors.nets.encoder import Encoder, encoder_file, load_encoder, random_encoder, weights_digest
from scrpriors.nets.features_contract import OUTPUT_STRIDE
from scrpriors.nets.head import Head
from scrpriors.nets.image_input import normalise
from scrpriors.output_paths import check_output_file
from scrpriors.pretrain import distributed, portable_checkpoint
from scrpriors.pretrain.config import PretrainConfig
from scrpriors.pretrain.distributed import Processes
from scrpriors.pretrain.losses import coordinate_loss, descriptor_loss, match_precision
from scrpriors.pretrain.pairs import Pair, photo_pair, scene_pair
from scrpriors.pretrain.real_scenes import read_scans, select_scan_frames
from scrpriors.pretrain.views import SceneViews, load_rooms
from scrpriors.progress import progress
from scrpriors.resumable import (
    RunClock,
    check_finite,
    restore_torch_rng,
    torch_rng_state,
    warmup_then_linear_decay,
)
from scrpriors.settings import plain_setting
from scrpriors.training_precision import loss_scaler, training_autocast

logger = logging.getLogger(__name__)

VALIDATION_PAIRS = (24, 8)
"""Held-out room pairs and photograph pairs on which match precision is measured."""
DATA_SETTINGS = (
    "rooms",
    "frames_per_room",
    "first_seed",
    "validation_rooms",
    "width",
    "height",
    "scenes",
    "scene_frames",
    "init_encoder",
)
"""Settings that define the training data and the starting weights; a run resumes only with
the same values."""


@dataclass(frozen=True)
class PretrainResult:
    weights: Path
    """fp16 encoder state dict, loadable by `--encoder`."""
    record: Path
    """JSON record of how the weights were made."""
    step: int
    precision: float
    """Match precision on the held-out room pairs at the last validation."""
    encoder_sha256: str
    """Digest of this process's encoder weights (the same on every process)."""


class _Run:
    """The encoder, the heads and their optimizer, saved and restored together."""

    def __init__(
        self,
        scenes: list[SceneViews],
        config: PretrainConfig,
        processes: Processes,
        initial: tuple[Encoder | None, dict | None],
        device: torch.device,
    ) -> None:
        self.config = config
        self.processes = processes
        initial_encoder, origin = initial
        self.origin = origin
        """Where a fine-tune's starting weights came from (None from He initialisation)."""
        torch.manual_seed(config.seed)  # the heads' initialisation, the same on every process
        self.encoder: Encoder = (random_encoder(config.seed) if initial_encoder is None else initial_encoder).train()
        self.heads = nn.ModuleList(Head(torch.from_numpy(scene.centre).float()) for scene in scenes)
        self.optimizer = torch.optim.AdamW(
            [
                {"params": self.encoder.parameters(), "lr": config.lr, "peak": config.lr},
                {"params": self.heads.parameters(), "lr": config.head_lr, "peak": config.head_lr},
            ],
            weight_decay=config.weight_decay,
        )
        self.scaler = loss_scaler(device)
        self.step = 0
        self.warmup_from = 0
        """The step the learning rates last warmed up from: 0, or where fresh heads joined."""
        self.seconds = 0.0
        self.history: list[dict] = []
        self.sessions: list[dict] = []
        """One entry per invocation that trained this run, restarts included."""
        # Each process draws its own pairs and anchors; the main process draws as a lone one would.
        rank = processes.rank
        self.rng = np.random.default_rng(config.seed if rank == 0 else [config.seed, rank])
        if rank:
            torch.manual_seed(int(np.random.SeedSequence([config.seed, rank]).generate_state(1)[0]))

    def set_learning_rate(self) -> float:
        """Linear warm-up (from the start, or from where fresh heads joined), then linear decay
        to 0 at the last step."""
        factor = warmup_then_linear_decay(self.step, self.config.warmup_steps, self.config.steps, self.warmup_from)
        for group in self.optimizer.param_groups:
            group["lr"] = group["peak"] * factor
        return factor * self.config.lr

    def rng_state(self) -> dict:
        return {"numpy_rng": self.rng.bit_generator.state, **torch_rng_state()}

    def _progress(self, rng_by_rank: list[dict]) -> dict:
        """What both checkpoints keep besides the networks."""
        return {
            "step": self.step,
            "warmup_from": self.warmup_from,
            "seconds": self.seconds,
            "history": self.history,
            "sessions": self.sessions,
            "scaler": self.scaler.state_dict(),
            "rng_by_rank": rng_by_rank,
            "origin": self.origin,
            "data": {name: plain_setting(getattr(self.config, name)) for name in DATA_SETTINGS},
        }

    def state(self, rng_by_rank: list[dict]) -> dict:
        return {
            **self._progress(rng_by_rank),
            "encoder": self.encoder.state_dict(),
            "heads": self.heads.state_dict(),
            "optimizer": self.optimizer.state_dict(),
        }

    def portable_state(self, rng_by_rank: list[dict]) -> dict:
        """The state without the heads (`portable_checkpoint`)."""
        return {
            **self._progress(rng_by_rank),
            "encoder": {name: tensor.detach().cpu().float() for name, tensor in self.encoder.state_dict().items()},
            "encoder_moments": portable_checkpoint.encoder_moments(self.encoder, self.optimizer),
        }

    def restore(self, state: dict) -> None:
        """Continue from `state`, checked beforehand by `_check_resumable`. A checkpoint
        without a loss scale (written on the CPU, in bf16, or before there was one) leaves a
        fresh scale to a run in fp16, and a run that needs none ignores a saved one. A portable
        checkpoint (no heads) leaves the heads as initialised and warms the learning rates up
        again from its step."""
        self.encoder.load_state_dict(state["encoder"])
        if "heads" in state:
            self.heads.load_state_dict(state["heads"])
            self.optimizer.load_state_dict(state["optimizer"])
            self.warmup_from = state.get("warmup_from", 0)
        else:
            portable_checkpoint.restore_encoder_moments(self.encoder, self.optimizer, state["encoder_moments"])
            self.warmup_from = state["step"]
        if self.scaler.is_enabled() and state.get("scaler"):
            self.scaler.load_state_dict(state["scaler"])
        self.step, self.seconds, self.history = state["step"], state["seconds"], state["history"]
        self.sessions = state["sessions"]
        self.origin = state.get("origin")  # as it was when the run began, even if that file has changed since
        rng = state["rng_by_rank"][self.processes.rank]
        self.rng.bit_generator.state = rng["numpy_rng"]
        restore_torch_rng(rng)
        for group, peak in zip(self.optimizer.param_groups, (self.config.lr, self.config.head_lr), strict=True):
            group["peak"] = peak


def _saved_checkpoint(out: Path) -> Path | None:
    """The checkpoint a run in `out` resumes from: the full one, else the portable one."""
    for name in ("checkpoint.pt", portable_checkpoint.FILE_NAME):
        if (out / name).is_file():
            return out / name
    return None


def _check_resumable(checkpoint: Path | None, config: PretrainConfig) -> int | None:
    """The process count of the run saved in `checkpoint` (None when there is none); refused
    unless it was trained on the same data and starting weights. Called before any room is
    rendered or scan read; memory-mapped, so that only these few entries are read."""
    if checkpoint is None:
        return None
    state = torch.load(checkpoint, map_location="cpu", weights_only=True, mmap=True)
    for name, value in state["data"].items():
        if plain_setting(getattr(config, name)) != value:
            raise ValueError(
                f"{checkpoint}: this run was trained with {name} = {value}, not {getattr(config, name)}; "
                f"resume with --{name.replace('_', '-')} {value} or start in a new --out folder"
            )
    return len(state["rng_by_rank"])


def _check_process_count(saved_count: int | None, checkpoint: Path | None, processes: Processes) -> None:
    if saved_count is not None and saved_count != processes.count:
        raise ValueError(
            f"{checkpoint}: this run was trained on {saved_count} process(es), not {processes.count}; resume "
            f"with the same count (torchrun --nproc-per-node {saved_count}, or no torchrun for 1) "
            "or start in a new --out folder"
        )


def _check_finite_everywhere(loss: float, step: int, processes: Processes, device: torch.device) -> None:
    """Stop every process together when the loss is not a number on any of them: a process
    that stopped alone would leave the others waiting in the gradients' all-reduce forever."""
    advice = "a lower --lr or --head-lr, or another --seed"
    losses = distributed.every_value(loss, processes, device)
    for rank, value in enumerate(losses):
        what = "pre-training" if processes.count == 1 else f"pre-training on process {rank} of {processes.count}"
        check_finite(value, step, what, advice)


def _features(encoder: Encoder, pairs: list[Pair], device: torch.device) -> torch.Tensor:
    """(2P, 512, h, w) fp32 features of every pair's two images."""
    images = torch.cat([normalise(image) for pair in pairs for image in (pair.gray_a, pair.gray_b)])
    with training_autocast(device):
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
        if pair.scene >= 0:
            head = run.heads[pair.scene]
            with training_autocast(device):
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
        precision["rooms" if pair.scene >= 0 else "photos"].append(float(match_precision(*features, cells, pixels)))
    encoder.train()
    return {f"precision_{kind}": float(np.mean(values)) for kind, values in precision.items() if values}


def _validation_pairs(rooms: list[SceneViews], config: PretrainConfig) -> list[Pair]:
    rng = np.random.default_rng(config.first_seed)
    size = (config.height, config.width)
    room_pairs = VALIDATION_PAIRS[0] if rooms else 0
    return [scene_pair(rooms, rng, config.max_frame_gap) for _ in range(room_pairs)] + [
        photo_pair(rng, size) for _ in range(VALIDATION_PAIRS[1])
    ]


def _draw_pairs(run: _Run, scenes: list[SceneViews], rooms: range, scans: range) -> list[Pair]:
    """The step's scene pairs (each from the scans with probability --real-share when there
    are both) and photograph pairs."""
    config = run.config
    pools = [scans if not rooms or (scans and run.rng.random() < config.real_share) else rooms
             for _ in range(config.room_pairs)]  # fmt: skip
    pairs = [scene_pair(scenes, run.rng, config.max_frame_gap, among=pool) for pool in pools]
    return pairs + [photo_pair(run.rng, (config.height, config.width)) for _ in range(config.photo_pairs)]


def _command(processes: Processes, arguments: list[str] | None) -> str | None:
    if arguments is None:
        return None
    launcher = ["torchrun", f"--nproc-per-node={processes.count}", "-m", "scrpriors"] if processes.count > 1 else []
    return shlex.join([*(launcher or ["scrpriors"]), *arguments])


def _new_session(run: _Run, config: PretrainConfig, device: torch.device, arguments: list[str] | None) -> dict:
    """The record of this invocation: how it was run, from which step, on which schedule."""
    return {
        "command": _command(run.processes, arguments),
        "date": str(date.today()),
        "machine": f"{platform.processor() or platform.machine()}, {torch.get_num_threads()} threads",
        "torch": str(torch.__version__),
        "device": str(device),
        "processes": run.processes.count,
        "from_step": run.step,
        "to_step": run.step,
        "wall_time_hours": 0.0,
        "schedule": {
            "lr": config.lr,
            "head_lr": config.head_lr,
            "warmup_steps": config.warmup_steps,
            "steps": config.steps,
            "shape": "linear warm-up, then linear decay to 0 at 'steps'",
        },
        "config": {name: plain_setting(value) for name, value in asdict(config).items()},
    }


def _initial_encoder(config: PretrainConfig) -> tuple[Encoder | None, dict | None]:
    """The weights a fine-tune starts from, with where they came from (the record written
    beside them, so that the chain of runs behind the final weights stays complete)."""
    if config.init_encoder is None:
        return None, None
    path = encoder_file(config.init_encoder)
    if not path.is_file():
        raise FileNotFoundError(
            f"--init-encoder {config.init_encoder}: no such file; pass scrpriors (the shipped weights) or an "
            "encoder.pt written by pretrain-encoder"
        )
    encoder, identity = load_encoder(config.init_encoder)
    record_path = path.with_suffix(".json")
    record = json.loads(record_path.read_text()) if record_path.is_file() else None
    return encoder, {"source": identity.source, "sha256": identity.sha256, "record": record}


def _record(run: _Run, scenes: list[SceneViews], config: PretrainConfig) -> dict:
    scans = [
        {"folder": scene.name, "layout": detect_layout(Path(scene.name)), "views": len(scene.gray)}
        for scene in scenes[config.rooms :]
    ]
    return {
        "what": "ACE-architecture encoder pre-trained by scrpriors (fp16 state dict, ACE key names)",
        "command": run.sessions[-1]["command"],
        "steps": run.step,
        "wall_time_hours": round(run.seconds / 3600, 3),
        "data": {
            "procedural_rooms": config.rooms,
            "room_seeds": [config.first_seed, config.first_seed + config.rooms - 1] if config.rooms else [],
            "frames_per_room": config.frames_per_room,
            "real_scans": scans,
            "real_share": config.real_share if scans and config.rooms else float(bool(scans)),
            "image_size": [config.width, config.height],
            "photographs": list(PHOTOS),
            "seven_scenes_used": any(scan["layout"] in SEVEN_SCENES_LAYOUTS for scan in scans),
        },
        "config": {name: plain_setting(value) for name, value in asdict(config).items()},
        "validation": run.history[-1] if run.history else None,
        "validation_at_start": run.history[0] if run.history else None,
        "runs": run.sessions,
        "initialised_from": run.origin,
    }


def _save(run: _Run, out: Path, scenes: list[SceneViews], config: PretrainConfig) -> Path:
    """Write checkpoint, weights and record on the main process; every process must call it."""
    rng_by_rank = distributed.gather(run.rng_state(), run.processes)
    digests = distributed.gather(weights_digest(run.encoder), run.processes)
    if len(set(digests)) > 1:
        raise RuntimeError(f"the {len(digests)} processes hold different encoder weights at step {run.step}")
    if not run.processes.is_main:
        return out / "encoder.pt"
    write_atomically(out / "checkpoint.pt", lambda path: torch.save(run.state(rng_by_rank), path))
    portable = run.portable_state(rng_by_rank)
    write_atomically(out / portable_checkpoint.FILE_NAME, lambda path: torch.save(portable, path))
    weights = {name: tensor.half() for name, tensor in run.encoder.state_dict().items()}
    write_atomically(out / "encoder.pt", lambda path: torch.save(weights, path))
    write_text_atomically(out / "encoder.json", json.dumps(_record(run, scenes, config), indent=2) + "\n")
    return out / "encoder.pt"


def pretrain_encoder(
    out: Path, config: PretrainConfig, device: torch.device, arguments: list[str] | None = None
) -> PretrainResult:
    """Train (or resume training) in `out`; writes checkpoint.pt, its portable copy without the
    heads (`portable_checkpoint`), encoder.pt and encoder.json. A run resumes from checkpoint.pt,
    or from the portable copy alone, with fresh heads.

    Under `torchrun` every process runs this; they train one model together. `arguments`
    (those after `scrpriors`) make the record's command; None when called from Python."""
    out = Path(out)
    check_output_file(out / "checkpoint.pt", "the run's checkpoints")
    if config.width % OUTPUT_STRIDE or config.height % OUTPUT_STRIDE:
        raise ValueError(
            f"--width and --height must be multiples of {OUTPUT_STRIDE}, not {config.width}x{config.height}"
        )
    # The saved run is compared first: a refused resume renders and reads nothing.
    saved = _saved_checkpoint(out)
    saved_count = _check_resumable(saved, config)
    scan_frames = select_scan_frames(config.scenes, config)
    initial = _initial_encoder(config)
    processes, device = distributed.join(device)
    try:
        _check_process_count(saved_count, saved, processes)
        return _train(out, saved, config, device, processes, scan_frames, initial, arguments)
    finally:
        distributed.leave(processes)


def _train(
    out: Path,
    checkpoint: Path | None,
    config: PretrainConfig,
    device: torch.device,
    processes: Processes,
    scan_frames: dict,
    initial: tuple[Encoder | None, dict | None],
    arguments: list[str] | None,
) -> PretrainResult:
    seeds = list(range(config.first_seed, config.first_seed + config.rooms))
    first_held_out = config.first_seed + config.rooms
    # The main process renders and reads first, so that the others find everything cached.
    if not processes.is_main:
        distributed.barrier(processes)
    rooms = load_rooms(out / "views", seeds, config)
    held_out = load_rooms(out / "views", list(range(first_held_out, first_held_out + config.validation_rooms)), config)
    scenes = rooms + read_scans(scan_frames, out / "views", config)
    if processes.is_main:
        distributed.barrier(processes)
    room_range, scan_range = range(len(rooms)), range(len(rooms), len(scenes))
    validation = _validation_pairs(held_out, config)
    run = _Run(scenes, config, processes, initial, device)
    # On the device before restoring, so that the optimizer's saved moments follow the
    # parameters there, whichever device the checkpoint was written on.
    run.encoder.to(device, memory_format=torch.channels_last)
    run.heads.to(device)
    if checkpoint is not None:  # the one `_check_resumable` accepted
        run.restore(torch.load(checkpoint, map_location="cpu", weights_only=True))
        logger.info("resuming from step %d of %d (%s)", run.step, config.steps, checkpoint)
    if not run.history and processes.is_main:
        run.history.append({"step": 0, **_validate(run.encoder, validation, device)})
    run.sessions.append(_new_session(run, config, device, arguments))
    if checkpoint is not None and checkpoint.name == portable_checkpoint.FILE_NAME:
        run.sessions[-1]["heads"] = (
            f"fresh: resumed from {portable_checkpoint.FILE_NAME}, which keeps none; the learning rates warmed up "
            f"again over {config.warmup_steps} steps from step {run.step}"
        )
    clock = RunClock(run.seconds, config.checkpoint_minutes, config.max_minutes)
    parameters = [*run.encoder.parameters(), *run.heads.parameters()]
    bar = progress(config.steps, "pretrain", "step", initial=run.step, leave=True, shown=processes.is_main)

    saved = False

    def save() -> None:
        nonlocal saved
        saved = True
        run.seconds = clock.saved()
        run.sessions[-1]["to_step"] = run.step
        run.sessions[-1]["wall_time_hours"] = round((run.seconds - clock.seconds_before) / 3600, 3)
        _save(run, out, scenes, config)

    try:
        while run.step < config.steps:
            lr = run.set_learning_rate()
            pairs = _draw_pairs(run, scenes, room_range, scan_range)
            descriptor, coordinate = _step_losses(run, pairs, device)
            loss = descriptor + config.coordinate_weight * coordinate
            _check_finite_everywhere(loss.item(), run.step, processes, device)
            run.optimizer.zero_grad(set_to_none=True)
            # Scaled gradients are averaged: every process then finds the same infinities,
            # and skips the same steps with the same scale.
            run.scaler.scale(loss).backward()
            distributed.average_gradients(parameters, processes)
            run.scaler.step(run.optimizer)
            run.scaler.update()
            run.step += 1
            bar.update()
            if run.step % 50 == 0 and processes.is_main:
                bar.set_postfix(descriptor=f"{descriptor.item():.3f}", coordinate_m=f"{coordinate.item():.3f}")
                logger.info(
                    "step %d lr %.2e descriptor %.4f coordinate %.4f m",
                    run.step,
                    lr,
                    descriptor.item(),
                    coordinate.item(),
                )
            if (run.step % config.validate_every == 0 or run.step == config.steps) and processes.is_main:
                losses = {"descriptor_loss": descriptor.item(), "coordinate_m": coordinate.item()}
                run.history.append({"step": run.step, **losses, **_validate(run.encoder, validation, device)})
                logger.info("validation %s", run.history[-1])
            checkpoint_due, out_of_time = distributed.main_decides(
                (clock.checkpoint_due(), clock.out_of_time()), processes, device
            )
            if checkpoint_due or out_of_time or run.step == config.steps:
                save()
                if out_of_time:
                    logger.warning("stopping at step %d after --max-minutes; run again to resume", run.step)
                    break
    except KeyboardInterrupt:
        # Several processes cannot agree on a checkpoint once interrupted: they keep the last one.
        if processes.count == 1:
            save()
        raise
    bar.close()
    if not saved:
        # A finished run started again writes only what is missing, decided by one process for all.
        (missing,) = distributed.main_decides((not (out / "encoder.pt").is_file(),), processes, device)
        if missing:
            save()
    latest = run.history[-1] if run.history else {}
    precision = latest.get("precision_rooms", 0.0)
    return PretrainResult(out / "encoder.pt", out / "encoder.json", run.step, precision, weights_digest(run.encoder))
