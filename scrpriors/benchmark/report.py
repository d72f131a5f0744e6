"""The sweep's table as OUT/results.md and OUT/results.csv (the same rows and figures), and
OUT/accuracy.png: accuracy per scene, method and prior."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np

from scrpriors.atomic import write_text_atomically
from scrpriors.benchmark.metrics import ACCURACY, METRICS, Metric
from scrpriors.benchmark.results import BASELINE, Estimate, Row
from scrpriors.eval.figures import pyplot, save_figure

RESULTS_MD, RESULTS_CSV, FIGURE, SPEC_COPY = "results.md", "results.csv", "accuracy.png", "spec.toml"
KEY_COLUMNS = ("scene", "method", "frames", "prior", "seeds")


def _shown(rows: list[Row]) -> list[Metric]:
    """The figures some row reports, in METRICS order."""
    return [m for m in METRICS if any(m.key in row.cells for row in rows)]


def _number(value: float, decimals: int, signed: bool = False) -> str:
    if not math.isfinite(value):
        return str(value)
    return f"{value:+.{decimals}f}" if signed else f"{value:.{decimals}f}"


def _estimate_text(estimate: Estimate, decimals: int, signed: bool = False) -> str:
    text = _number(estimate.mean, decimals, signed)
    if estimate.standard_error is not None:
        text += f" ± {_number(estimate.standard_error, decimals)}"
    return text


def _keys(row: Row) -> list[str]:
    return [row.scene, row.method, row.subsample, row.prior, str(row.seeds)]


def markdown_table(rows: list[Row], title: str) -> str:
    """The table with each cell 'mean ± se (difference to none ± se)'."""
    shown = _shown(rows)
    lines = [
        f"# {title}",
        "",
        "Mean ± standard error over seeds; in brackets, the paired difference to prior `none` (same scene, method, "
        "frames and seed) ± its standard error. Relocalization methods: the queries' pose accuracy and the mapping "
        "frames' depth; `reconstruct`: registration and the pose accuracy of all its images.",
        "",
        "| " + " | ".join(list(KEY_COLUMNS) + [m.label for m in shown]) + " |",
        "|---" * (len(KEY_COLUMNS) + len(shown)) + "|",
    ]
    for row in rows:
        cells = []
        for metric in shown:
            cell = row.cells.get(metric.key)
            if cell is None:
                cells.append("-")
                continue
            text = _estimate_text(cell.value, metric.decimals)
            if cell.versus_baseline is not None:
                text += f" ({_estimate_text(cell.versus_baseline, metric.decimals, signed=True)})"
            cells.append(text)
        lines.append("| " + " | ".join(_keys(row) + cells) + " |")
    return "\n".join(lines) + "\n"


def _plain(value: float | None) -> str:
    return "" if value is None else repr(value)


def csv_table(rows: list[Row]) -> str:
    """The table with four columns per figure: KEY, KEY_se, KEY_vs_none, KEY_vs_none_se (empty where none)."""
    shown = _shown(rows)
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    suffixes = ("", "_se", f"_vs_{BASELINE}", f"_vs_{BASELINE}_se")
    writer.writerow(list(KEY_COLUMNS) + [m.key + suffix for m in shown for suffix in suffixes])
    for row in rows:
        values = []
        for metric in shown:
            cell = row.cells.get(metric.key)
            value = None if cell is None else cell.value
            difference = None if cell is None else cell.versus_baseline
            for estimate in (value, difference):
                values += ["", ""] if estimate is None else [_plain(estimate.mean), _plain(estimate.standard_error)]
        writer.writerow(_keys(row) + values)
    return buffer.getvalue()


def accuracy_figure(rows: list[Row], path: Path) -> Path:
    """One panel per scene: a group of bars per method (and frames), one bar per prior, with
    its standard error."""
    plt = pyplot()
    plotted = [row for row in rows if ACCURACY in row.cells]
    scenes = list(dict.fromkeys(row.scene for row in plotted))
    priors = list(dict.fromkeys(row.prior for row in plotted))
    several_subsamples = len({row.subsample for row in plotted}) > 1
    figure, axes = plt.subplots(1, max(len(scenes), 1), figsize=(1.5 + 3.5 * max(len(scenes), 1), 3.8), squeeze=False)
    width = 0.8 / max(len(priors), 1)
    for axis, scene in zip(axes[0], scenes, strict=False):
        mine = [row for row in plotted if row.scene == scene]
        groups = list(dict.fromkeys((row.method, row.subsample) for row in mine))
        for p, prior in enumerate(priors):
            cells = {(row.method, row.subsample): row.cells[ACCURACY].value for row in mine if row.prior == prior}
            at = [g for g, group in enumerate(groups) if group in cells]
            means = [cells[groups[g]].mean for g in at]
            errors = [cells[groups[g]].standard_error or 0.0 for g in at]
            axis.bar(np.array(at) + (p - (len(priors) - 1) / 2) * width, means, width, yerr=errors, capsize=3,
                     label=prior)
        names = [f"{method}\n{subsample}" if several_subsamples else method for method, subsample in groups]
        axis.set_xticks(range(len(groups)), names)
        axis.set(ylim=(0, 100), ylabel="within 5cm/5deg (%)", title=scene)
        axis.grid(axis="y", alpha=0.3)
    axes[0][0].legend(title="prior", fontsize="small")
    return save_figure(figure, path)


def write_report(out: Path, rows: list[Row], spec: Path) -> list[Path]:
    """results.md, results.csv, accuracy.png and a copy of the spec they come from, in `out`."""
    out = Path(out)
    written = [
        write_text_atomically(out / RESULTS_MD, markdown_table(rows, f"Benchmark {spec.name}")),
        write_text_atomically(out / RESULTS_CSV, csv_table(rows)),
        accuracy_figure(rows, out / FIGURE),
        write_text_atomically(out / SPEC_COPY, spec.read_text()),
    ]
    return written
