"""A mapping round's record, and ACE0's rule for when the rounds stop."""

from __future__ import annotations

from dataclasses import dataclass

STOP_PERCENT = 99
MIN_GAIN_PERCENT = 1
"""ACE0's stopping rule: all but 1 % registered, or less than 1 % gained over the best round."""


def nearly_all(registered: int, images: int) -> bool:
    """All but 1 % registered: no round is left to add an image."""
    return 100 * registered >= STOP_PERCENT * images


def rounds_over(registered: int, best_registered: int, images: int, number: int, max_rounds: int) -> bool:
    """ACE0's stopping rule after round `number`, in whole images and percent so that float
    rounding cannot decide it (9 - 8 of 100 images is a gain of 1 %, yet 0.09 - 0.08 < 0.01)."""
    return (
        nearly_all(registered, images)
        or 100 * (registered - best_registered) < MIN_GAIN_PERCENT * images
        or number >= max_rounds
        or registered == 0
    )


@dataclass
class RoundRecord:
    round: int
    """0 for the seed."""
    mapped: int
    """Images mapped in this round."""
    registered: int
    """Images the next round would map: above --registration-confidence after it, or held (COLMAP's)."""
    focal: float
    """Focal length of the first image after it, original pixels."""
    iterations: int
    seconds: float
