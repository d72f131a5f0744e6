"""The `scrpriors` command: parse options into configs and call the stage functions."""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from importlib.metadata import version
from pathlib import Path

from scrpriors.benchmark.command import add_benchmark
from scrpriors.cli_config import add_config_options, config_overrides
from scrpriors.data.loader import LAYOUTS, load_scene
from scrpriors.data.scene import Scene
from scrpriors.data.seven_scenes import SPLITS
from scrpriors.data.synthetic.generate import SynthConfig
from scrpriors.demo import DemoConfig
from scrpriors.localize.localizer import LocalizeConfig
from scrpriors.localize.ransac import RansacConfig
from scrpriors.mapping.config import PRESETS, MappingConfig
from scrpriors.mapping.priors import PRIORS
from scrpriors.monodepth.config import DepthTrainConfig
from scrpriors.output_paths import check_output_file, check_output_folder
from scrpriors.pretrain.config import PretrainConfig
from scrpriors.prior_models.diffusion_training import DiffusionTrainConfig
from scrpriors.runtime import cpu_compute_dtype
from scrpriors.settings import limits_problem
from scrpriors.sfm.config import PRESETS as RECONSTRUCT_PRESETS
from scrpriors.sfm.config import ReconstructConfig
from scrpriors.sfm.poses_file import PAPER_MIN_CONFIDENCE

SCENE_HELP = (
    "a scene folder: an ACE split (rgb/, poses/, calibration/[, depth/]), a 7-Scenes scene "
    "(TrainSplit.txt, seq-XX/), frame-XXXXXX.color/.depth/.pose files with camera-intrinsics.txt, a 12-Scenes, "
    "Cambridge Landmarks or Indoor6 scene as downloaded, or a COLMAP project (images/ and a model in sparse/0/, "
    "sparse/ or beside it)"
)


def _add_scene_options(parser: argparse.ArgumentParser, default_split: str) -> None:
    parser.add_argument(
        "--split",
        default=default_split,
        choices=SPLITS,
        help=f"train or test split of 7-Scenes, 12-Scenes, Cambridge Landmarks and Indoor6; other layouts have "
        f"none (default: {default_split})",
    )
    parser.add_argument(
        "--frames",
        default="all",
        help="frame selection: all, every:K[:OFFSET], blocks:N:even|odd, range:START:STOP (default: all)",
    )
    parser.add_argument("--layout", default="auto", choices=LAYOUTS, help="scene layout (default: auto-detect)")
    parser.add_argument(
        "--pose-list",
        type=Path,
        metavar="FILE",
        help="replace the frames' poses (and focal lengths) with FILE's lines 'NAME qw qx qy qz tx ty tz [f]', "
        "world-to-camera: the 7-Scenes / 12-Scenes SfM pseudo ground truth, e.g. redkitchen_train.txt "
        "(default: the folder's poses)",
    )


def _bounded(kind: type[int] | type[float], **limits: float) -> Callable[[str], float]:
    """An argparse type: the text read as `kind`, within `limits` (those of `settings.setting`),
    refused with the wording of the settings' own checks."""

    def parse(text: str) -> float:
        value = kind(text)
        problem = limits_problem(value, **limits)
        if problem:
            raise argparse.ArgumentTypeError(f"{problem}; got {value!r}")
        return value

    parse.__name__ = "integer" if kind is int else "number"  # argparse: "invalid integer value: 'x'"
    return parse


def _add_device_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--device", default="auto", help="cpu, cuda or auto (default: auto)")


def _add_preset_and_config(
    parser: argparse.ArgumentParser, config_type: type, presets: dict[str, dict], presets_help: str
) -> None:
    """--preset and one option per field of `config_type`, each showing its paper and cpu defaults."""
    parser.add_argument(
        "--preset",
        choices=sorted(presets),
        default=None,
        help=f"{presets_help} (default: paper with CUDA; on the CPU, cpu where it computes bf16 in hardware, "
        "else cpu-fp32)",
    )
    notes = {}
    for preset, values in presets.items():
        for name, value in values.items():
            notes.setdefault(name, f"paper: {getattr(config_type(), name)}")
            notes[name] += f", {preset}: {value}"
    add_config_options(parser, config_type, skip=("preset",), defaults_note=notes)


