"""`demo`: a procedural room mapped from few views with and without a prior, relocalized, reported."""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch

from scrpriors.atomic import write_text_atomically
from scrpriors.data import Scene, load_scene
from scrpriors.data.synthetic.generate import SynthConfig, synthesize_scene
from scrpriors.eval import figures
from scrpriors.eval.depth_evaluation import evaluate_depth
from scrpriors.eval.metrics import THRESHOLDS, threshold_label
from scrpriors.eval.scene_coordinates import camera_depth, measured_coordinates
from scrpriors.localize.localizer import LocalizationResult, LocalizeConfig, ScenePredictor, localize_scene
from scrpriors.mapping.config import config_from_preset, default_preset
from scrpriors.mapping.priors import PRIORS
from scrpriors.mapping.trainer import map_scene
from scrpriors.monodepth.network import load_depth_network
from scrpriors.nets.encoder import SHIPPED
from scrpriors.nets.features_contract import OUTPUT_STRIDE
from scrpriors.output_paths import check_output_folder
from scrpriors.runtime import resolve_device
from scrpriors.settings import check_settings, option_name, setting

logger = logging.getLogger(__name__)

DEMO_SCENE = SynthConfig(width=640, height=480, layout="rectangle", gaze="inward")
"""One room seen across from its edges at full resolution: a two-room loop of close-up
walls at 320x240 was not fitted by a map within the demo's time (docs/results.md)."""


ITERATIONS = {"cpu": 2500, "cpu-fp32": 1000}
"""Mapping iterations per map of each preset the demo is measured with: in fp32 on 2 AVX2 cores
2,500 would take the demo past 40 minutes; 1,000 keeps it near 20 (docs/results.md, "The demo")."""

MAPPING_BATCH = config_from_preset("cpu").batch_size
"""Features per mapping iteration of the `cpu` preset, and of `cpu-fp32`, which keeps its batch."""


@dataclass(frozen=True)
class DemoConfig:
    """What `demo` generates, maps and reports."""

    seed: int = setting(0, "room to generate (the fixed default makes the demo reproducible)", minimum=0)
    mapping_frames: int = setting(
        15, "frames of the mapping trajectory, spread over one loop (few: the case priors are for)", minimum=2
    )
    query_frames: int = setting(60, "frames of the query trajectory (a path has two ends: at least 2)", minimum=2)
    prior: str = setting(
        "rgbd-laplace",
        "prior of the second map (the first has none); RGB-D priors use the rendered depth",
        choices=tuple(p for p in PRIORS if p != "none"),
    )
    preset: str | None = setting(
        None,
        "mapping preset; default: cpu-fp32 on a CPU without bf16 in hardware and no GPU (as `map` chooses), "
        "else cpu",
        choices=tuple(ITERATIONS),
    )
    iterations: int | None = setting(
        None, "mapping iterations per map; default: 2500 with the cpu preset, 1000 with cpu-fp32", minimum=1
    )
    buffer_size: int = setting(
        256_000, "training buffer features per map (at least one mapping batch)", minimum=MAPPING_BATCH
    )

    def __post_init__(self) -> None:
        check_settings(self)


def with_machine_defaults(config: DemoConfig) -> DemoConfig:
    """`config` with the preset and iterations this machine gets where they were left to the default."""
    preset = config.preset
    if preset is None:
        preset = "cpu-fp32" if default_preset(torch.cuda.is_available()) == "cpu-fp32" else "cpu"
    return replace(config, preset=preset, iterations=config.iterations or ITERATIONS[preset])


@dataclass
class MethodRun:
    name: str
    map_path: Path
    map_seconds: float
    located: LocalizationResult
    mapping_depth: dict[str, float]
    """Depth error of the map's predictions in the frames it was made from (evaluate-depth's
    metrics): where too few views leave depth along each ray free and a prior constrains it."""
    query_depth: dict[str, float]
    """The same in the query frames."""


def _map_and_localize(
    name: str, prior: str, mapping: Scene, queries: Scene, out: Path, config: DemoConfig
) -> MethodRun:
    map_path = out / "maps" / f"{prior}.map.pt"
    mapping_config = config_from_preset(
        config.preset, prior=prior, iterations=config.iterations, buffer_size=config.buffer_size, seed=config.seed
    )
    timing = map_path.with_suffix(".seconds.txt")
    if not map_path.exists():
        logger.info("mapping %d frames with prior %s ...", len(mapping), prior)
        start = time.perf_counter()
        map_scene(mapping, map_path, mapping_config)
        write_text_atomically(timing, f"{time.perf_counter() - start:.1f}\n")
    seconds = float(timing.read_text()) if timing.is_file() else float("nan")
    located = localize_scene(map_path, queries, LocalizeConfig(), out / "poses" / f"{prior}.txt")
    return MethodRun(
        name, map_path, seconds, located, evaluate_depth(map_path, mapping).map, evaluate_depth(map_path, queries).map
    )


def _cloud(predictor: ScenePredictor, frames) -> tuple[np.ndarray, np.ndarray]:
    points, errors = [], []
    for frame in frames:
        pixels, coords, intrinsics = predictor.predict(frame)
        measured, valid = measured_coordinates(frame, pixels, intrinsics)
        points.append(coords[valid])
        errors.append(np.linalg.norm(coords[valid] - measured[valid], axis=1))
    return np.concatenate(points), np.concatenate(errors)


