"""Per-image global descriptors for GLACE: read from a features.npy, or pooled from our encoder."""
