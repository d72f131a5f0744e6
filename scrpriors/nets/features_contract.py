"""What every encoder (the network, ACE's weights, dense SIFT) gives the heads: one
FEATURE_DIM-wide feature per OUTPUT_STRIDE x OUTPUT_STRIDE cell of a grayscale image
normalised as ACE normalises it."""

OUTPUT_STRIDE = 8
FEATURE_DIM = 512
IMAGE_MEAN = 0.4
IMAGE_STD = 0.25
"""Grayscale in [0, 1] is normalised as (x - IMAGE_MEAN) / IMAGE_STD, as ACE does."""