def _summary(runs: list[MethodRun], scene_folder: Path, figure_names: list[str], config: DemoConfig,
             network_depth: tuple[dict[str, float], dict[str, float]]) -> str:
    labels = [threshold_label(m, d) for m, d in THRESHOLDS]
    lines = [
        "# scrpriors demo",
        "",
        f"A procedural room (seed {config.seed}, `{scene_folder.name}/scene.txt`) seen from few views: "
        f"{config.mapping_frames} mapping frames spread over one loop round it and {config.query_frames} query "
        f"frames on another, at {DEMO_SCENE.width}x{DEMO_SCENE.height}, mapped with the `{config.preset}` preset at "
        f"{config.iterations} iterations, relocalized with RANSAC + PnP at 10 px.",
        "",
        "| map | " + " | ".join(labels) + " | median cm / deg | mapping-frame depth Abs Rel / Sq Rel "
        "| query depth Abs Rel / Sq Rel | mapping s | reloc ms/frame |",
        "|---" * (len(labels) + 6) + "|",
    ]
    for run in runs:
        s = run.located.summary
        cells = [f"{s.percent_within[label]:.1f}" for label in labels]
        cells += [f"{100 * s.median_translation_m:.1f} / {s.median_rotation_deg:.2f}"]
        cells += [f"{d['abs_rel']:.3f} / {d['sq_rel']:.3f}" for d in (run.mapping_depth, run.query_depth)]
        cells += [f"{run.map_seconds:.0f}", f"{run.located.ms_per_frame:.0f}"]
        lines.append(f"| {run.name} | " + " | ".join(cells) + " |")
    depth_cells = [f"{d['abs_rel']:.3f} / {d['sq_rel']:.3f}" for d in network_depth]
    lines.append("| depth network alone | " + " | ".join(["-"] * (len(labels) + 1) + depth_cells + ["-", "-"]) + " |")
    lines += [
        "",
        "Mapping seconds include building the training buffer. Depth: the camera depth of each map's scene "
        "coordinates against the rendered depth (`scrpriors evaluate-depth`), in the frames the map was made "
        "from and in the query frames, and the shipped depth network's depth at the same pixels; the depth "
        "figure shows the first mapping frame.",
        "",
    ]
    lines += [f"![{name}]({name})" for name in figure_names]
    return "\n".join(lines) + "\n"


SETTINGS_FILE = "settings.json"


def _check_reusable(out: Path, config: DemoConfig) -> None:
    """Refuse a report folder whose room and maps were made with other settings: they would
    be reused as they are, under a summary that gives these settings."""
    recorded_path = out / SETTINGS_FILE
    if recorded_path.is_file():
        recorded = json.loads(recorded_path.read_text())
        changed = [
            f"{option_name(k)} {recorded.get(k)} -> {v}" for k, v in asdict(config).items() if recorded.get(k) != v
        ]
        if changed:
            raise ValueError(
                f"{out}: holds a demo made with other settings ({', '.join(changed)}); "
                "choose a new --out, or remove this one"
            )
    elif out.is_dir() and any(out.iterdir()):
        raise ValueError(f"{out}: is not empty and holds no {SETTINGS_FILE} of a demo; choose a new --out")


def run_demo(out: Path, config: DemoConfig) -> Path:
    """Write the demo's report folder; return the summary's path. Reuses the room and maps of
    an earlier run with the same settings."""
    out = check_output_folder(out, "the demo's report")
    config = with_machine_defaults(config)
    _check_reusable(out, config)
    write_text_atomically(out / SETTINGS_FILE, json.dumps(asdict(config), indent=2) + "\n")
    scene_folder = out / "scene"
    if not scene_folder.exists():
        logger.info("rendering room %d ...", config.seed)
        synth = replace(DEMO_SCENE, mapping_frames=config.mapping_frames, query_frames=config.query_frames)
        synthesize_scene(config.seed, scene_folder, synth)
    mapping = load_scene(scene_folder / "train")
    queries = load_scene(scene_folder / "test")
    runs = [
        _map_and_localize("no prior", "none", mapping, queries, out, config),
        _map_and_localize(config.prior, config.prior, mapping, queries, out, config),
    ]
    figure_names = ["error_cdf.png", "trajectories.png", "point_clouds.png", "frame_depth.png"]
    figures.error_cdf(
        out / figure_names[0],
        {r.name: np.array([q.translation_error_m * 100 for q in r.located.queries]) for r in runs},
    )
    figures.trajectories(
        out / figure_names[1],
        mapping.camera_centres_n3(),
        queries.camera_centres_n3(),
        {r.name: np.array([q.cam_to_world[:3, 3] for q in r.located.queries]) for r in runs},
    )
    predictors = {r.name: ScenePredictor(r.map_path) for r in runs}
    sample = mapping.frames[:: max(len(mapping) // 15, 1)]
    figures.point_cloud_errors(out / figure_names[2], {n: _cloud(p, sample) for n, p in predictors.items()})
    frame = mapping.frames[0]
    depths = {"measured depth": frame.load_depth_m()}
    for name, predictor in predictors.items():
        pixels, coords, intrinsics = predictor.predict(frame)
        rows, cols = intrinsics.height // OUTPUT_STRIDE, intrinsics.width // OUTPUT_STRIDE
        depths[f"predicted ({name})"] = camera_depth(coords, frame.cam_to_world).reshape(rows, cols)
    network = load_depth_network(SHIPPED, resolve_device("auto"))
    network_depth = tuple(evaluate_depth(runs[0].map_path, scene, depth_network=network).network
                          for scene in (mapping, queries))
    depths["depth network"] = network.predict(frame.load_rgb(), frame.intrinsics).depth_hw
    figures.frame_and_depth(out / figure_names[3], frame.load_rgb(), depths)
    return write_text_atomically(out / "summary.md",
                                 _summary(runs, scene_folder, figure_names, config, network_depth))
