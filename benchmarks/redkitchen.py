"""RedKitchen b100: map with no prior and with each prior, localize, print the table.

Split "b100" of ../shared/data/7scenes-redkitchen: mapping frames are those with
(i // 100) % 2 == 0, queries the others (500 / 500). Both are first written in the ACE
folder format (depth registered to RGB), as a user would prepare them. Rows of earlier
runs (other priors or encoders) are kept in OUT/results.json and printed with the new ones.

    python benchmarks/redkitchen.py [--out runs/redkitchen-b100] [--priors none laplace-nll ...]
        [--encoder random:0 | dense-sift | FILE] [--iterations N] [--buffer-size N] [--short-side PX]
        [--data SEQUENCE_FOLDER] [--block N] [--cycle-beta1]
        [--head glace [--global-features MAPPING.npy QUERY.npy]] [--head-width W] [--clusters N] [--seed S]
        [--gate H [H ...]]

--clusters N maps an ensemble of N heads that share the preset's budget: each head gets
1/N of the iterations and of the buffer, so that rows compare at the same mapping cost.
--gate H ... localizes the ensemble once per value of `localize --gate-heads` (0: every head
runs; H: the heads of the H clusters nearest the query), a row each, so that accuracy, ms per
query and heads run per query compare within one run on one map. Rows with a `gate_neighbours`
are from the gate before (a vote of that many nearest mapping images).

AdamW's beta1 stays at 0.9 (ACE's choice, the package default since it measured 83.4 % against
82.0 %); --cycle-beta1 cycles it against the one-cycle learning rate (PyTorch's default).
Rows from before the beta1 column were cycled.
"""

from __future__ import annotations

import argparse
import itertools
import json
import logging
import platform
import time
from dataclasses import replace
from datetime import date
from pathlib import Path

import torch

from scrpriors.atomic import write_text_atomically
from scrpriors.data import load_scene
from scrpriors.data.ace_format import write_ace_split
from scrpriors.localize.localizer import LocalizeConfig, localize_scene
from scrpriors.localize.ransac import RansacConfig
from scrpriors.mapping.config import config_from_preset
from scrpriors.mapping.trainer import map_scene
from scrpriors.nets.image_input import SHORT_SIDE

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "7scenes-redkitchen"
PRIORS = ("none", "laplace-nll", "laplace-wd", "rgbd-laplace", "dsac-rgbd", "diffusion")
DEFAULT_PRIORS = PRIORS[:-1]


def prepare(out: Path, data: Path = DATA, block: int = 100) -> tuple[Path, Path]:
    """OUT/mapping and OUT/query as ACE split folders: `data`'s frames in alternate blocks of `block`
    (b100 by default). Existing folders are kept, so that a split written beforehand (the SfM pseudo
    ground truth's, by pseudo_gt.py) is used as it is."""
    mapping, query = out / "mapping", out / "query"
    for folder, frames in ((mapping, f"blocks:{block}:even"), (query, f"blocks:{block}:odd")):
        if not folder.exists():
            write_ace_split(load_scene(data, frames=frames), folder)
    return mapping, query


def add_mapping_options(parser: argparse.ArgumentParser) -> None:
    """The options every RedKitchen benchmark shares: where its runs go and how it maps."""
    parser.add_argument("--out", type=Path, default=Path("runs/redkitchen-b100"))
    parser.add_argument(
        "--data",
        type=Path,
        default=DATA,
        help="the 7-Scenes sequence to split (default: ../shared/data/7scenes-redkitchen); give each its own --out",
    )
    parser.add_argument(
        "--block", type=int, default=100, help="mapping and query frames alternate in blocks of this many (b100)"
    )
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--iterations", type=int, default=None, help="override the preset's mapping iterations")
    parser.add_argument("--buffer-size", type=int, default=None, help="override the preset's training buffer")
    parser.add_argument("--short-side", type=int, default=None, help="override the image short side (ACE: 480)")