def _scene(args: argparse.Namespace, folder: Path) -> Scene:
    return load_scene(folder, split=args.split, frames=args.frames, layout=args.layout, pose_list=args.pose_list)


def _build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="scrpriors",
        description="Scene coordinate regression (ACE) with reconstruction priors: map a scene "
        "from posed images, then relocalize query images against the map.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    parser.add_argument("--version", action="version", version=f"%(prog)s {version('scrpriors')}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    _add_map(commands)
    _add_localize(commands)
    _add_reconstruct(commands)
    _add_evaluate_poses(commands)
    _add_fit_depth_prior(commands)
    _add_convert(commands)
    _add_synth(commands)
    _add_demo(commands)
    _add_pretrain_encoder(commands)
    _add_train_depth_network(commands)
    _add_train_diffusion_prior(commands)
    _add_sample_prior(commands)
    _add_evaluate_depth(commands)
    add_benchmark(commands)
    return parser


def _add_map(commands: argparse._SubParsersAction) -> None:
    priors = "; ".join(
        f"{name}: {spec.description} (weight {spec.default_weight:g})"
        for name, spec in PRIORS.items()
        if name != "none"
    )
    mapping = commands.add_parser(
        "map",
        help="train a scene coordinate regression head from posed images",
        description="Train an ACE head (or GLACE's with --head glace, or an ensemble with --clusters N) "
        "on SCENE's posed images and write it to MAP. "
        f"Priors: {priors}. An interrupted run resumes from MAP.work/ when started again.",
    )
    mapping.add_argument("scene", type=Path, metavar="SCENE", help=SCENE_HELP)
    mapping.add_argument("map", type=Path, metavar="MAP", help="map file to write")
    _add_scene_options(mapping, "train")
    _add_preset_and_config(
        mapping, MappingConfig, PRESETS,
        "cpu: short schedule for a laptop CPU with bf16 in hardware; cpu-fp32: shorter, at 360 px, for one without; "
        "paper: ACE's",
    )
    mapping.set_defaults(run=_run_map)


def _add_localize(commands: argparse._SubParsersAction) -> None:
    localize = commands.add_parser(
        "localize",
        help="estimate the poses of query images against a map",
        description="Relocalize QUERY's images against MAP with RANSAC + PnP and write ACE's pose file "
        "(name qw qx qy qz tx ty tz r_err_deg t_err_m inliers, world-to-camera).",
    )
    localize.add_argument("map", type=Path, metavar="MAP", help="map file written by `scrpriors map`, or an ACE head")
    localize.add_argument("query", type=Path, metavar="QUERY", help=SCENE_HELP)
    localize.add_argument("--poses-out", type=Path, required=True, help="pose file to write")
    add_config_options(localize, LocalizeConfig)
    _add_scene_options(localize, "test")
    add_config_options(localize, RansacConfig)
    localize.set_defaults(run=_run_localize)


def _add_reconstruct(commands: argparse._SubParsersAction) -> None:
    reconstruct = commands.add_parser(
        "reconstruct",
        help="recover camera poses, focal length and a map from unposed images (ACE0)",
        description="ACE0's neural structure-from-motion on IMAGES (a folder of .jpg/.png sorted by name, or any "
        "readable scene, whose poses are ignored): a seed image mapped alone, rounds of mapping the registered "
        "images with pose and focal refinement and re-registering every image, then a final refit. Writes OUT/ "
        "poses_final.txt (name qw qx qy qz tx ty tz focal confidence, world-to-camera), map.pt (for `localize`), "
        "point_cloud.ply, transforms.json (nerfstudio), colmap/ (text model) and summary.md with figures. An "
        "interrupted run resumes from OUT.work/ at the round it was in when started again.",
    )
    reconstruct.add_argument(
        "images", type=Path, metavar="IMAGES",
        help="a folder of images, a video file (every frame, or --frames every:K), or " + SCENE_HELP,
    )
    reconstruct.add_argument("out", type=Path, metavar="OUT", help="new folder to write")
    reconstruct.add_argument(
        "--depth", type=Path, help="16-bit mm depth PNGs matched by name, for the RGB-D priors (default: the scene's)"
    )
    reconstruct.add_argument(
        "--seed-depth", type=Path, help="16-bit mm depth PNGs matched by name, used only to map the seed image"
    )
    _add_scene_options(reconstruct, "train")
    _add_preset_and_config(
        reconstruct, ReconstructConfig, RECONSTRUCT_PRESETS,
        "cpu: short rounds for a laptop CPU; cpu-fp32: the same (no shorter budget measured yet); paper: ACE0's",
    )
    reconstruct.set_defaults(run=_run_reconstruct)


