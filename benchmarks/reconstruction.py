"""Reconstruction from unposed images (ACE0) on RedKitchen, against ground truth, beside COLMAP.

    python benchmarks/reconstruction.py [--every 5] [--variants none laplace-nll ...] [--colmap]
        [--colmap-focal] [--colmap-matching exhaustive] [--colmap-threads 1] [--synth textureless]
        [--preset cpu] [--seed S] [--out runs/reconstruction] [--resume]

Every EVERY-th of RedKitchen's 1000 frames is reconstructed without its poses (ground truth
only scores). --synth VARIANT reconstructs instead a procedural room of that variant
('textureless': flat walls, where SIFT finds little), rendered once into OUT/ at 640x480
with exact poses and depth (SYNTH_FRAMES frames of one loop round the room).

Variants: a prior name (RGB priors use the images alone, RGB-D ones the sensor depth),
optionally followed by options joined with '+': 'focal' (the focal length refined from
0.7 x the diagonal instead of the calibrated one), 'network' (the seed pulled to the depth
network's depth instead of the Laplace prior's location, a plane), 'far' (to ACE's 10 m
initialisation), 'colmap' (`--init colmap`: COLMAP's registration in place of the seed) and 'mapN'
(the rounds map every image above N inliers, `--registration-confidence N`, instead of 500),
e.g. 'mono-laplace+focal' or 'none+network+focal+map300'. 'none-focal' and 'none-far', the names
of earlier rows, are 'none+focal' and 'none+far'. --colmap adds pycolmap (SIFT,
sequential matching, incremental mapping, focal fixed at the calibrated one) on the same
images; --colmap-focal adds pycolmap with the focal length refined by its bundle adjustment
from the same 0.7 x diagonal as 'none-focal' (does the sequence itself constrain the focal?);
--colmap-matching exhaustive makes both match every pair, as `--init colmap` does up to 250
images (rows 'colmap-exhaustive', 'colmap-focal-exhaustive'). --colmap-threads 1 extracts and
matches on one thread, in the COLMAP rows and the 'colmap' variants' start alike: then every call
starts from the same COLMAP model (docs/results.md, "Why pycolmap seeded varies"). A 'colmap'
variant logs each view released from COLMAP's poses with how far the held pose and RANSAC's lie
from the truth (`released_errors` in its row); and the views its own map places with at
least NEAR_MISS_INLIERS inliers beyond COLMAP's, registered or not, and how far each lies from the
truth once COLMAP's held views are aligned (`own_views` in its row).
Registration counts images with more than 1000 inliers (the paper's criterion;
COLMAP: images in its largest model). Rows accumulate in OUT/results.json (re-running a
(scene, frames, variant, preset, seed) replaces its row).

Where a variant and a COLMAP row of the same images and seed have both run (in this call or an
earlier one into OUT), a second table compares them on the views both register: how many, how
many only one of them registers, and each one's ATE over the shared views alone (an ATE over
different view sets ranks a method down for adding views a few centimetres off). It is written
to OUT/shared_views.json.
"""

from __future__ import annotations

import argparse
import json
import logging
import shutil
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from scrpriors.atomic import write_text_atomically
from scrpriors.data import load_scene
from scrpriors.data.image_folder import initial_intrinsics
from scrpriors.data.scene import Scene
from scrpriors.data.synthetic.generate import SynthConfig, synthesize_scene
from scrpriors.data.synthetic.rooms import VARIANTS as VARIANTS_OF_ROOMS
from scrpriors.eval.pose_evaluation import align_registered, evaluate_poses
from scrpriors.geometry import pose_errors
from scrpriors.mapping.priors import PRIORS
from scrpriors.resumable import work_folder_of
from scrpriors.sfm.colmap_start import poses_of_model, run_pycolmap
from scrpriors.sfm.config import ReconstructConfig, config_from_preset
from scrpriors.sfm.inputs import prepare_input
from scrpriors.sfm.outputs import POSES_FILE
from scrpriors.sfm.poses_file import (
    PAPER_MIN_CONFIDENCE,
    RECORD_FILE,
    PoseEntry,
    read_poses_file,
    write_poses_file,
)
from scrpriors.sfm.reconstruct import reconstruct

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "7scenes-redkitchen"
OPTIONS = ("focal", "network", "far", "colmap")
MAP_THRESHOLD_OPTION = "map"
"""'mapN': the rounds' --registration-confidence N."""
ALIASES = {"none-focal": "none+focal", "none-far": "none+far"}
NEAR_MISS_INLIERS = 200
"""Views a run's own map places with at least this many inliers are listed with their errors (`own_views`)."""
COLMAP_POSES_FILE = "poses.txt"
"""A COLMAP row's poses in its run folder (the pose file's format; confidence 1 for an image in its model)."""


