"""`benchmark`: every run of a spec that has not finished, on a backend, then the table of all
of them. Everything is checked (spec, options, scenes, backend) before anything is written."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from scrpriors.benchmark.backends import make_backend
from scrpriors.benchmark.config import BenchmarkConfig
from scrpriors.benchmark.execute import read_result
from scrpriors.benchmark.report import write_report
from scrpriors.benchmark.results import Row, summarise
from scrpriors.benchmark.runs import check_weight_files, plan_runs
from scrpriors.benchmark.scenes import check_scenes
from scrpriors.benchmark.spec import read_spec
from scrpriors.output_paths import check_output_folder


@dataclass(frozen=True)
class BenchmarkResult:
    runs: int
    executed: int
    """Runs computed by this call; the others had finished before."""
    rows: list[Row]
    files: list[Path]
    """results.md, results.csv, accuracy.png and the spec's copy."""


def run_benchmark(spec_path: Path, out: Path, config: BenchmarkConfig, preset: str) -> BenchmarkResult:
    """Run the sweep of the spec `spec_path` into `out` (runs in OUT/runs/RUN_ID/, those
    finished before skipped), with `preset` where the spec names none; write its table."""
    spec = read_spec(spec_path)
    runs = plan_runs(spec, preset)
    check_scenes(spec.source, runs)
    check_weight_files(spec.source, runs)
    out = check_output_folder(Path(out), "the benchmark")
    finished = {run.id: result for run in runs if (result := read_result(out, run)) is not None}
    pending = [run for run in runs if run.id not in finished]
    backend = make_backend(config.backend, config.address, config.cpus_per_run, pending)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    computed = dict(zip([run.id for run in pending], backend.run(pending, out), strict=True))
    results = [finished.get(run.id) or computed[run.id] for run in runs]
    groups = [(s.name, m.name, subsample, prior) for s in spec.scenes for m in spec.methods
              for subsample in spec.subsample for prior in spec.priors]
    rows = summarise(results, groups)
    return BenchmarkResult(len(runs), len(pending), rows, write_report(out, rows, spec.source))