def _add_evaluate_poses(commands: argparse._SubParsersAction) -> None:
    evaluate = commands.add_parser(
        "evaluate-poses",
        help="score a reconstruction's poses against ground truth (registration, ATE, RPE)",
        description="Compare POSES (ACE0's poses_final.txt, or ACE's pose file) with the poses of GT_SCENE, "
        "matched by image name. Registered: confidence above --min-confidence, or a pose that `reconstruct --init "
        "colmap` held from COLMAP's start (named by the reconstruction.json beside POSES). The registered camera "
        "centres are aligned to ground truth by a similarity fitted with RANSAC (3-camera minimal sets, inliers within "
        "--inlier-threshold, least squares on the inliers), so that a few wild cameras do not tilt it. Reports ATE "
        "RMSE, RPE RMSE between consecutive registered images, median errors, the percentage of all images within "
        "5cm/5deg and 10cm/10deg, and the focal error when the ground truth is calibrated.",
    )
    evaluate.add_argument("poses", type=Path, metavar="POSES", help="pose file to evaluate")
    evaluate.add_argument("truth", type=Path, metavar="GT_SCENE", help=SCENE_HELP)
    evaluate.add_argument(
        "--min-confidence",
        type=_bounded(int, minimum=0),
        default=PAPER_MIN_CONFIDENCE,
        help=f"inliers above which an image counts as registered (default: {PAPER_MIN_CONFIDENCE}, the paper's)",
    )
    evaluate.add_argument(
        "--inlier-threshold",
        type=_bounded(float, above=0),
        default=0.1,
        help="metres: alignment inlier distance (default: 0.1)",
    )
    evaluate.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    _add_scene_options(evaluate, "train")
    evaluate.set_defaults(run=_run_evaluate_poses)


def _add_fit_depth_prior(commands: argparse._SubParsersAction) -> None:
    fit = commands.add_parser(
        "fit-depth-prior",
        help="fit a Laplace depth prior to the depth maps of scenes",
        description="Maximum-likelihood Laplace (mu, b) of the valid depths of random frames of the SCENEs.",
    )
    fit.add_argument("scenes", type=Path, nargs="+", metavar="SCENE", help=SCENE_HELP)
    fit.add_argument("--out", type=Path, required=True, help="prior file to write (JSON), for `map --depth-prior`")
    fit.add_argument(
        "--max-frames", type=_bounded(int, minimum=1), default=100, help="depth maps sampled in all (default: 100)"
    )
    fit.add_argument("--seed", type=_bounded(int, minimum=0), default=0, help="seed of the frame sample (default: 0)")
    _add_scene_options(fit, "train")
    fit.set_defaults(run=_run_fit_depth_prior)


def _add_convert(commands: argparse._SubParsersAction) -> None:
    convert = commands.add_parser(
        "convert",
        help="write a scene (or a frame selection of it) as an ACE split folder",
        description="Read SCENE in any supported layout and write it to OUT as an ACE split "
        "(rgb/, poses/, calibration/, depth/ registered to RGB).",
    )
    convert.add_argument("scene", type=Path, metavar="SCENE", help=SCENE_HELP)
    convert.add_argument("out", type=Path, metavar="OUT", help="new folder to write")
    _add_scene_options(convert, "train")
    convert.set_defaults(run=_run_convert)


