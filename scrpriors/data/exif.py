"""The focal length a photograph's EXIF states, in pixels, as COLMAP reads it: the 35 mm
equivalent focal length over the 36 mm width of a full frame, times the long side."""

from __future__ import annotations

from pathlib import Path

from PIL import Image

EXIF_IFD = 0x8769
FOCAL_LENGTH_IN_35MM_FILM = 0xA405
FULL_FRAME_WIDTH_MM = 36.0


def exif_focal_px(path: Path) -> float | None:
    """The focal length in pixels of the image as stored, or None without a usable EXIF value."""
    try:
        with Image.open(path) as image:
            width, height = image.size
            focal_35mm = image.getexif().get_ifd(EXIF_IFD).get(FOCAL_LENGTH_IN_35MM_FILM)
    except (OSError, ValueError):
        return None
    if not isinstance(focal_35mm, (int, float)) or not focal_35mm > 0:
        return None
    return float(focal_35mm) / FULL_FRAME_WIDTH_MM * max(width, height)
