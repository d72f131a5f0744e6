"""Relocalization accuracy: pose errors summarised as ACE reports them."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

THRESHOLDS = ((0.10, 5.0), (0.05, 5.0), (0.02, 2.0), (0.01, 1.0))
"""(metres, degrees) pairs reported, as in ACE."""


def threshold_label(metres: float, degrees: float) -> str:
    return f"{round(metres * 100)}cm/{degrees:g}deg"


@dataclass(frozen=True)
class AccuracySummary:
    count: int
    percent_within: dict[str, float]
    """Label such as '5cm/5deg' -> percentage of queries within both thresholds."""
    median_translation_m: float
    median_rotation_deg: float

    def lines(self) -> list[str]:
        rows = [f"{label}: {value:.1f}%" for label, value in self.percent_within.items()]
        rows.append(
            f"median error: {self.median_translation_m * 100:.1f} cm, {self.median_rotation_deg:.2f} deg "
            f"({self.count} queries)"
        )
        return rows


def summarise(rotation_errors_deg: np.ndarray, translation_errors_m: np.ndarray) -> AccuracySummary:
    """Failed queries count with infinite error."""
    r = np.asarray(rotation_errors_deg, dtype=np.float64)
    t = np.asarray(translation_errors_m, dtype=np.float64)
    within = {
        threshold_label(metres, degrees): float(100.0 * np.mean((t < metres) & (r < degrees))) if r.size else 0.0
        for metres, degrees in THRESHOLDS
    }
    return AccuracySummary(
        int(r.size),
        within,
        float(np.median(t)) if t.size else float("nan"),
        float(np.median(r)) if r.size else float("nan"),
    )