def _add_synth(commands: argparse._SubParsersAction) -> None:
    synth = commands.add_parser(
        "synth",
        help="render procedural indoor rooms (RGB-D, poses, point clouds)",
        description="Generate N seeded rooms into OUT/scene-SEED/ with train/ and test/ ACE splits "
        "(separate mapping and query trajectories) and points.ply (metres, z up, floor at z = 0).",
    )
    synth.add_argument("out", type=Path, metavar="OUT", help="folder to write the scenes into")
    synth.add_argument("--scenes", type=_bounded(int, minimum=1), default=1, help="number of scenes (default: 1)")
    synth.add_argument(
        "--first-seed", type=_bounded(int, minimum=0), default=0, help="seed of the first scene (default: 0)"
    )
    add_config_options(synth, SynthConfig)
    synth.set_defaults(run=_run_synth)


def _add_demo(commands: argparse._SubParsersAction) -> None:
    demo = commands.add_parser(
        "demo",
        help="see scrpriors work on a generated room: map, relocalize, report",
        description="Render a procedural room, map it without and with a prior, relocalize the query "
        "frames and write a report (summary.md, figures, maps, pose files) to --out. Re-running reuses "
        "what is there.",
    )
    demo.add_argument(
        "--out", type=Path, default=Path("scrpriors-demo"), help="report folder (default: scrpriors-demo)"
    )
    add_config_options(demo, DemoConfig)
    demo.set_defaults(run=_run_demo)


def _add_pretrain_encoder(commands: argparse._SubParsersAction) -> None:
    pretrain = commands.add_parser(
        "pretrain-encoder",
        help="train the scene-agnostic encoder on procedural rooms, photographs and RGB-D scans",
        description="Render procedural rooms and read any real RGB-D scans given with --scenes (both cached in "
        "OUT/views/), then train the ACE encoder jointly with one regression head per room or scan (scene-"
        "coordinate loss against depth-derived targets) and a dense descriptor loss between views of a scene "
        "and between homography-warped photographs. Writes OUT/checkpoint.pt and the fp16 weights "
        "OUT/encoder.pt with their record OUT/encoder.json (every run that trained them) at every checkpoint; "
        "running the same command again resumes. Use --max-minutes to stop in time and continue later. "
        "Several processes train one model when started by torchrun "
        "(torchrun --nproc-per-node N -m scrpriors pretrain-encoder ...): gloo on CPUs, NCCL on GPUs.",
    )
    pretrain.add_argument(
        "--out", type=Path, default=Path("scrpriors-pretrain"), help="run folder (default: scrpriors-pretrain)"
    )
    _add_device_option(pretrain)
    add_config_options(pretrain, PretrainConfig)
    pretrain.set_defaults(run=_run_pretrain_encoder)


def _add_train_depth_network(commands: argparse._SubParsersAction) -> None:
    train = commands.add_parser(
        "train-depth-network",
        help="train the monocular depth network (metric depth and uncertainty) on procedural rooms and RGB-D scans",
        description="Render procedural rooms and read any real RGB-D scans given with --scenes (cached in "
        "OUT/views/), encode every view with the shipped encoder (frozen) once, and train a depth decoder on "
        "those features (--network image: a network on the gray image itself, trained from scratch): metric "
        "depth for a canonical camera (an L1 loss on log depth) and a Laplace "
        "scale (the likelihood of that error). Writes OUT/checkpoint.pt, the network OUT/depth.pt (for "
        "--depth-network) and its record OUT/depth.json at every checkpoint; running the same command again "
        "resumes.",
    )
    train.add_argument(
        "--out", type=Path, default=Path("scrpriors-depth"), help="run folder (default: scrpriors-depth)"
    )
    _add_device_option(train)
    add_config_options(train, DepthTrainConfig)
    train.set_defaults(run=_run_train_depth_network)


