"""One run of a sweep: the stage chain a user would run by hand (`map` + `localize` +
`evaluate-depth`, or `reconstruct` + `evaluate-poses`) in OUT/runs/RUN_ID/, whose
result.json, written atomically and last, marks the run finished."""

from __future__ import annotations

import dataclasses
import json
import logging
import socket
import time
from pathlib import Path
from typing import Any

from scrpriors.atomic import write_text_atomically
from scrpriors.benchmark.metrics import reconstruction_metrics, relocalization_metrics
from scrpriors.benchmark.runs import Run
from scrpriors.benchmark.scenes import mapping_scene, query_scene
from scrpriors.eval.depth_evaluation import evaluate_depth
from scrpriors.global_features.descriptor import POOLED
from scrpriors.localize.localizer import localize_scene
from scrpriors.mapping.priors import PRIORS
from scrpriors.mapping.trainer import map_scene
from scrpriors.runtime import resolve_device
from scrpriors.sfm.inputs import prepare_input
from scrpriors.sfm.outputs import POSES_FILE
from scrpriors.sfm.poses_file import read_poses_file
from scrpriors.sfm.reconstruct import reconstruct

logger = logging.getLogger(__name__)

RESULT = "result.json"
RESULT_FORMAT = 1
MAP, POSES, RECONSTRUCTION = "map.pt", "poses.txt", "reconstruction"
"""A run folder's stage outputs: the map and the queries' pose file, or the reconstruction folder."""


def run_folder(out: Path, run_id: str) -> Path:
    return Path(out) / "runs" / run_id


def read_result(out: Path, run: Run) -> dict[str, Any] | None:
    """The result of `run` if it finished, else None."""
    path = run_folder(out, run.id) / RESULT
    return json.loads(path.read_text()) if path.is_file() else None


def _relocalization(run: Run, folder: Path) -> tuple[dict, dict, dict]:
    """Map (unless a finished map is there), localize, and evaluate the mapping frames' depth
    where the map predicts one depth per pixel (not an ensemble) and the frames have measured depth."""
    seconds: dict[str, float | None] = {"map": None}
    mapping = mapping_scene(run.scene, run.subsample)
    map_path = folder / MAP
    if not map_path.is_file():  # written atomically: a map there is whole; an interrupted one resumes
        start = time.perf_counter()
        map_scene(mapping, map_path, run.mapping)
        seconds["map"] = time.perf_counter() - start
    start = time.perf_counter()
    located = localize_scene(map_path, query_scene(run.scene), run.localize, folder / POSES)
    seconds["localize"] = time.perf_counter() - start
    depth = None
    if run.mapping.clusters == 1 and run.mapping.global_features == POOLED and mapping.has_depth:
        start = time.perf_counter()
        depth = evaluate_depth(map_path, mapping, device=run.device)
        seconds["evaluate_depth"] = time.perf_counter() - start
    details = {"localization": dataclasses.asdict(located.summary), "depth": None if depth is None else depth.map}
    return relocalization_metrics(located.summary, depth), details, seconds


def _reconstruction(run: Run, folder: Path) -> tuple[dict, dict, dict]:
    """Reconstruct (unless a finished reconstruction is there) and score its poses."""
    seconds: dict[str, float | None] = {"reconstruct": None}
    scene = mapping_scene(run.scene, run.subsample)
    out = folder / RECONSTRUCTION
    if not out.is_dir():  # written atomically: a folder there is whole; an interrupted one resumes
        inputs = prepare_input(scene, run.reconstruct.focal, use_scene_depth=PRIORS[run.prior].needs_depth)
        start = time.perf_counter()
        reconstruct(inputs, out, run.reconstruct)
        seconds["reconstruct"] = time.perf_counter() - start
    entries = read_poses_file(out / POSES_FILE)
    return reconstruction_metrics(entries, scene), {"images": len(entries)}, seconds


def execute_run(run: Run, out: Path) -> dict[str, Any]:
    """Run `run` in OUT/runs/RUN_ID/ (or read its result if it finished) and return its result."""
    out = Path(out)
    if not out.is_dir():
        # Under Ray a worker on another node computes here: it must see the driver's OUT.
        raise RuntimeError(
            f"{socket.gethostname()}: the sweep's folder {out} is not there; with --backend ray every node must see "
            "OUT and the scenes at the same paths (a shared file system)"
        )
    finished = read_result(out, run)
    if finished is not None:
        return finished
    folder = run_folder(out, run.id)
    folder.mkdir(parents=True, exist_ok=True)
    logger.info("run %s: %s %s with prior %s, seed %d", run.id, run.kind, run.scene.name, run.prior, run.seed)
    chain = _reconstruction if run.kind == "reconstruct" else _relocalization
    metrics, details, seconds = chain(run, folder)
    config = run.reconstruct if run.kind == "reconstruct" else run.mapping
    result = {
        "format": RESULT_FORMAT,
        "id": run.id,
        "scene": run.scene.name,
        "method": run.method,
        "kind": run.kind,
        "prior": run.prior,
        "subsample": run.subsample,
        "seed": run.seed,
        "metrics": metrics,
        "device": str(resolve_device(run.device)),
        "host": socket.gethostname(),
        "seconds": seconds,
        "config": dataclasses.asdict(config),
        "localize": None if run.localize is None else dataclasses.asdict(run.localize),
        "details": details,
    }
    write_text_atomically(folder / RESULT, json.dumps(result, indent=2) + "\n")
    return result
