"""Relocalization: camera poses of query images from predicted scene coordinates."""