def _add_train_diffusion_prior(commands: argparse._SubParsersAction) -> None:
    train = commands.add_parser(
        "train-diffusion-prior",
        help="train the point-cloud diffusion prior (PVCNN2 DDPM) on indoor point clouds",
        description="Train the DDPM noise estimator on point clouds: ScanNet scans (scans/<s>/<s>_vh_clean.ply), "
        "the points.ply of `synth` scenes, or any .ply / .npz (array 'points') / .bin (float32 x y z r g b). "
        "Each cloud is centred in x and y; samples of 5120 points are rotated, scaled U(0.5, 1.5), shifted "
        "N(0, I) and scaled by 1/20. Writes OUT/checkpoint.pt and OUT/prior.pt (for --diffusion-prior); "
        "running the same command again resumes.",
    )
    train.add_argument("sources", type=Path, nargs="+", metavar="SOURCE", help="point cloud files or folders")
    train.add_argument("--out", type=Path, required=True, help="run folder")
    _add_device_option(train)
    add_config_options(train, DiffusionTrainConfig)
    train.set_defaults(run=_run_train_diffusion_prior)


def _add_sample_prior(commands: argparse._SubParsersAction) -> None:
    sample = commands.add_parser(
        "sample-prior",
        help="draw point clouds from a diffusion prior and picture them",
        description="Ancestral sampling (200 steps) from a diffusion prior; writes OUT/sample-XX.ply (metres) "
        "and OUT/samples.png.",
    )
    sample.add_argument("--prior", default="rooms", help="shipped prior name or file (default: rooms)")
    sample.add_argument("--out", type=Path, required=True, help="new folder for the samples")
    sample.add_argument("--count", type=_bounded(int, minimum=1), default=4, help="clouds to draw (default: 4)")
    sample.add_argument(
        "--points", type=_bounded(int, minimum=1), default=5120, help="points per cloud (default: 5120)"
    )
    sample.add_argument("--seed", type=_bounded(int, minimum=0), default=0, help="seed (default: 0)")
    _add_device_option(sample)
    sample.set_defaults(run=_run_sample_prior)


def _add_evaluate_depth(commands: argparse._SubParsersAction) -> None:
    evaluate = commands.add_parser(
        "evaluate-depth",
        help="compare the depth of a map's scene coordinates with measured depth",
        description="For every frame of SCENE (RGB-D, posed): the camera depth of the map's predicted scene "
        "coordinates against measured depth: Abs Rel, Sq Rel, RMSE, RMSE log, delta < 1.25 / 1.25^2 / 1.25^3. "
        "Predicted depths are clamped to 1..65535 mm so that none is dropped. Beside it, the depth network's "
        "depth at the same pixels (--depth-network none leaves it out).",
    )
    evaluate.add_argument("map", type=Path, metavar="MAP", help="map file written by `map`")
    evaluate.add_argument("scene", type=Path, metavar="SCENE", help=SCENE_HELP)
    evaluate.add_argument(
        "--depth-out",
        type=Path,
        help="new folder for one 16-bit PNG (mm) per frame at the prediction resolution: "
        "PNG pixel (i, j) is image pixel (8j + 4, 8i + 4)",
    )
    evaluate.add_argument(
        "--depth-network",
        default="scrpriors",
        help="depth network scored beside the map: 'scrpriors' (shipped), a depth.pt, or none (default: scrpriors)",
    )
    _add_device_option(evaluate)
    _add_scene_options(evaluate, "train")
    evaluate.set_defaults(run=_run_evaluate_depth)


def _run_map(args: argparse.Namespace) -> None:
    import torch

    from scrpriors.mapping.config import config_from_preset, default_preset
    from scrpriors.mapping.trainer import map_scene

    preset = args.preset or default_preset(torch.cuda.is_available())
    config = config_from_preset(preset, **config_overrides(args, MappingConfig))
    scene = _scene(args, args.scene)
    print(f"mapping {len(scene)} frames of {args.scene} (preset {preset}, prior {config.prior})")
    result = map_scene(scene, args.map, config)
    print(
        f"map written to {result.map_path}: {result.iterations} iterations, "
        f"buffer {result.buffer_seconds:.0f} s, training {result.training_seconds:.0f} s"
    )