def check_mapping_options(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Refuses add_mapping_options' bad values (with the settings' own wording) before a folder is written."""
    if not args.data.is_dir():
        parser.error(f"--data {args.data}: no such folder; give a 7-Scenes sequence folder")
    if args.block < 1:
        parser.error(f"--block must be at least 1; got {args.block}")
    try:
        config_from_preset(args.preset, iterations=args.iterations, buffer_size=args.buffer_size,
                           short_side=args.short_side)
    except ValueError as error:
        parser.error(str(error))


def add_gate_options(parser: argparse.ArgumentParser) -> None:
    """How an ensemble map is localized: once per --gate value."""
    parser.add_argument(
        "--gate",
        type=int,
        nargs="+",
        default=[LocalizeConfig().gate_heads],
        metavar="HEADS",
        help="ensembles: localize once per value of localize's --gate-heads (0: every head runs)",
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_mapping_options(parser)
    parser.add_argument("--priors", nargs="+", default=list(DEFAULT_PRIORS), choices=PRIORS)
    parser.add_argument("--head", default="ace", choices=("ace", "glace"), help="ACE's head or GLACE's")
    parser.add_argument(
        "--clusters",
        type=int,
        default=1,
        help="an ensemble of this many heads, sharing the preset's budget (iterations and buffer split evenly)",
    )
    add_gate_options(parser)
    parser.add_argument("--seed", type=int, default=0, help="mapping seed (rows of other seeds are kept apart)")
    parser.add_argument("--head-width", type=int, default=0, help="the head's hidden width (0: the head's own)")
    parser.add_argument("--encoder", default=None, help="encoder weights (default: the package default)")
    parser.add_argument("--solvers", nargs="+", default=["poselib"], choices=["poselib", "dsac"])
    parser.add_argument("--cycle-beta1", action="store_true", help="cycle AdamW's beta1 (PyTorch's one-cycle default)")
    parser.add_argument(
        "--global-features",
        nargs=2,
        metavar=("MAPPING_NPY", "QUERY_NPY"),
        help="--head glace's descriptors from these files (default: pooled from the encoder)",
    )
    args = parser.parse_args()
    check_mapping_options(parser, args)
    logging.basicConfig(level=logging.WARNING)
    mapping_folder, query_folder = prepare(args.out, args.data, args.block)
    results_path = args.out / "results.json"
    earlier = json.loads(results_path.read_text()) if results_path.is_file() else []
    mapping_scene, query_scene = load_scene(mapping_folder), load_scene(query_folder)
    rows = []
    for prior in args.priors:
        overrides = {"prior": prior, "encoder": args.encoder, "iterations": args.iterations}
        overrides["buffer_size"] = args.buffer_size
        overrides |= {"short_side": args.short_side, "head": args.head, "clusters": args.clusters}
        overrides |= {"head_width": args.head_width, "seed": args.seed}
        mapping_features, query_features = args.global_features or (None, None)
        overrides["global_features"] = mapping_features
        config = config_from_preset(args.preset, **overrides, cycle_beta1=args.cycle_beta1)
        if args.clusters > 1:
            config = replace(
                config, iterations=config.iterations // args.clusters, buffer_size=config.buffer_size // args.clusters
            )
        encoder_stem = Path(config.encoder).stem.replace(":", "")
        beta1 = "cycled" if config.cycle_beta1 else "fixed"
        suffix = ".cycled-beta1" if config.cycle_beta1 else ""
        suffix += "" if config.short_side == SHORT_SIDE else f".short{config.short_side}"
        suffix += "" if args.buffer_size is None else f".buffer{args.buffer_size}"
        suffix += "" if config.head == "ace" else f".{config.head}"
        suffix += "" if config.head_width == 0 else f".w{config.head_width}"
        descriptor = "pooled" if mapping_features is None else Path(mapping_features).name.split(".")[0]
        suffix += "" if descriptor == "pooled" else f".{descriptor}"
        suffix += "" if config.clusters == 1 else f".x{config.clusters}"
        suffix += "" if config.seed == 0 else f".seed{config.seed}"
        map_path = args.out / f"{prior}.{encoder_stem}.{config.iterations}{suffix}.map.pt"
        start = time.perf_counter()
        result = map_scene(mapping_scene, map_path, config)
        map_seconds = time.perf_counter() - start
        gates = args.gate if config.clusters > 1 else [None]
        for solver, gate_heads in itertools.product(args.solvers, gates):
            gate = {} if gate_heads is None else {"gate_heads": gate_heads}
            localize_config = LocalizeConfig(
                global_features=query_features, ransac=replace(RansacConfig(), solver=solver), **gate
            )
            gate_suffix = "" if gate_heads is None else f".gate{gate_heads}"
            poses = map_path.with_suffix("").with_suffix(f".{solver}{gate_suffix}.poses.txt")
            located = localize_scene(map_path, query_scene, localize_config, poses)
            summary = located.summary
            rows.append(
                {
                    "prior": prior,
                    "solver": solver,
                    "map_minutes": map_seconds / 60,
                    "iterations": result.iterations,
                    "buffer_size": config.buffer_size * config.clusters,
                    "head": config.head,
                    "head_width": config.head_width or None,
                    "seed": config.seed,
                    "clusters": config.clusters,
                    "global_features": descriptor if config.head == "glace" else None,
                    "map_mb": map_path.stat().st_size / 1e6,
                    "short_side": config.short_side,
                    "5cm5deg": summary.percent_within["5cm/5deg"],
                    "10cm5deg": summary.percent_within["10cm/5deg"],
                    "median_cm": summary.median_translation_m * 100,
                    "median_deg": summary.median_rotation_deg,
                    "reloc_ms": located.ms_per_frame,
                    "gate_heads": gate_heads,
                    "heads_per_query": sum(len(q.heads) for q in located.queries) / len(located.queries),
                    "encoder": result.encoder,
                    "beta1": beta1,
                }
            )
            print(json.dumps(rows[-1]), flush=True)

    def key(row: dict) -> tuple:
        # Rows from before the buffer column were all mapped with the cpu preset's 1M features.
        setting = row["iterations"], row.get("buffer_size", 1_000_000), row.get("short_side", SHORT_SIDE)
        architecture = row.get("head", "ace"), row.get("head_width"), row.get("clusters", 1), row.get("global_features")
        run = row["prior"], row["solver"], row["encoder"], row.get("beta1", "cycled"), row.get("seed", 0)
        # Ensembles localized before the gate ran every head (gate_heads 0); the first gate voted.
        gate = row.get("gate_heads", 0 if row.get("clusters", 1) > 1 else None), row.get("gate_neighbours")
        return *run, *setting, *architecture, *gate

    measured = {key(r) for r in rows}
    rows = [r for r in earlier if key(r) not in measured] + rows
    rows.sort(key=lambda r: (r["encoder"], PRIORS.index(r["prior"]), r["solver"], r.get("beta1", "cycled")))
    print(
        f"\nRedKitchen b100, preset {args.preset}, {platform.processor() or platform.machine()}, "
        f"{torch.get_num_threads()} threads, {date.today()}\n"
    )
    header = ["head", "prior", "solver", "mapping min", "iterations", "buffer", "short side", "map MB"]
    header += ["5cm/5deg %", "10cm/5deg %", "median cm / deg"]
    header += ["reloc ms/frame", "heads/query", "encoder", "beta1"]
    print("| " + " | ".join(header) + " |")
    print("|---" * len(header) + "|")
    for r in rows:
        clusters = r.get("clusters", 1)
        head = r.get("head", "ace") + ("" if clusters == 1 else f" x{clusters}")
        head += f" w{r['head_width']}" if r.get("head_width") else ""
        head += f" seed {r['seed']}" if r.get("seed") else ""
        head += f" ({r['global_features']})" if r.get("global_features") else ""
        gate_heads = r.get("gate_heads", 0 if clusters > 1 else None)
        vote = r.get("gate_neighbours")
        if gate_heads == 0:
            head += " every head"
        elif gate_heads is not None:
            head += f" gate: nearest {gate_heads} clusters" if vote is None else f" gate {gate_heads}, vote of {vote}"
        cells = [head, r["prior"], r["solver"], f"{r['map_minutes']:.1f}", str(r["iterations"])]
        cells += [f"{r.get('buffer_size', 1_000_000) / 1e6:g}M", str(r.get("short_side", SHORT_SIDE))]
        cells += ["-" if "map_mb" not in r else f"{r['map_mb']:.1f}"]
        cells += [f"{r['5cm5deg']:.1f}"]
        cells += [f"{r['10cm5deg']:.1f}", f"{r['median_cm']:.1f} / {r['median_deg']:.2f}", f"{r['reloc_ms']:.0f}"]
        cells += ["-" if "heads_per_query" not in r else f"{r['heads_per_query']:.2f}"]
        cells += [r["encoder"], r.get("beta1", "cycled")]
        print("| " + " | ".join(cells) + " |")
    write_text_atomically(results_path, json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
