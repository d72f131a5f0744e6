"""Procedural indoor scenes with exact geometry: rooms, furniture, textures, trajectories."""
