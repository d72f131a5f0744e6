"""`train-depth-network`: the depth network trained on procedural rooms (exact metric depth)
and any real RGB-D scans, resumable; a decoder on the frozen encoder's features (the default)
or a network that sees the image (`--network image`).

Every training view is prepared once, in `variants` versions (the frame, then flipped and
photometrically jittered copies): for a decoder, the encoder is frozen, so the views are
encoded once and a step costs the decoder only; for an image network, the normalised images
are kept.
"""

from __future__ import annotations

import hashlib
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
from scrpriors.monodepth.config import DepthTrainConfig
from scrpriors.monodepth.network import KINDS, save_depth_network
from scrpriors.nets.depth_decoder import depth_loss, metric_depth_and_scale
from scrpriors.nets.encoder import SHIPPED, EncoderIdentity, for_inference, load_encoder, load_recorded_encoder
from scrpriors.nets.features_contract import OUTPUT_STRIDE
from scrpriors.nets.image_input import normalise
from scrpriors.output_paths import check_output_file
from scrpriors.pretrain.real_scenes import read_scans, select_scan_frames
from scrpriors.pretrain.views import SceneViews, load_rooms
from scrpriors.progress import progress
from scrpriors.resumable import RunClock, check_finite, restore_torch_rng, torch_rng_state, warmup_then_linear_decay
from scrpriors.runtime import inference_context
from scrpriors.settings import plain_setting
from scrpriors.training_precision import loss_scaler, training_autocast

logger = logging.getLogger(__name__)

DATA_SETTINGS = ("rooms", "frames_per_room", "first_seed", "validation_rooms", "scenes", "scene_frames", "variants",
                 "min_focal_ratio", "max_focal_ratio", "network", "decoder_width")
"""Settings that define the data and the network; a run resumes only with the same values."""
JITTER = {"gain": (0.6, 1.4), "contrast": (0.7, 1.3), "gamma": (0.7, 1.4)}
"""Ranges of the photometric jitter of the encoded variants after the first: lighting the
renderer does not vary."""


@dataclass
class EncodedViews:
    features_nchw: torch.Tensor
    """(N, 512, h, w) fp16 encoder features, or for an image network (N, 1, H, W) fp16 normalised images."""
    depth_nhw: torch.Tensor
    """(N, h, w) true depth at the cells' pixels, metres, 0 = none."""
    focal_n: torch.Tensor
    """(N,) focal length of each view, pixels."""


@dataclass(frozen=True)
class DepthTrainResult:
    weights: Path
    record: Path
    step: int
    validation: dict[str, float]
    """Depth error on the held-out rooms at the last check."""


