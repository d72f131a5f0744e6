"""`train-diffusion-prior`: fit the PVCNN2 noise estimator to indoor point clouds; resumable."""

from __future__ import annotations

import logging
import platform
import shlex
import sys
from dataclasses import asdict, dataclass
from datetime import date
from pathlib import Path

import numpy as np
import torch

from scrpriors.atomic import write_atomically
from scrpriors.nets.diffusion import Diffusion
from scrpriors.nets.pvcnn import PVCNN2
from scrpriors.output_paths import check_output_file
from scrpriors.prior_models.diffusion_model import save_diffusion_model
from scrpriors.prior_models.point_clouds import find_point_clouds, load_centred, training_sample
from scrpriors.progress import progress, track
from scrpriors.resumable import (
    RunClock,
    check_finite,
    restore_torch_rng,
    torch_rng_state,
    warmup_then_linear_decay,
)
from scrpriors.settings import check_settings, setting
from scrpriors.training_precision import loss_scaler, training_autocast

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class DiffusionTrainConfig:
    """How `train-diffusion-prior` trains."""

    width: float = setting(0.5, "PVCNN2 channel width relative to the paper's (1.0: 27.6M parameters)", above=0)
    steps: int = setting(20_000, "optimisation steps; the learning rate decays linearly to 0 at this step", minimum=1)
    batch_size: int = setting(4, "point clouds per step (the paper: 16)", minimum=1)
    points: int = setting(5120, "points per cloud", minimum=16)
    lr: float = setting(2e-4, "peak learning rate (AdamW)", above=0)
    warmup_steps: int = setting(1000, "steps of linear learning-rate warm-up", minimum=1)
    grad_clip: float = setting(10.0, "gradient norm clipping", above=0)
    checkpoint_minutes: float = setting(10.0, "minutes between checkpoints", above=0)
    max_minutes: float | None = setting(None, "stop (after a checkpoint) once this many minutes have passed", minimum=0)
    seed: int = setting(0, "seed of initialisation, sampling and augmentation", minimum=0)

    def __post_init__(self) -> None:
        check_settings(self)


@dataclass(frozen=True)
class DiffusionTrainResult:
    prior: Path
    step: int
    loss: float
    """Mean denoising loss over the last 100 steps."""


def _learning_rate(step: int, config: DiffusionTrainConfig) -> float:
    return config.lr * warmup_then_linear_decay(step, config.warmup_steps, config.steps)


def _record(sources: list[Path], config: DiffusionTrainConfig, state: dict) -> dict:
    return {
        "what": "PVCNN2 noise estimator of a DDPM (T = 200, linear betas 1e-4..0.05) over indoor point clouds",
        "command": shlex.join(["scrpriors", *sys.argv[1:]]),
        "clouds": len(sources),
        "sources": sorted({str(p.parent) for p in sources})[:20],
        "steps": state["step"],
        "wall_time_hours": round(state["seconds"] / 3600, 3),
        "loss_last_100": float(np.mean(state["losses"][-100:])) if state["losses"] else None,
        "machine": f"{platform.processor() or platform.machine()}, {torch.get_num_threads()} threads",
        "torch": str(torch.__version__),
        "date": str(date.today()),
        "config": asdict(config),
    }


def _check_resumable(checkpoint: Path, config: DiffusionTrainConfig) -> None:
    """Refuse to resume a run of another network width; memory-mapped, so that only the
    width is read."""
    if not checkpoint.is_file():
        return
    saved = torch.load(checkpoint, map_location="cpu", weights_only=True, mmap=True)
    if saved["width"] != config.width:
        raise ValueError(
            f"{checkpoint}: trained with --width {saved['width']}, not {config.width}; resume with "
            f"--width {saved['width']} or start in a new --out folder"
        )


def train_diffusion_prior(
    sources: list[Path], out: Path, config: DiffusionTrainConfig, device: torch.device
) -> DiffusionTrainResult:
    """Train (or resume) in `out`: checkpoint.pt, and prior.pt loadable by `--diffusion-prior`."""
    out = Path(out)
    checkpoint = check_output_file(out / "checkpoint.pt", "the run's checkpoints")
    _check_resumable(checkpoint, config)  # before the clouds are read: a refused resume reads none
    files = find_point_clouds(sources)
    rng = np.random.default_rng(config.seed)
    clouds = [load_centred(path, rng) for path in track(files, desc="point clouds", unit="cloud")]
    logger.info("%d point clouds, %d points in all", len(clouds), sum(map(len, clouds)))
    torch.manual_seed(config.seed)
    model = PVCNN2(width=config.width).to(device).train()
    diffusion = Diffusion().to(device)
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr)
    scaler = loss_scaler(device)
    state = {"step": 0, "seconds": 0.0, "losses": []}
    if checkpoint.is_file():
        saved = torch.load(checkpoint, map_location="cpu", weights_only=True)
        model.load_state_dict(saved["model"])
        optimizer.load_state_dict(saved["optimizer"])
        if scaler.is_enabled() and saved.get("scaler"):
            scaler.load_state_dict(saved["scaler"])
        rng.bit_generator.state = saved["numpy_rng"]
        restore_torch_rng(saved)
        state = saved["state"]
        logger.info("resuming from step %d of %d (%s)", state["step"], config.steps, checkpoint)
    clock = RunClock(state["seconds"], config.checkpoint_minutes, config.max_minutes)

    def save() -> None:
        state["seconds"] = clock.saved()
        payload = {
            "width": config.width,
            "model": model.state_dict(),
            "optimizer": optimizer.state_dict(),
            "scaler": scaler.state_dict(),
            "numpy_rng": rng.bit_generator.state,
            **torch_rng_state(),
            "state": state,
        }
        write_atomically(checkpoint, lambda path: torch.save(payload, path))
        save_diffusion_model(out / "prior.pt", model, _record(files, config, state))

    bar = progress(config.steps, "diffusion prior", "step", initial=state["step"], leave=True)
    try:
        while state["step"] < config.steps:
            for group in optimizer.param_groups:
                group["lr"] = _learning_rate(state["step"], config)
            batch = np.stack(
                [
                    training_sample(clouds[rng.integers(len(clouds))], config.points, rng)
                    for _ in range(config.batch_size)
                ]
            )
            with training_autocast(device):
                loss = diffusion.loss(model, torch.from_numpy(batch).to(device))
            loss_value = loss.item()
            check_finite(loss_value, state["step"], "diffusion prior training", "a lower --lr or --grad-clip")
            optimizer.zero_grad(set_to_none=True)
            scaler.scale(loss).backward()
            scaler.unscale_(optimizer)  # clip the true gradients, not the scaled ones
            torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
            scaler.step(optimizer)
            scaler.update()
            state["step"] += 1
            state["losses"].append(loss_value)
            bar.update()
            if state["step"] % 50 == 0:
                recent = float(np.mean(state["losses"][-50:]))
                bar.set_postfix(loss=f"{recent:.4f}")
                logger.info("step %d loss %.4f", state["step"], recent)
            out_of_time = clock.out_of_time()
            if clock.checkpoint_due() or out_of_time or state["step"] == config.steps:
                save()
                if out_of_time:
                    logger.warning("stopping at step %d after --max-minutes; run again to resume", state["step"])
                    break
    except KeyboardInterrupt:
        save()
        raise
    bar.close()
    if not (out / "prior.pt").is_file():
        save()
    recent = float(np.mean(state["losses"][-100:])) if state["losses"] else float("nan")
    return DiffusionTrainResult(out / "prior.pt", state["step"], recent)