def parse_variant(variant: str) -> tuple[str, set[str]]:
    """'PRIOR[+OPTION...]' -> (prior, options); raises on an unknown prior or option."""
    prior, *options = ALIASES.get(variant, variant).split("+")
    thresholds = [o for o in options if _rounds_threshold(o) is not None]
    if prior not in PRIORS or not set(options) <= set(OPTIONS) | set(thresholds) or len(thresholds) > 1:
        raise argparse.ArgumentTypeError(
            f"{variant!r}: expected PRIOR[+OPTION...], PRIOR one of {', '.join(PRIORS)}, OPTION of "
            f"{', '.join(OPTIONS)} or one mapN (N inliers)"
        )
    return prior, set(options)


def _rounds_threshold(option: str) -> int | None:
    """N of a 'mapN' option, else None."""
    digits = option.removeprefix(MAP_THRESHOLD_OPTION)
    return int(digits) if option.startswith(MAP_THRESHOLD_OPTION) and digits.isdigit() else None


def _variant(text: str) -> str:
    parse_variant(text)
    return text
SYNTH_ROOM_SEED = 3
SYNTH_FRAMES = 100


def _key(row: dict) -> tuple:
    return row.get("scene", "redkitchen"), row["frames"], row["variant"], row["preset"], row["seed"]


def synth_scene(variant: str, out: Path) -> tuple[str, Scene]:
    """The rendered room of `variant`, rendered on first use."""
    name = f"synth-{variant}-{SYNTH_ROOM_SEED}"
    folder = out / name
    if not folder.is_dir():
        config = SynthConfig(
            width=640,
            height=480,
            mapping_frames=SYNTH_FRAMES,
            query_frames=0,
            points=1000,
            layout="rectangle",
            variant=variant,
        )
        synthesize_scene(SYNTH_ROOM_SEED, folder, config)
    return name, load_scene(folder / "train")


def _row(evaluation, minutes: float) -> dict:
    return {
        "registered_percent": evaluation.registration_percent,
        "ate_cm": 100 * evaluation.ate_rmse_m,
        "rpe_cm": 100 * evaluation.rpe_translation_rmse_m,
        "rpe_deg": evaluation.rpe_rotation_rmse_deg,
        "median_cm": 100 * evaluation.median_translation_m,
        "median_deg": evaluation.median_rotation_deg,
        "within_5cm5deg": evaluation.percent_within["5cm/5deg"],
        "within_10cm10deg": evaluation.percent_within["10cm/10deg"],
        "scale": evaluation.scale,
        "focal_error_percent": evaluation.focal_error_percent,
        "minutes": minutes,
    }


def _aligned_to_truth(entries: list[PoseEntry], scene: Scene, left_out: set[str]):
    """The similarity from a run's frame to the truth, fitted on its registered views but `left_out`
    (the evaluation's robust alignment); None where fewer than 3 remain."""
    aligned_on = [e for e in entries if e.registered(PAPER_MIN_CONFIDENCE) and e.name not in left_out]
    if len(aligned_on) < 3:
        return None
    truth = {f.name: f.cam_to_world for f in scene.frames}
    similarity, _ = align_registered([e.cam_to_world for e in aligned_on], [truth[e.name] for e in aligned_on], 0.1)
    return similarity


def released_errors(entries: list[PoseEntry], record: dict, scene: Scene) -> list[dict]:
    """Each pose released from COLMAP's (reconstruction.json's `released_held_poses`): how far from the
    truth the held pose and the pose that replaced it (RANSAC's) lie, once the run's other registered
    views are aligned to the truth."""
    released = record["released_held_poses"]
    similarity = _aligned_to_truth(entries, scene, {r["name"] for r in released})
    if not released or similarity is None:
        return []
    truth = {f.name: f.cam_to_world for f in scene.frames}
    replaced = {e.name: e.cam_to_world for e in entries}
    rows = []
    for r in released:
        held_deg, held_m = pose_errors(similarity.apply_pose(np.array(r["held_cam_to_world"])), truth[r["name"]])
        ransac_deg, ransac_m = pose_errors(similarity.apply_pose(replaced[r["name"]]), truth[r["name"]])
        rows.append({"name": r["name"], "held_inliers": r["held_inliers"], "ransac_inliers": r["ransac_inliers"],
                     "held_cm": 100 * held_m, "held_deg": held_deg, "ransac_cm": 100 * ransac_m,
                     "ransac_deg": ransac_deg})
    return rows