def _run_localize(args: argparse.Namespace) -> None:
    from scrpriors.localize.localizer import localize_scene

    ransac = replace(RansacConfig(), **config_overrides(args, RansacConfig))
    config = replace(LocalizeConfig(), **config_overrides(args, LocalizeConfig), ransac=ransac)
    scene = _scene(args, args.query)
    result = localize_scene(args.map, scene, config, args.poses_out)
    print(f"{len(result.queries)} poses written to {args.poses_out} ({result.ms_per_frame:.0f} ms per image)")
    for line in result.summary.lines() if result.summary else ["no ground-truth poses: accuracy not computed"]:
        print(line)


def _run_reconstruct(args: argparse.Namespace) -> None:
    import torch

    from scrpriors.mapping.config import default_preset
    from scrpriors.sfm.config import config_from_preset
    from scrpriors.sfm.inputs import prepare_input
    from scrpriors.sfm.reconstruct import reconstruct

    preset = args.preset or default_preset(torch.cuda.is_available())
    config = config_from_preset(preset, **config_overrides(args, ReconstructConfig))
    needs_depth = config.prior in PRIORS and PRIORS[config.prior].needs_depth
    scene = _scene(args, args.images)
    inputs = prepare_input(scene, config.focal, args.depth, args.seed_depth, use_scene_depth=needs_depth)
    print(f"reconstructing {len(inputs)} images of {args.images} (preset {preset}, prior {config.prior})")
    result = reconstruct(inputs, args.out, config)
    print(
        f"{result.registered} of {result.images} images registered (more than {PAPER_MIN_CONFIDENCE} inliers) in "
        f"{len(result.rounds) - 2} rounds, "
        f"focal {result.focal:.1f} px, {result.seconds / 60:.1f} min; written to {result.out}"
    )
    if result.registered == 0:
        print("no image registered, not even the seed: poses_final.txt lists every image with its best pose and "
              "inlier count. Try the camera's --focal, another --seed or more overlapping images")
    elif result.registered == 1:
        print("only one image registered: poses_final.txt lists every image with its best pose and inlier count")


def _run_evaluate_poses(args: argparse.Namespace) -> None:
    from scrpriors.eval.pose_evaluation import evaluate_poses, write_evaluation
    from scrpriors.sfm.poses_file import RECORD_FILE, read_poses_file

    if args.json:
        check_output_file(args.json, "the JSON figures")
    entries = read_poses_file(args.poses)
    held = sum(e.held for e in entries)
    if held:
        print(f"{held} poses held from COLMAP's start count as registered ({args.poses.parent / RECORD_FILE})")
    evaluation = evaluate_poses(entries, _scene(args, args.truth), args.min_confidence, args.inlier_threshold)
    print(evaluation.table())
    if args.json:
        write_evaluation(args.json, evaluation)
        print(f"written to {args.json}")


def _run_fit_depth_prior(args: argparse.Namespace) -> None:
    from scrpriors.prior_models.depth_prior import fit_depth_prior, save_depth_prior

    check_output_file(args.out, "the depth prior")
    prior = fit_depth_prior([_scene(args, folder) for folder in args.scenes], args.max_frames, args.seed)
    save_depth_prior(args.out, prior)
    print(f"Laplace depth prior mu = {prior.mu:.3f} m, b = {prior.b:.3f} m written to {args.out}")


def _run_convert(args: argparse.Namespace) -> None:
    from scrpriors.data.ace_format import write_ace_split

    scene = _scene(args, args.scene)
    write_ace_split(scene, args.out)
    print(f"{len(scene)} frames written to {args.out}")


def _run_synth(args: argparse.Namespace) -> None:
    from scrpriors.data.synthetic.generate import synthesize_scene
    from scrpriors.progress import track

    config = replace(SynthConfig(), **config_overrides(args, SynthConfig))
    check_output_folder(args.out, "the scenes")
    seeds = range(args.first_seed, args.first_seed + args.scenes)
    for seed in track(seeds, desc="scenes", unit="scene"):
        folder = args.out / f"scene-{seed:04d}"
        if folder.exists():
            print(f"{folder} exists; skipped")
            continue
        synthesize_scene(seed, folder, config)
    print(f"{args.scenes} scenes in {args.out}")


