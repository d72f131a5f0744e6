"""RedKitchen b100 with fewer mapping frames: relocalization accuracy and the depth error
of the mapping frames' scene coordinates, per prior, and the mapping time of each.

    python benchmarks/sparse_mapping.py [--rates 1 5 20 50] [--priors none laplace-nll laplace-wd diffusion]
        [--iterations N] [--seed S] (and redkitchen.py's --out, --data, --block, --preset, --buffer-size,
        --short-side)

Mapping uses every RATE-th of the 500 mapping frames; the 500 queries stay. Rows
accumulate in OUT/sparse.json (re-running a (rate, prior, iterations, seed, buffer, short side)
replaces its row).
"""

from __future__ import annotations

import argparse
import json
import logging
import time

from redkitchen import add_mapping_options, check_mapping_options, prepare

from scrpriors.atomic import write_text_atomically
from scrpriors.data import load_scene
from scrpriors.eval.depth_evaluation import evaluate_depth
from scrpriors.localize.localizer import LocalizeConfig, localize_scene
from scrpriors.mapping.config import config_from_preset
from scrpriors.mapping.trainer import map_scene
from scrpriors.nets.image_input import SHORT_SIDE

PRIORS = ("none", "laplace-nll", "laplace-wd", "diffusion")


def _key(row: dict) -> tuple:
    """Rows with the same key are the same measurement (rows from before the buffer and short-side
    columns used the cpu preset's)."""
    setting = row.get("buffer_size", 1_000_000), row.get("short_side", SHORT_SIDE)
    return row["rate"], row["prior"], row["iterations"], row["seed"], *setting


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_mapping_options(parser)
    parser.add_argument("--rates", type=int, nargs="+", default=[1, 5, 20, 50])
    parser.add_argument("--priors", nargs="+", default=list(PRIORS), choices=PRIORS)
    parser.add_argument("--seed", type=int, default=0, help="mapping seed, to see how much a row moves between runs")
    args = parser.parse_args()
    check_mapping_options(parser, args)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    mapping_folder, query_folder = prepare(args.out, args.data, args.block)
    query = load_scene(query_folder)
    results_path = args.out / "sparse.json"
    earlier = json.loads(results_path.read_text()) if results_path.is_file() else []
    rows = [{"seed": 0} | row for row in earlier]  # rows from before --seed existed used seed 0
    for rate in args.rates:
        mapping = load_scene(mapping_folder, frames=f"every:{rate}")
        for prior in args.priors:
            config = config_from_preset(args.preset, prior=prior, iterations=args.iterations, seed=args.seed,
                                        buffer_size=args.buffer_size, short_side=args.short_side)
            suffix = f"-seed{config.seed}" if config.seed else ""
            suffix += "" if args.buffer_size is None else f"-buffer{config.buffer_size}"
            suffix += "" if args.short_side is None else f"-short{config.short_side}"
            map_path = args.out / f"sparse-{rate}-{prior}-{config.iterations}{suffix}.map.pt"
            start = time.perf_counter()
            map_scene(mapping, map_path, config)
            minutes = (time.perf_counter() - start) / 60
            summary = localize_scene(map_path, query, LocalizeConfig()).summary
            depth = evaluate_depth(map_path, mapping).map
            row = {"rate": rate, "frames": len(mapping), "prior": prior, "iterations": config.iterations}
            row |= {"seed": config.seed, "map_minutes": minutes}
            row |= {"buffer_size": config.buffer_size, "short_side": config.short_side}
            row |= {"5cm5deg": summary.percent_within["5cm/5deg"], "10cm5deg": summary.percent_within["10cm/5deg"]}
            row |= depth
            rows = [r for r in rows if _key(r) != _key(row)] + [row]
            write_text_atomically(results_path, json.dumps(rows, indent=2))
            print(json.dumps(row), flush=True)
    header = ["every", "frames", "prior", "iterations", "buffer", "short side", "seed", "map min"]
    header += ["5cm/5deg %", "10cm/5deg %"]
    header += ["Abs Rel", "Sq Rel", "RMSE", "RMSE log", "d<1.25", "d<1.25^2", "d<1.25^3"]
    print("\n| " + " | ".join(header) + " |\n" + "|---" * len(header) + "|")
    for r in sorted(rows, key=lambda r: (r["iterations"], r["rate"], PRIORS.index(r["prior"]), r["seed"])):
        buffer_size, short_side = _key(r)[-2:]
        cells = [str(r["rate"]), str(r["frames"]), r["prior"], str(r["iterations"]), f"{buffer_size / 1e6:g}M"]
        cells += [str(short_side), str(r["seed"])]
        cells += [f"{r[k]:.1f}" for k in ("map_minutes", "5cm5deg", "10cm5deg")]
        cells += [f"{r[k]:.3f}" for k in ("abs_rel", "sq_rel", "rmse", "rmse_log")]
        cells += [f"{100 * r[k]:.1f}" for k in ("delta1", "delta2", "delta3")]
        print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