def _jittered(gray_hw: np.ndarray, depth_hw: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    if rng.random() < 0.5:
        gray_hw, depth_hw = gray_hw[:, ::-1], depth_hw[:, ::-1]
    gray = gray_hw.astype(np.float32) / 255.0
    gray = gray ** rng.uniform(*JITTER["gamma"]) * rng.uniform(*JITTER["gain"])
    gray = (gray - gray.mean()) * rng.uniform(*JITTER["contrast"]) + gray.mean()
    return np.clip(gray, 0.0, 1.0).astype(np.float32), np.ascontiguousarray(depth_hw)


def encode_views(scenes: list[SceneViews], encoder, variants: int, device: torch.device, seed: int,
                 desc: str) -> EncodedViews:
    """Every view of `scenes` encoded in `variants` versions (the first unchanged); `encoder`
    None keeps the normalised images (an image network's input)."""
    rng = np.random.default_rng(seed)
    features, depths, focals = [], [], []
    total = sum(len(scene.gray) for scene in scenes) * variants
    bar = progress(total, desc, "view")
    centre = OUTPUT_STRIDE // 2
    with inference_context(device):
        for scene in scenes:
            for frame in range(len(scene.gray)):
                for variant in range(variants):
                    gray, depth = scene.gray[frame], scene.depth[frame].astype(np.float32)
                    if variant == 0:
                        gray = gray.astype(np.float32) / 255.0
                    else:
                        gray, depth = _jittered(gray, depth, rng)
                    image = normalise(gray).to(device, memory_format=torch.channels_last)
                    feature_map = (image if encoder is None else encoder(image))[0]
                    features.append(feature_map.half().cpu())
                    depths.append(torch.from_numpy(depth[centre::OUTPUT_STRIDE, centre::OUTPUT_STRIDE].copy()))
                    focals.append(float(scene.intrinsics_f4[frame, 0]))
                    bar.update()
    bar.close()
    return EncodedViews(torch.stack(features), torch.stack(depths), torch.tensor(focals, dtype=torch.float32))


def _encoded(folder: Path, scenes: list[SceneViews], encoder, encoder_sha256: str | None, variants: int,
             device: torch.device, seed: int) -> EncodedViews:
    """The scenes' encoded views (images for an image network: `encoder` None), encoded once and
    kept in `folder` for a resumed run."""
    key = repr(([s.name for s in scenes], [len(s.gray) for s in scenes], variants, seed, encoder_sha256 or "images"))
    path = folder / f"encoded-{hashlib.sha256(key.encode()).hexdigest()[:12]}.pt"
    if path.is_file():
        return EncodedViews(**torch.load(path, map_location="cpu", weights_only=True))
    views = encode_views(scenes, encoder, variants, device, seed, f"encode {len(scenes)} scenes")
    write_atomically(path, lambda tmp: torch.save(asdict(views), tmp))
    return views


def depth_errors(network: nn.Module, views: EncodedViews, device: torch.device) -> dict[str, float]:
    """Abs Rel of the metric depth and after per-image median scaling, and delta < 1.25, at the cells."""
    metric, scaled, within = [], [], []
    network.eval()
    with torch.no_grad():
        for start in range(0, len(views.focal_n), 16):
            rows = slice(start, start + 16)
            output = network(views.features_nchw[rows].to(device).float(), views.focal_n[rows].to(device))
            depth, _, _ = metric_depth_and_scale(output, views.focal_n[rows].to(device))
            for predicted, truth in zip(depth.cpu(), views.depth_nhw[rows], strict=True):
                valid = truth > 0
                if not valid.any():
                    continue
                p, t = predicted[valid].double(), truth[valid].double()
                metric.append(((p - t).abs() / t).mean())
                median_scaled = p * (t.median() / p.median())
                scaled.append(((median_scaled - t).abs() / t).mean())
                within.append((torch.maximum(p / t, t / p) < 1.25).double().mean())
    network.train()
    return {"abs_rel": float(torch.stack(metric).mean()), "abs_rel_median_scaled": float(torch.stack(scaled).mean()),
            "delta1": float(torch.stack(within).mean())}


class _Run:
    """Network, optimizer and history, saved and restored together."""

    def __init__(self, config: DepthTrainConfig, device: torch.device) -> None:
        torch.manual_seed(config.seed)
        self.network = KINDS[config.network](config.decoder_width).to(device)
        self.optimizer = torch.optim.AdamW(self.network.parameters(), lr=config.lr, weight_decay=config.weight_decay)
        self.scaler = loss_scaler(device)
        self.step = 0
        self.seconds = 0.0
        self.history: list[dict] = []
        self.sessions: list[dict] = []
        self.encoder_sha256: str | None = None
        """The digest of the encoder a decoder trains on, kept by a resumed run whatever ships since."""

    def state(self, config: DepthTrainConfig) -> dict:
        return {"network": self.network.state_dict(), "optimizer": self.optimizer.state_dict(),
                "scaler": self.scaler.state_dict(), "step": self.step, "encoder_sha256": self.encoder_sha256,
                "seconds": self.seconds, "history": self.history, "sessions": self.sessions,
                "data": {name: plain_setting(getattr(config, name)) for name in DATA_SETTINGS}, **torch_rng_state()}

    def restore(self, state: dict, config: DepthTrainConfig, path: Path) -> None:
        changed = [name for name in DATA_SETTINGS if state["data"].get(name) != plain_setting(getattr(config, name))]
        if changed:
            raise ValueError(
                f"{path}: written by a run with other {', '.join('--' + n.replace('_', '-') for n in changed)}; "
                "resume with the same settings or choose a new --out"
            )
        self.network.load_state_dict(state["network"])
        self.optimizer.load_state_dict(state["optimizer"])
        if self.scaler.is_enabled() and state.get("scaler"):
            self.scaler.load_state_dict(state["scaler"])
        self.step, self.seconds = state["step"], state["seconds"]
        self.history, self.sessions = state["history"], state["sessions"]
        self.encoder_sha256 = state.get("encoder_sha256")
        restore_torch_rng(state)


def _record(run: _Run, config: DepthTrainConfig, scans: list[SceneViews], encoder_sha256: str | None) -> dict:
    layouts = [detect_layout(Path(scan.name)) for scan in scans]
    what = {"decoder": "a depth decoder on the shipped encoder", "image": "a network on the gray image"}[config.network]
    return {
        "what": f"scrpriors depth network: {what} (metric depth and Laplace scale)",
        "command": run.sessions[-1]["command"] if run.sessions else None,
        "steps": run.step,
        "wall_time_hours": round(run.seconds / 3600, 3),
        "encoder_sha256": encoder_sha256,
        "data": {
            "procedural_rooms": config.rooms,
            "room_seeds": [config.first_seed, config.first_seed + config.rooms - 1] if config.rooms else [],
            "frames_per_room": config.frames_per_room,
            "real_scans": [{"folder": s.name, "layout": layout, "views": len(s.gray)}
                           for s, layout in zip(scans, layouts, strict=True)],
            "image_size": [config.width, config.height],
            "seven_scenes_used": any(layout in SEVEN_SCENES_LAYOUTS for layout in layouts),
        },
        "config": {name: plain_setting(value) for name, value in asdict(config).items()},
        "validation": run.history[-1] if run.history else None,
        "validation_at_start": run.history[0] if run.history else None,
        "runs": run.sessions,
    }


def _new_session(run: _Run, config: DepthTrainConfig, device: torch.device, arguments: list[str] | None) -> dict:
    return {
        "command": None if arguments is None else shlex.join(["scrpriors", *arguments]),
        "date": str(date.today()),
        "machine": f"{platform.processor() or platform.machine()}, {torch.get_num_threads()} threads",
        "torch": str(torch.__version__),
        "device": str(device),
        "from_step": run.step,
        "to_step": run.step,
        "wall_time_hours": 0.0,
        "config": {name: plain_setting(value) for name, value in asdict(config).items()},
    }


def _batch(views: EncodedViews, size: int, generator: torch.Generator, device: torch.device):
    pick = torch.randint(len(views.focal_n), (size,), generator=generator)
    return (views.features_nchw[pick].to(device).float(), views.focal_n[pick].to(device),
            views.depth_nhw[pick].to(device))


def train_depth_network(out: Path, config: DepthTrainConfig, device: torch.device,
                        arguments: list[str] | None = None) -> DepthTrainResult:
    """Train (or resume training) in `out`; writes checkpoint.pt, depth.pt and depth.json."""
    out = Path(out)
    check_output_file(out / "checkpoint.pt", "the run's checkpoints")
    scan_frames = select_scan_frames(config.scenes, config)
    run = _Run(config, device)
    checkpoint = out / "checkpoint.pt"
    if checkpoint.is_file():
        run.restore(torch.load(checkpoint, map_location="cpu", weights_only=True), config, checkpoint)
        logger.info("resuming from step %d of %d (%s)", run.step, config.steps, checkpoint)
    encoder = None
    if config.network == "decoder":
        if run.encoder_sha256 is None:
            encoder, identity = load_encoder(SHIPPED)
            run.encoder_sha256 = identity.sha256
        else:
            encoder = load_recorded_encoder(EncoderIdentity(SHIPPED, run.encoder_sha256))
        encoder = for_inference(encoder, device)
    encoder_sha256 = run.encoder_sha256
    seeds = list(range(config.first_seed, config.first_seed + config.rooms))
    held_out_seeds = list(range(seeds[-1] + 1 if seeds else config.first_seed,
                                (seeds[-1] + 1 if seeds else config.first_seed) + config.validation_rooms))
    rooms = load_rooms(out / "views", seeds, config)
    scans = read_scans(scan_frames, out / "views", config)
    training = _encoded(out / "views", rooms + scans, encoder, encoder_sha256, config.variants, device, config.seed)
    held_out_rooms = load_rooms(out / "views", held_out_seeds, config)
    held_out = _encoded(out / "views", held_out_rooms, encoder, encoder_sha256, 1, device, 0)
    del encoder
    if not run.history and held_out_seeds:
        run.history.append({"step": 0, **depth_errors(run.network, held_out, device)})
    run.sessions.append(_new_session(run, config, device, arguments))
    clock = RunClock(run.seconds, config.checkpoint_minutes, config.max_minutes)
    generator = torch.Generator().manual_seed(config.seed * 7919 + run.step)

    def save() -> None:
        run.seconds = clock.saved()
        run.sessions[-1]["to_step"] = run.step
        run.sessions[-1]["wall_time_hours"] = round((run.seconds - clock.seconds_before) / 3600, 3)
        write_atomically(checkpoint, lambda path: torch.save(run.state(config), path))
        save_depth_network(out / "depth.pt", run.network, encoder_sha256)
        write_text_atomically(out / "depth.json", json.dumps(_record(run, config, scans, encoder_sha256), indent=2)
                              + "\n")

    bar = progress(config.steps, "depth network", "step", initial=run.step, leave=True)
    run.network.train()
    while run.step < config.steps:
        factor = warmup_then_linear_decay(run.step, config.warmup_steps, config.steps)
        for group in run.optimizer.param_groups:
            group["lr"] = config.lr * factor
        features, focal, truth = _batch(training, config.batch_size, generator, device)
        with training_autocast(device):
            output = run.network(features, focal)
        loss = depth_loss(output.float(), focal, truth)
        check_finite(loss.item(), run.step, "depth-network training", "a lower --lr or another --seed")
        run.optimizer.zero_grad(set_to_none=True)
        run.scaler.scale(loss).backward()
        run.scaler.step(run.optimizer)
        run.scaler.update()
        run.step += 1
        bar.update()
        if run.step % 50 == 0:
            bar.set_postfix(loss=f"{loss.item():.3f}")
        if held_out_seeds and (run.step % config.validate_every == 0 or run.step == config.steps):
            run.history.append({"step": run.step, "loss": loss.item(), **depth_errors(run.network, held_out, device)})
            logger.info("validation %s", run.history[-1])
        if clock.checkpoint_due() or clock.out_of_time() or run.step == config.steps:
            save()
            if clock.out_of_time() and run.step < config.steps:
                logger.warning("stopping at step %d after --max-minutes; run again to resume", run.step)
                break
    bar.close()
    if not (out / "depth.pt").is_file():
        save()
    return DepthTrainResult(out / "depth.pt", out / "depth.json", run.step, run.history[-1] if run.history else {})