def own_view_errors(entries: list[PoseEntry], scene: Scene) -> list[dict]:
    """The views an `--init colmap` run's own map places with at least NEAR_MISS_INLIERS inliers (the views
    not held from COLMAP's poses), registered or not: each one's inliers and how far from the truth it lies
    once the held views are aligned to the truth. What `--init colmap` adds to COLMAP, or nearly adds."""
    held = [e for e in entries if e.held]
    own = [e for e in entries if not e.held and e.confidence >= NEAR_MISS_INLIERS]
    similarity = _aligned_to_truth(held, scene, set())
    if similarity is None:
        return []
    truth = {f.name: f.cam_to_world for f in scene.frames}
    rows = []
    for e in sorted(own, key=lambda e: -e.confidence):
        deg, m = pose_errors(similarity.apply_pose(e.cam_to_world), truth[e.name])
        rows.append({"name": e.name, "inliers": e.confidence, "registered": e.registered(PAPER_MIN_CONFIDENCE),
                     "cm": 100 * m, "deg": deg})
    return rows


def run_variant(scene: Scene, variant: str, preset: str, seed: int, out: Path, resume: bool,
                colmap_threads: int = ReconstructConfig().colmap_threads) -> dict:
    prior, options = parse_variant(variant)
    seeding = "far" if "far" in options else "network" if "network" in options else "laplace"
    init = "colmap" if "colmap" in options else "seed"
    threshold = next((t for t in map(_rounds_threshold, options) if t is not None), None)  # one at most
    rounds = {} if threshold is None else {"registration_confidence": threshold}
    config = config_from_preset(preset, prior=prior, seed=seed, seed_without_depth=seeding, init=init,
                                colmap_threads=colmap_threads, **rounds)
    source = replace(scene, calibrated=False) if "focal" in options else scene
    inputs = prepare_input(source, use_scene_depth=PRIORS[prior].needs_depth)
    # A fresh run unless asked: a work folder left by an interrupted run would be resumed.
    for folder in (out,) if resume else (out, work_folder_of(out)):
        if folder.exists():
            shutil.rmtree(folder)
    start = time.perf_counter()
    result = reconstruct(inputs, out, config)
    # A resumed run's wall time is this session's part; the reconstruction records its stages' total.
    minutes = (result.seconds if resume else time.perf_counter() - start) / 60
    entries = read_poses_file(out / POSES_FILE)  # marks the held images from the record beside it
    evaluation = evaluate_poses(entries, scene, PAPER_MIN_CONFIDENCE)
    record = json.loads((out / RECORD_FILE).read_text())
    released = released_errors(entries, record, scene)
    own = own_view_errors(entries, scene)
    for v in own:
        logging.info("%s placed by the map at %d inliers (%s): %.1f cm / %.1f deg off the truth", v["name"],
                     v["inliers"], "registered" if v["registered"] else "not registered", v["cm"], v["deg"])
    for r in released:
        logging.info("%s released from COLMAP: held %.1f cm / %.1f deg off the truth at %d inliers; RANSAC's pose "
                     "%.1f cm / %.1f deg off at %d", r["name"], r["held_cm"], r["held_deg"], r["held_inliers"],
                     r["ransac_cm"], r["ransac_deg"], r["ransac_inliers"])
    return _row(evaluation, minutes) | {"rounds": len(result.rounds) - 2, "focal_px": result.focal,
                                        "seed_depth": "colmap" if init == "colmap" else seeding,
                                        "held_from_colmap": sum(e.held for e in entries),
                                        "released_from_colmap": record["released_from_colmap"],
                                        "released_errors": released, "own_views": own}


