"""The CUDA path in one run (issue 29): map RedKitchen b100 with the paper preset, localize
its queries, reconstruct every 5th frame; minutes and accuracy beside ACE's.

RedKitchen (122 MB with depth) does not fit the 64 MiB a device call carries, so the frames
this script needs travel as a bundle: colour images, poses and camera-intrinsics.txt of the
600 frames that are mapping frames of b100 (frames with (i // 100) % 2 == 0) or every 5th
frame (the reconstruction's 200 images); the 100 query frames among them (every 5th of b100's
500) are localized. Depth is not needed: every stage runs from RGB.

Here, on a CPU machine, once:

    echo /gpu_data/ >> .git/info/exclude && python benchmarks/gpu.py --bundle gpu_data
    echo /.whl/ >> .git/info/exclude
    python3 -m pip download --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \\
        --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 \\
        -d .whl poselib trimesh

There, on the device (carry gpu_data and .whl):

    python3 -m pip install -q --no-index --no-deps --target /tmp/site .whl/*.whl && export PYTHONPATH=/tmp/site:.
    python3 benchmarks/gpu.py --data gpu_data --out $OUT/gpu

Each stage runs on its own: one that fails prints its traceback and the others still run.
The table gives ACE's published figures beside ours (mapping 5 min on a V100, 98.6 % at
5cm/5deg on RedKitchen; ACE scores against the SfM pseudo ground truth, this script against
the dataset's own poses, which lie a median 3.3-5.1 cm from it: docs/results.md).
"""

from __future__ import annotations

import argparse
import re
import shutil
import time
import traceback
from collections.abc import Callable
from pathlib import Path

import torch

from scrpriors.data import load_scene
from scrpriors.data.scene import Scene
from scrpriors.eval.pose_evaluation import evaluate_poses
from scrpriors.localize.localizer import LocalizeConfig, localize_scene
from scrpriors.mapping.config import config_from_preset as mapping_preset
from scrpriors.mapping.trainer import map_scene
from scrpriors.sfm.config import config_from_preset as reconstruct_preset
from scrpriors.sfm.inputs import prepare_input
from scrpriors.sfm.outputs import POSES_FILE
from scrpriors.sfm.poses_file import read_poses_file
from scrpriors.sfm.reconstruct import reconstruct

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "7scenes-redkitchen"
ACE_MAPPING_MINUTES = 5.0
ACE_5CM5DEG = 98.6


def frame_number(name: str) -> int:
    return int(re.search(r"frame-(\d+)", name).group(1))


def is_mapping(number: int) -> bool:
    return (number // 100) % 2 == 0


def write_bundle(source: Path, bundle: Path) -> None:
    """Copy what the device run reads (see the module's docstring) from `source` to `bundle`."""
    bundle.mkdir(parents=True, exist_ok=False)
    shutil.copyfile(source / "camera-intrinsics.txt", bundle / "camera-intrinsics.txt")
    count = 0
    for color in sorted(source.glob("frame-*.color.*")):
        number = frame_number(color.name)
        if is_mapping(number) or number % 5 == 0:
            shutil.copyfile(color, bundle / color.name)
            pose = color.name.split(".")[0] + ".pose.txt"
            shutil.copyfile(source / pose, bundle / pose)
            count += 1
    size_mb = sum(p.stat().st_size for p in bundle.iterdir()) / 1e6
    print(f"{bundle}: {count} frames, {size_mb:.1f} MB")


def subset(scene: Scene, keep: Callable[[int], bool]) -> Scene:
    return scene.subset([i for i, f in enumerate(scene.frames) if keep(frame_number(f.name))])


def stage(name: str, rows: list[tuple[str, str, str]], run: Callable[[], tuple[str, str]], ace: str) -> None:
    """Run one stage, timed; a failure is printed and recorded, and the next stage runs."""
    start = time.perf_counter()
    try:
        ours = run()
        rows.append((name, f"{(time.perf_counter() - start) / 60:.1f}", ours[0] + " | " + ours[1] + " | " + ace))
    except Exception:  # noqa: BLE001 - every stage is reported, whichever breaks
        traceback.print_exc()
        rows.append((name, f"{(time.perf_counter() - start) / 60:.1f}", "failed (traceback above) | | " + ace))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--bundle", type=Path, help="write the frames the device run needs here, and stop")
    parser.add_argument("--data", type=Path, default=DATA, help="RedKitchen, or a bundle of it (default: the data)")
    parser.add_argument("--out", type=Path, default=Path("runs/gpu"))
    parser.add_argument("--reconstruct-preset", default="cpu", choices=("cpu", "paper"))
    args = parser.parse_args()
    if args.bundle:
        write_bundle(DATA, args.bundle)
        return
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    name = torch.cuda.get_device_name() if device.type == "cuda" else "CPU (no CUDA)"
    bf16 = device.type == "cuda" and torch.cuda.is_bf16_supported()
    print(f"torch {torch.__version__}, {name}, bf16 {bf16}")
    scene = load_scene(args.data)
    mapping, queries = subset(scene, is_mapping), subset(scene, lambda n: not is_mapping(n) and n % 5 == 0)
    every_5th = subset(scene, lambda n: n % 5 == 0)
    args.out.mkdir(parents=True, exist_ok=True)
    map_path = args.out / "b100.map.pt"
    rows: list[tuple[str, str, str]] = []

    def map_b100() -> tuple[str, str]:
        map_path.unlink(missing_ok=True)
        result = map_scene(mapping, map_path, mapping_preset("paper", device=device.type))
        return f"{len(mapping)} images, {result.iterations} iterations", "-"

    def localize_queries() -> tuple[str, str]:
        located = localize_scene(map_path, queries, LocalizeConfig(device=device.type))
        summary = located.summary
        return (f"{len(queries)} queries, {located.ms_per_frame:.0f} ms each",
                f"{summary.percent_within['5cm/5deg']:.1f} % 5cm/5deg, median {100 * summary.median_translation_m:.1f}"
                f" cm / {summary.median_rotation_deg:.2f} deg")

    def reconstruct_every_5th() -> tuple[str, str]:
        out = args.out / "reconstruction"
        for folder in (out, out.with_name(out.name + ".work")):
            shutil.rmtree(folder, ignore_errors=True)
        config = reconstruct_preset(args.reconstruct_preset, device=device.type)
        reconstruct(prepare_input(every_5th), out, config)
        entries = read_poses_file(out / POSES_FILE)
        what = f"{len(every_5th)} images, preset {args.reconstruct_preset}"
        registered = sum(entry.registered() for entry in entries)
        if registered < 3:
            return what, f"{registered} registered: too few to align to the ground truth"
        evaluation = evaluate_poses(entries, every_5th)
        return what, f"{evaluation.registration_percent:.1f} % registered, ATE {100 * evaluation.ate_rmse_m:.1f} cm"

    stage("map (paper preset)", rows, map_b100, f"{ACE_MAPPING_MINUTES:.0f} min on a V100")
    stage("localize", rows, localize_queries, f"{ACE_5CM5DEG} % (SfM pseudo ground truth)")
    stage("reconstruct", rows, reconstruct_every_5th, "-")
    print(f"\n{name}\n\n| stage | minutes | what | accuracy | ACE |\n|---|---|---|---|---|")
    for row in rows:
        print(f"| {row[0]} | {row[1]} | {row[2]} |")


if __name__ == "__main__":
    main()
