"""A video file as unposed input for `reconstruct`: the frames chosen, extracted once.

Every command reads a frame from an image file, so the frames a selection keeps (`--frames
every:K`, numbered from 0 in decoding order) are decoded and written as JPEG (quality 95)
to VIDEO.frames/frame-NNNNNN.jpg beside the video; the others are never converted or
written. Decoding is one sequential pass up to the last frame needed (seeking lands on
key frames in many codecs, so a seek does not name a frame reliably). The folder is a
cache: later runs reuse the frames it has and decode only the missing ones; a stamp
(the video's size and modification time) ties it to the video, and a changed video
empties it. The frames' intrinsics are a guess (ACE0's 0.7 x the diagonal, see
image_folder.py): the scene says it is uncalibrated.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from scrpriors.atomic import write_atomically, write_text_atomically
from scrpriors.data.image_folder import initial_intrinsics
from scrpriors.data.images import image_size
from scrpriors.data.scene import DatasetError, Frame, Scene
from scrpriors.progress import progress

logger = logging.getLogger(__name__)

VIDEO_SUFFIXES = (".mp4", ".mov", ".avi", ".mkv", ".m4v", ".webm", ".mpg", ".mpeg", ".wmv")
JPEG_QUALITY = 95
STAMP = "source.json"


def is_video_file(path: Path) -> bool:
    return path.is_file() and path.suffix.lower() in VIDEO_SUFFIXES


def frames_folder(video: Path) -> Path:
    return video.with_name(f"{video.name}.frames")


def _open(video: Path) -> cv2.VideoCapture:
    capture = cv2.VideoCapture(str(video))
    if not capture.isOpened():
        raise DatasetError(f"{video}: not a video OpenCV can decode (expected {', '.join(VIDEO_SUFFIXES)})")
    return capture


def frame_count(video: Path) -> int:
    """Number of frames: the container's statement, or counted by decoding where it has none."""
    capture = _open(video)
    try:
        count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
        if count <= 0:
            count = 0
            while capture.grab():
                count += 1
    finally:
        capture.release()
    if count == 0:
        raise DatasetError(f"{video}: holds no decodable frame")
    return count


def _frame_name(index: int, count: int) -> str:
    return f"frame-{index:0{max(6, len(str(count - 1)))}d}.jpg"


def _stamp(video: Path) -> dict:
    stat = video.stat()
    return {"video": video.name, "bytes": stat.st_size, "mtime_ns": stat.st_mtime_ns}


def _prepare_cache(video: Path, cache: Path) -> None:
    """Make `cache` hold frames of this very video: empty it when its stamp is another's."""
    stamp_path, stamp = cache / STAMP, _stamp(video)
    try:
        if json.loads(stamp_path.read_text()) == stamp:
            return
    except (OSError, ValueError):
        pass  # no stamp, or an unreadable one: the frames there cannot be trusted
    try:
        cache.mkdir(exist_ok=True)
        stale = sorted(cache.glob("frame-*.jpg"))
        if stale:
            logger.info("%s: %d frames of an earlier version of %s removed", cache, len(stale), video.name)
        for path in stale:
            path.unlink()
        write_text_atomically(stamp_path, json.dumps(stamp) + "\n")
    except OSError as error:
        raise DatasetError(
            f"{cache}: cannot keep the video's frames here ({error}); the frames of {video.name} are written "
            "beside it, so copy the video to a folder you can write to"
        ) from error


def _write_jpeg(path: Path, bgr_hw3: np.ndarray) -> None:
    ok, encoded = cv2.imencode(".jpg", bgr_hw3, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise OSError(f"{path}: could not encode the frame as JPEG")
    path.write_bytes(encoded.tobytes())


def _extract(video: Path, paths: dict[int, Path]) -> None:
    """Decode the video up to the last index of `paths` and write those frames there."""
    capture = _open(video)
    last = max(paths)
    logger.info("%s: extracting %d frames to %s", video, len(paths), frames_folder(video))
    bar = progress(last + 1, f"decoding {video.name}", "frame")
    try:
        for index in range(last + 1):
            if not capture.grab():
                break
            bar.update()
            if index in paths:
                ok, bgr = capture.retrieve()
                if ok:
                    write_atomically(paths[index], lambda tmp, bgr=bgr: _write_jpeg(tmp, bgr))
    finally:
        bar.close()
        capture.release()


def read_video(video: Path, select: Callable[[int], list[int]]) -> Scene:
    """The frames `select(frame count)` chooses, as images in the cache folder, extracted
    where missing; frames the container counts but that do not decode are left out."""
    video = Path(video)
    count = frame_count(video)
    indices = select(count)
    cache = frames_folder(video)
    _prepare_cache(video, cache)
    paths = {index: cache / _frame_name(index, count) for index in indices}
    missing = {index: path for index, path in paths.items() if not path.is_file()}
    if missing:
        _extract(video, missing)
    present = [index for index in indices if paths[index].is_file()]
    if len(present) < len(indices):
        lost = sorted(set(indices) - set(present))
        logger.warning(
            "%s: %d of the %d selected frames (first %d) did not decode, although the video states %d frames; "
            "they are left out", video, len(lost), len(indices), lost[0], count,
        )
    if not present:
        raise DatasetError(f"{video}: none of the {len(indices)} selected frames could be decoded")
    frames = []
    for index in present:
        path = paths[index]
        frames.append(Frame(name=path.name, image_path=path, intrinsics=initial_intrinsics(*image_size(path))))
    return Scene(video, tuple(frames), calibrated=False)
