"""Global descriptors for GLACE on RedKitchen b100: recall@1 of a mapping image within
1 m / 30 deg of each query, for the pooled-encoder variants and any features.npy files.

    python benchmarks/retrieval.py [--out runs/redkitchen-b100] [--short-side PX]
        [--files MAPPING.npy QUERY.npy] [--write DIR]

Variants of the default descriptor (scrpriors/global_features/pooled.py), all from the
shipped encoder's feature map of the un-augmented image:
  mean:      mean-pooled features, L2-normalised (512-d);
  cellnorm:  each cell L2-normalised before pooling;
  +pca:      centred on the mapping images' mean, projected on their 256 principal directions;
  +whiten:   the same, each direction scaled to unit variance.
"""

from __future__ import annotations

import argparse
import logging
import platform
from datetime import date
from pathlib import Path

import torch
import torch.nn.functional as F
from redkitchen import prepare

from scrpriors.data import load_scene
from scrpriors.data.scene import Scene
from scrpriors.geometry import pose_errors
from scrpriors.global_features.features_file import read_features_file, write_features_file
from scrpriors.global_features.pooled import fit_pca, pool
from scrpriors.localize.localizer import image_features
from scrpriors.nets.encoder import load_encoder
from scrpriors.nets.image_input import SHORT_SIDE
from scrpriors.runtime import resolve_device

THRESHOLDS = ((1.0, 30.0), (0.25, 10.0))
"""(metres, degrees): the issue's recall criterion, and a stricter one that tells descriptors apart."""


def pooled(scene: Scene, encoder: torch.nn.Module, short_side: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(N, 512) mean-pooled and (N, 512) cell-normalised-then-pooled features of every frame."""
    device = resolve_device("cpu")
    means, cellnorms = [], []
    for frame in scene.frames:
        features, _, _ = image_features(encoder, frame.load_rgb(), frame.intrinsics, device, short_side)
        means.append(pool(features))
        cellnorms.append(pool(F.normalize(features.float(), dim=1)))
    return torch.cat(means), torch.cat(cellnorms)


def recall_at_1(
    mapping_nd: torch.Tensor, query_qd: torch.Tensor, mapping: Scene, query: Scene, metres: float, degrees: float
) -> float:
    nearest = (query_qd @ mapping_nd.T).argmax(1)
    hits = 0
    for q, m in enumerate(nearest.tolist()):
        rotation_deg, translation_m = pose_errors(mapping.frames[m].cam_to_world, query.frames[q].cam_to_world)
        hits += translation_m <= metres and rotation_deg <= degrees
    return 100.0 * hits / len(query)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="runs/redkitchen-b100")
    parser.add_argument("--short-side", type=int, default=SHORT_SIDE)
    parser.add_argument("--files", nargs=2, metavar=("MAPPING_NPY", "QUERY_NPY"), help="also score these")
    parser.add_argument(
        "--write",
        type=Path,
        help="write each variant as DIR/VARIANT.mapping.npy and .query.npy, for map --global-features",
    )
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    mapping_folder, query_folder = prepare(Path(args.out))
    mapping, query = load_scene(mapping_folder), load_scene(query_folder)
    encoder, _ = load_encoder("scrpriors")
    map_mean, map_cell = pooled(mapping, encoder, args.short_side)
    query_mean, query_cell = pooled(query, encoder, args.short_side)
    variants = {
        "mean": (F.normalize(map_mean, dim=1), F.normalize(query_mean, dim=1)),
        "cellnorm": (F.normalize(map_cell, dim=1), F.normalize(query_cell, dim=1)),
    }
    for name, (mapping_nc, query_qc) in {"mean": (map_mean, query_mean), "cellnorm": (map_cell, query_cell)}.items():
        for whiten in (False, True):
            projection = fit_pca(mapping_nc, whiten=whiten)
            variants[f"{name}+{'whiten' if whiten else 'pca'}"] = projection(mapping_nc), projection(query_qc)
    mapping_names, query_names = [f.name for f in mapping.frames], [f.name for f in query.frames]
    if args.files:
        mapping_file, query_file = args.files
        variants["file"] = (
            torch.from_numpy(read_features_file(Path(mapping_file), mapping_names)),
            torch.from_numpy(read_features_file(Path(query_file), query_names)),
        )
    if args.write:
        args.write.mkdir(parents=True, exist_ok=True)
        for name, (mapping_nd, query_qd) in variants.items():
            write_features_file(args.write / f"{name}.mapping.npy", mapping_nd.numpy(), mapping_names)
            write_features_file(args.write / f"{name}.query.npy", query_qd.numpy(), query_names)
    print(
        f"\nRedKitchen b100 recall@1, short side {args.short_side}, "
        f"{platform.processor() or platform.machine()}, {date.today()}\n"
    )
    print("| descriptor | dimensions | " + " | ".join(f"{m:g} m / {d:g} deg %" for m, d in THRESHOLDS) + " |")
    print("|---|---|" + "---|" * len(THRESHOLDS))
    for name, (mapping_nd, query_qd) in variants.items():
        cells = [f"{recall_at_1(mapping_nd, query_qd, mapping, query, m, d):.1f}" for m, d in THRESHOLDS]
        print(f"| {name} | {mapping_nd.shape[1]} | " + " | ".join(cells) + " |")
    print(
        "| oracle (a mapping image within reach) | - | "
        + " | ".join(f"{oracle(mapping, query, m, d):.1f}" for m, d in THRESHOLDS)
        + " |"
    )


def oracle(mapping: Scene, query: Scene, metres: float, degrees: float) -> float:
    """Share of queries with any mapping image within the thresholds: recall@1's ceiling."""
    hits = 0
    for frame in query.frames:
        errors = [pose_errors(m.cam_to_world, frame.cam_to_world) for m in mapping.frames]
        hits += any(t <= metres and r <= degrees for r, t in errors)
    return 100.0 * hits / len(query)


if __name__ == "__main__":
    main()