def run_colmap(scene: Scene, out: Path, refine_focal: bool, matching: str, seed: int, threads: int) -> dict:
    """pycolmap on the scene's images: the focal fixed at the calibrated one, or refined from 0.7 x diagonal;
    `matching` sequential (neighbours in the sequence) or exhaustive (every pair, as `--init colmap` matches).
    The same pipeline as `--init colmap`'s start with the same seed and threads, left at COLMAP's scale (the
    evaluation aligns with scale)."""
    k = scene.frames[0].intrinsics
    if refine_focal:
        k = initial_intrinsics(k.width, k.height)
    start = time.perf_counter()
    model, names = run_pycolmap([f.image_path for f in scene.frames], k, out, refine_focal,
                                exhaustive=matching == "exhaustive",
                                threads=threads, seed=seed)
    minutes = (time.perf_counter() - start) / 60
    world_to_cam_n44, registered_n, focal = poses_of_model(model, names, len(scene.frames), 1.0, k.fx)
    entries = [
        PoseEntry(f.name, np.linalg.inv(world_to_cam_n44[i]), focal, int(registered_n[i]))
        for i, f in enumerate(scene.frames)
    ]
    write_poses_file(out / COLMAP_POSES_FILE, entries)
    return _row(evaluate_poses(entries, scene, 0), minutes) | {"rounds": 0, "focal_px": focal}


def run_folder(out: Path, scene_name: str, frames: int, variant: str, seed: int) -> Path:
    """Where a row's run writes: OUT/[SCENE-]FRAMES-VARIANT-SEED (RedKitchen's rows without the scene)."""
    prefix = f"{frames}" if scene_name == "redkitchen" else f"{scene_name}-{frames}"
    return out / f"{prefix}-{variant}-{seed}"


def _is_colmap(variant: str) -> bool:
    return variant.startswith("colmap")


def _registered_entries(out: Path, row: dict) -> list[PoseEntry] | None:
    """The registered images of a row's run folder (None where the folder is gone); COLMAP's rows
    mark an image in its model with confidence 1."""
    is_colmap = _is_colmap(row["variant"])
    folder = run_folder(out, row.get("scene", "redkitchen"), row["frames"], row["variant"], row["seed"])
    path = folder / (COLMAP_POSES_FILE if is_colmap else POSES_FILE)
    if not path.is_file():
        return None
    threshold = 0 if is_colmap else PAPER_MIN_CONFIDENCE
    return [e for e in read_poses_file(path) if e.registered(threshold)]


def shared_view_rows(rows: list[dict], out: Path, scene_name: str, scene: Scene) -> list[dict]:
    """Each variant of `scene_name` against each COLMAP row of the same images and seed, on the
    views both register (at least 3, for the alignment)."""
    here = [r for r in rows if r.get("scene", "redkitchen") == scene_name and r["frames"] == len(scene)]
    loaded = [(r, entries) for r in here if (entries := _registered_entries(out, r)) is not None]
    compared = []
    for variant, ours in ((r, e) for r, e in loaded if not _is_colmap(r["variant"])):
        for colmap, theirs in ((r, e) for r, e in loaded if _is_colmap(r["variant"]) and r["seed"] == variant["seed"]):
            shared = {e.name for e in ours} & {e.name for e in theirs}
            if len(shared) < 3:
                continue
            ate_cm = [100 * evaluate_poses([e for e in entries if e.name in shared], scene, 0).ate_rmse_m
                      for entries in (ours, theirs)]
            compared.append({"scene": scene_name, "frames": len(scene), "seed": variant["seed"],
                             "variant": variant["variant"], "colmap": colmap["variant"], "shared": len(shared),
                             "variant_only": len(ours) - len(shared), "colmap_only": len(theirs) - len(shared),
                             "variant_ate_cm": ate_cm[0], "colmap_ate_cm": ate_cm[1]})
    return compared


def _shared_table(compared: list[dict]) -> str:
    lines = ["| scene | images | seed | variant | against | both register | variant only | COLMAP only "
             "| variant's ATE cm on the shared | COLMAP's ATE cm on the shared |", "|---" * 10 + "|"]
    lines += [f"| {c['scene']} | {c['frames']} | {c['seed']} | {c['variant']} | {c['colmap']} | {c['shared']} "
              f"| {c['variant_only']} | {c['colmap_only']} | {c['variant_ate_cm']:.1f} | {c['colmap_ate_cm']:.1f} |"
              for c in compared]
    return "\n".join(lines)


