"""The `scrpriors benchmark` subcommand: its options, and the call of the sweep."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from scrpriors.benchmark.config import BenchmarkConfig
from scrpriors.cli_config import add_config_options, config_overrides

DESCRIPTION = (
    "Run every combination of the scenes, methods (ace, glace, ensemble, reconstruct), priors, seeds and "
    "frame subsamples of SPEC (a TOML file, docs/formats.md 'Benchmark spec') as the stage chain a user would run: "
    "map + localize + evaluate-depth, or reconstruct + evaluate-poses. Each run computes in OUT/runs/RUN_ID/ and "
    "writes its result.json last; run the same command again after an interruption and finished runs are skipped "
    "(an unfinished map or reconstruction resumes). Writes OUT/results.md and OUT/results.csv (mean and "
    "standard error over seeds, and the paired difference of each prior to 'none') and OUT/accuracy.png. "
    "--backend ray runs each run as a Ray task (pip install \"scrpriors[ray]\"): every node of the cluster must "
    "see OUT and the scene folders at the same paths (a shared file system), since each task writes its run "
    "folder itself; files named in option tables must be absolute paths there too. The spec, its options, "
    "its scenes and the backend are all checked before any run starts."
)


def add_benchmark(commands: argparse._SubParsersAction) -> None:
    """The `benchmark` subparser, for `cli._build_parser`."""
    benchmark = commands.add_parser(
        "benchmark",
        help="sweep scenes x methods x priors x seeds, resumably, into one table with plots",
        description=DESCRIPTION,
    )
    benchmark.add_argument("spec", type=Path, metavar="SPEC", help="the sweep's spec, a TOML file")
    benchmark.add_argument(
        "--out", type=Path, help="folder of the runs and results, reused by a rerun (default: runs/SPEC-NAME)"
    )
    add_config_options(benchmark, BenchmarkConfig)
    benchmark.set_defaults(run=run_benchmark_command)


def run_benchmark_command(args: argparse.Namespace) -> None:
    import torch

    from scrpriors.benchmark.sweep import run_benchmark
    from scrpriors.mapping.config import default_preset

    config = replace(BenchmarkConfig(), **config_overrides(args, BenchmarkConfig))
    out = args.out or Path("runs") / args.spec.stem
    result = run_benchmark(args.spec, out, config, default_preset(torch.cuda.is_available()))
    print(result.files[0].read_text())
    print(f"{result.runs} runs ({result.runs - result.executed} finished before, {result.executed} run now); "
          f"written to {', '.join(str(path) for path in result.files)}")
