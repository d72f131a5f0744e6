"""A sweep's scenes: the frames each run maps, queries or reconstructs, and the check, before
any run starts, that every scene reads and holds what its runs need."""

from __future__ import annotations

from pathlib import Path

from scrpriors.benchmark.runs import Run
from scrpriors.benchmark.spec import SceneSpec, SpecError
from scrpriors.data.loader import load_scene, select_frames
from scrpriors.data.scene import DatasetError, Scene
from scrpriors.mapping.priors import PRIORS
from scrpriors.sfm.colmap_start import require_pycolmap
from scrpriors.sfm.inputs import prepare_input


def mapping_scene(scene: SceneSpec, subsample: str) -> Scene:
    """The frames a run maps (a reconstruction's images): the scene's `frames`, then `subsample` among them."""
    loaded = load_scene(scene.path, scene.split, scene.frames, scene.layout, scene.pose_list)
    indices = select_frames(len(loaded), subsample)
    if not indices:
        raise DatasetError(f"{scene.path}: subsample {subsample!r} leaves none of its {len(loaded)} mapping frames")
    return loaded.subset(indices)


def query_scene(scene: SceneSpec) -> Scene:
    """The frames a relocalization run localizes and scores."""
    return load_scene(
        scene.query_path or scene.path, scene.query_split, scene.query_frames, scene.layout, scene.query_pose_list
    )


def _missing_pose(scene: Scene) -> str | None:
    return next((frame.name for frame in scene.frames if frame.cam_to_world is None), None)


def _check_run(run: Run, mapping: Scene, queries: Scene | None) -> None:
    """Refuse what would stop `run` after it started: frames without the poses or depth it needs."""
    needs_depth = PRIORS[run.prior].needs_depth
    missing = _missing_pose(mapping)
    if missing is not None:
        task = "mapping" if run.kind != "reconstruct" else "scoring the reconstruction (ground truth)"
        raise DatasetError(f"{mapping.root}: {task} needs a pose for every frame; {missing} has none")
    if needs_depth and not mapping.has_depth:
        raise DatasetError(f"{mapping.root}: prior {run.prior} needs depth maps for every frame; the scene has none")
    if run.kind == "reconstruct":
        if run.reconstruct.init == "colmap":
            require_pycolmap()
        prepare_input(mapping, run.reconstruct.focal, use_scene_depth=needs_depth)  # its own checks of the images
        return
    missing = _missing_pose(queries)
    if missing is not None:
        raise DatasetError(f"{queries.root}: scoring the queries needs their poses; {missing} has none")


def check_scenes(source: Path, runs: list[Run]) -> None:
    """Read every scene as its runs will (each subsample once) and refuse, naming the
    `[[scenes]]` entry of the spec `source`, one that does not read or lacks what a run needs."""
    loaded: dict[tuple[str, str], Scene] = {}
    queries: dict[str, Scene] = {}
    checked = set()
    for run in runs:
        scene = run.scene
        if run.group in checked:  # the other seeds of a row need the same
            continue
        checked.add(run.group)
        try:
            key = scene.name, run.subsample
            if key not in loaded:
                loaded[key] = mapping_scene(scene, run.subsample)
            if run.kind != "reconstruct" and scene.name not in queries:
                queries[scene.name] = query_scene(scene)
            _check_run(run, loaded[key], queries.get(scene.name))
        except (DatasetError, OSError) as error:
            raise SpecError(f"{source}: [[scenes]] {scene.name} (method {run.method}): {error}") from None