def _table(rows: list[dict]) -> str:
    lines = [
        "| scene | images | variant | preset | seed | registered % | ATE cm | RPE cm / deg | median cm / deg "
        "| 5cm/5deg % | 10cm/10deg % | scale | focal px | rounds | minutes |",
        "|---" * 15 + "|",
    ]
    for r in sorted(rows, key=_key):
        lines.append(
            f"| {r.get('scene', 'redkitchen')} | {r['frames']} | {r['variant']} | {r['preset']} | {r['seed']} "
            f"| {r['registered_percent']:.1f} "
            f"| {r['ate_cm']:.1f} | {r['rpe_cm']:.1f} / {r['rpe_deg']:.2f} "
            f"| {r['median_cm']:.1f} / {r['median_deg']:.2f} "
            f"| {r['within_5cm5deg']:.1f} | {r['within_10cm10deg']:.1f} | {r['scale']:.3f} | {r['focal_px']:.1f} "
            f"| {r['rounds']} | {r['minutes']:.1f} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--every", type=int, default=5, help="reconstruct every K-th frame (default: 5)")
    parser.add_argument("--variants", nargs="*", default=["none"], type=_variant, metavar="VARIANT")
    parser.add_argument("--colmap", action="store_true", help="also run COLMAP (pycolmap) on the same images")
    parser.add_argument(
        "--colmap-focal",
        action="store_true",
        help="also run COLMAP with the focal length refined from 0.7 x the image diagonal",
    )
    parser.add_argument(
        "--colmap-matching",
        choices=("sequential", "exhaustive"),
        default="sequential",
        help="how the COLMAP rows match images: sequential (default) or exhaustive, as --init colmap does",
    )
    parser.add_argument(
        "--colmap-threads",
        type=int,
        default=ReconstructConfig().colmap_threads,
        help="threads of COLMAP's feature extraction and matching, in the COLMAP rows and the 'colmap' variants' "
        "start (0: all cores; 1: the same start in every process, so that the rows compare the same COLMAP model)",
    )
    parser.add_argument(
        "--synth",
        choices=VARIANTS_OF_ROOMS,
        help="reconstruct a rendered procedural room of this variant instead of RedKitchen",
    )
    parser.add_argument("--preset", default="cpu", choices=("cpu", "paper"))
    parser.add_argument("--seed", type=int, default=0, help="seed of the reconstructions and of COLMAP's RANSAC")
    parser.add_argument("--out", type=Path, default=Path("runs/reconstruction"))
    parser.add_argument(
        "--resume",
        action="store_true",
        help="carry on an interrupted variant from its work folder (its minutes are then the sum of its "
        "stages' seconds over every session) instead of starting it afresh",
    )
    args = parser.parse_args()
    if args.colmap_threads < 0:
        parser.error(f"--colmap-threads must be at least 0 (0: all cores); got {args.colmap_threads}")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    if args.synth:
        scene_name, scene = synth_scene(args.synth, args.out)
    else:
        scene_name, scene = "redkitchen", load_scene(DATA, frames=f"every:{args.every}")
    results_path = args.out / "results.json"
    rows = json.loads(results_path.read_text()) if results_path.is_file() else []
    runs = [
        (v, lambda v=v: run_variant(scene, v, args.preset, args.seed,
                                    run_folder(args.out, scene_name, len(scene), v, args.seed), args.resume,
                                    args.colmap_threads))
        for v in args.variants
    ]
    matching = "" if args.colmap_matching == "sequential" else "-exhaustive"
    for wanted, name, refine in ((args.colmap, "colmap", False), (args.colmap_focal, "colmap-focal", True)):
        if wanted:
            runs.append((name + matching, lambda name=name, refine=refine: run_colmap(
                scene, run_folder(args.out, scene_name, len(scene), name + matching, args.seed), refine,
                args.colmap_matching, args.seed, args.colmap_threads)))
    for variant, run in runs:
        row = {
            "scene": scene_name,
            "frames": len(scene),
            "variant": variant,
            "preset": args.preset if not _is_colmap(variant) else "-",
            "seed": args.seed,
        } | run()
        rows = [r for r in rows if _key(r) != _key(row)] + [row]
        write_text_atomically(results_path, json.dumps(rows, indent=1) + "\n")
        print(_table([row]))
    print(_table(rows))
    compared = shared_view_rows(rows, args.out, scene_name, scene)
    if compared:
        write_text_atomically(args.out / "shared_views.json", json.dumps(compared, indent=1) + "\n")
        print(_shared_table(compared))


if __name__ == "__main__":
    main()
