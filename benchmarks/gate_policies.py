"""Which heads an ensemble should run for a query: every way of choosing them, scored on one pass.

    python benchmarks/gate_policies.py MAP QUERY_SCENE [--cache HEADS.npz]

Runs RANSAC on every head of MAP for every query of QUERY_SCENE once (about 1 s a query on a
2-core AVX2 CPU for 4 heads), keeps each estimate's inliers and pose errors (in --cache, reused
when it exists), then scores each way of choosing heads: a choice keeps the estimate with most
inliers among the heads it runs, as `localize` does, so each row is what `localize` would put
within 5cm/5deg (and 10cm/5deg) with that gate. Ways: every head; the best head per query (an
oracle); a vote of the K nearest mapping images by global descriptor for at most 2 heads (the
gate before commit a725e1d); the heads of the 1 or 2 nearest clusters (each head ranked by its
mapping image nearest the query, `localize --gate-heads`); and a cascade that runs the second
nearest cluster's head only below T inliers of the first. Prints one markdown table.
"""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path

import numpy as np
import torch

from scrpriors.data import load_scene
from scrpriors.geometry import pose_errors
from scrpriors.localize.head_gate import nearest_heads
from scrpriors.localize.localizer import ScenePredictor
from scrpriors.localize.ransac import RansacConfig, estimate_pose
from scrpriors.progress import track

VOTE_NEIGHBOURS = (5, 20, 50, 100)
CASCADE_INLIERS = (800, 1000, 1200, 1500)


def every_head(map_path: Path, query: Path) -> dict[str, np.ndarray]:
    """Per query (Q) and head (H): inliers_qh, rotation_deg_qh, translation_m_qh; and the
    query's similarity to each mapping image, similarity_qf, with head_f of each image."""
    predictor = ScenePredictor(map_path)
    gate = predictor.scene_map.gate
    if gate is None:
        raise ValueError(f"{map_path}: not an ensemble map with a gate (map it with --clusters N)")
    similarity, inliers, rotation, translation = [], [], [], []
    for frame in track(load_scene(query).frames, desc="every head", unit="img"):
        features, pixels_n2, intrinsics = predictor.features(frame)
        similarity.append(gate.similarity(features).numpy())
        estimates = [estimate_pose(pixels_n2, coords_n3, intrinsics, RansacConfig())
                     for coords_n3 in predictor.coordinates(features)]
        inliers.append([e.inliers for e in estimates])
        errors = [pose_errors(e.cam_to_world, frame.cam_to_world) for e in estimates]
        rotation.append([r for r, _ in errors])
        translation.append([t for _, t in errors])
    return {"similarity_qf": np.array(similarity), "head_f": gate.head_f.numpy(), "inliers_qh": np.array(inliers),
            "rotation_deg_qh": np.array(rotation), "translation_m_qh": np.array(translation)}


def _vote(similarity_f: np.ndarray, head_f: np.ndarray, neighbours: int) -> list[int]:
    """The gate before commit a725e1d: at most 2 heads, most votes of the nearest images first."""
    nearest = np.argsort(-similarity_f, kind="stable")[:neighbours]
    return [head for head, _ in Counter(head_f[nearest].tolist()).most_common(2)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("map", type=Path, metavar="MAP", help="an ensemble map (scrpriors map --clusters N)")
    parser.add_argument("query", type=Path, metavar="QUERY_SCENE", help="query frames with ground-truth poses")
    parser.add_argument("--cache", type=Path, help="every head's estimates: written once, then read")
    args = parser.parse_args()
    if args.cache is not None and args.cache.is_file():
        runs = dict(np.load(args.cache))
    else:
        runs = every_head(args.map, args.query)
        if args.cache is not None:
            np.savez(args.cache, **runs)
    inliers_qh, head_f = runs["inliers_qh"], runs["head_f"]
    similarity_qf = runs["similarity_qf"]
    rotation_qh, translation_qh = runs["rotation_deg_qh"], runs["translation_m_qh"]
    queries, heads = inliers_qh.shape
    head_f_t = torch.from_numpy(head_f).long()
    nearest_qh = [nearest_heads(torch.from_numpy(similarity_qf[q]), head_f_t, heads) for q in range(queries)]

    def row(name: str, chosen: list[list[int]]) -> str:
        best = np.array([c[int(np.argmax(inliers_qh[q, c]))] for q, c in enumerate(chosen)])
        rotation, translation = rotation_qh[np.arange(queries), best], translation_qh[np.arange(queries), best]
        within = [100 * np.mean((rotation < 5) & (translation < metres)) for metres in (0.05, 0.10)]
        return f"| {name} | {np.mean([len(c) for c in chosen]):.2f} | {within[0]:.1f} | {within[1]:.1f} |"

    lines = ["| heads run | heads per query | 5cm/5deg % | 10cm/5deg % |", "|---|---|---|---|"]
    lines.append(row("every head", [list(range(heads))] * queries))
    oracle = [[int(np.argmin(translation_qh[q] + 1e3 * (rotation_qh[q] >= 5)))] for q in range(queries)]
    lines.append(row("the best head per query (oracle)", oracle))
    for neighbours in VOTE_NEIGHBOURS:
        chosen = [_vote(similarity_qf[q], head_f, neighbours) for q in range(queries)]
        lines.append(row(f"vote of the {neighbours} nearest images, at most 2", chosen))
    for count in (1, 2):
        lines.append(row(f"the {count} nearest cluster(s)", [n[:count] for n in nearest_qh]))
    for threshold in CASCADE_INLIERS:
        chosen = [n[:1] if inliers_qh[q, n[0]] >= threshold else n[:2] for q, n in enumerate(nearest_qh)]
        lines.append(row(f"nearest cluster, the second below {threshold} inliers", chosen))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
