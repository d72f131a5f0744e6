"""The sweep's table: per scene, method, subsample and prior, each figure's mean and standard
error over seeds, and the paired difference against prior 'none' on the same seeds."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from scrpriors.benchmark.metrics import METRICS

BASELINE = "none"
"""The prior every other is compared with."""


@dataclass(frozen=True)
class Estimate:
    mean: float
    standard_error: float | None
    """sd / sqrt(n) with the n - 1 sd; None from one value."""
    count: int


@dataclass(frozen=True)
class Cell:
    value: Estimate
    versus_baseline: Estimate | None
    """This prior minus 'none', seed by seed, over the seeds both have; None for 'none' itself
    or when no seed has both."""


@dataclass(frozen=True)
class Row:
    scene: str
    method: str
    subsample: str
    prior: str
    seeds: int
    """Finished runs (seeds) the row summarises."""
    cells: dict[str, Cell]
    """Metric key -> cell, for the figures this row's runs report."""


def estimate(values: list[float]) -> Estimate | None:
    """Mean and standard error of `values`; None without any."""
    if not values:
        return None
    array = np.asarray(values, dtype=np.float64)
    error = float(array.std(ddof=1) / math.sqrt(len(array))) if len(array) > 1 else None
    return Estimate(float(array.mean()), error, len(array))


def _by_seed(results: list[dict[str, Any]], key: str) -> dict[int, float]:
    """Seed -> value of figure `key`, for the runs that report it."""
    return {r["seed"]: r["metrics"][key] for r in results if r["metrics"].get(key) is not None}


def summarise(results: list[dict[str, Any]], groups: list[tuple[str, str, str, str]]) -> list[Row]:
    """One row per (scene, method, subsample, prior) of `groups` (in that order) that has a
    finished run among `results`."""
    members: dict[tuple, list[dict[str, Any]]] = {}
    for result in results:
        members.setdefault((result["scene"], result["method"], result["subsample"], result["prior"]), []).append(result)
    rows = []
    for group in groups:
        runs = members.get(group, [])
        if not runs:
            continue
        scene, method, subsample, prior = group
        baseline = members.get((scene, method, subsample, BASELINE), []) if prior != BASELINE else []
        cells = {}
        for metric in METRICS:
            values = _by_seed(runs, metric.key)
            if not values:
                continue
            reference = _by_seed(baseline, metric.key)
            paired = [values[seed] - reference[seed] for seed in sorted(values) if seed in reference]
            cells[metric.key] = Cell(estimate([values[seed] for seed in sorted(values)]), estimate(paired))
        rows.append(Row(scene, method, subsample, prior, len(runs), cells))
    return rows
