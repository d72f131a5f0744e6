"""Scenes, frames and the readers and writers of the dataset formats."""

from scrpriors.data.loader import load_scene
from scrpriors.data.scene import DatasetError, DepthSource, Frame, Scene

__all__ = ["DatasetError", "DepthSource", "Frame", "Scene", "load_scene"]
