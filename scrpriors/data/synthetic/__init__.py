"""Procedural indoor scenes with exact geometry: rooms, furniture, textures, trajectories.

Needs the `synthetic` extra (trimesh, embreex, scikit-image).
"""