def _run_demo(args: argparse.Namespace) -> None:
    from scrpriors.demo import run_demo

    start = time.perf_counter()
    summary = run_demo(args.out, replace(DemoConfig(), **config_overrides(args, DemoConfig)))
    print(summary.read_text().split("\n\n![")[0])
    print(f"\nreport written to {summary} ({time.perf_counter() - start:.0f} s)")


def _run_pretrain_encoder(args: argparse.Namespace) -> None:
    from scrpriors.pretrain.trainer import pretrain_encoder
    from scrpriors.runtime import resolve_device

    config = replace(PretrainConfig(), **config_overrides(args, PretrainConfig))
    result = pretrain_encoder(args.out, config, resolve_device(args.device), arguments=args.argv)
    if os.environ.get("RANK", "0") != "0":
        return  # under torchrun, the main process reports for all
    print(
        f"encoder after {result.step} of {config.steps} steps written to {result.weights} (record {result.record}); "
        f"held-out match precision {100 * result.precision:.1f} %"
    )


def _run_train_depth_network(args: argparse.Namespace) -> None:
    from scrpriors.monodepth.training import train_depth_network
    from scrpriors.runtime import resolve_device

    config = replace(DepthTrainConfig(), **config_overrides(args, DepthTrainConfig))
    result = train_depth_network(args.out, config, resolve_device(args.device), arguments=args.argv)
    figures = ", ".join(f"{name} {value:.3f}" for name, value in result.validation.items() if name != "step")
    print(f"depth network after {result.step} of {config.steps} steps written to {result.weights} "
          f"(record {result.record}); held-out rooms: {figures or 'none'}")


def _run_train_diffusion_prior(args: argparse.Namespace) -> None:
    from scrpriors.prior_models.diffusion_training import train_diffusion_prior
    from scrpriors.runtime import resolve_device

    config = replace(DiffusionTrainConfig(), **config_overrides(args, DiffusionTrainConfig))
    result = train_diffusion_prior(args.sources, args.out, config, resolve_device(args.device))
    print(f"diffusion prior after {result.step} of {config.steps} steps (loss {result.loss:.4f}) in {result.prior}")


def _run_sample_prior(args: argparse.Namespace) -> None:
    from scrpriors.prior_models.sampling import sample_prior
    from scrpriors.runtime import resolve_device

    picture = sample_prior(args.prior, args.out, args.count, args.points, args.seed, resolve_device(args.device))
    print(f"{args.count} point clouds in {args.out}; picture {picture}")


def _run_evaluate_depth(args: argparse.Namespace) -> None:
    from scrpriors.eval.depth_evaluation import evaluate_depth
    from scrpriors.monodepth.network import load_depth_network
    from scrpriors.runtime import resolve_device

    scene = _scene(args, args.scene)
    network = None
    if args.depth_network != "none":
        network = load_depth_network(args.depth_network, resolve_device(args.device))
    report = evaluate_depth(args.map, scene, args.depth_out, args.device, network)
    print(f"depth of {args.map}'s predictions on {len(scene)} frames of {args.scene}:")
    print("| depth | " + " | ".join(report.map) + " |\n" + "|---" * (len(report.map) + 1) + "|")
    rows = {"map": report.map} | ({} if report.network is None else {f"depth network ({args.depth_network})":
                                                                       report.network})
    for name, metrics in rows.items():
        print(f"| {name} | " + " | ".join(f"{value:.3f}" for value in metrics.values()) + " |")
    if args.depth_out:
        print(f"depth maps written to {args.depth_out}")


def main(argv: list[str] | None = None) -> int:
    args = _build_parser().parse_args(argv)
    args.argv = sys.argv[1:] if argv is None else list(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s"
    )
    try:
        cpu_compute_dtype()  # a bad SCRPRIORS_CPU_PRECISION stops here, before any work
        args.run(args)
    except (OSError, ValueError, RuntimeError) as error:
        print(f"scrpriors: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("scrpriors: interrupted; run the same command again to resume", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
