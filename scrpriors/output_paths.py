"""Checking, before any long work starts, that an output path can be written."""

from __future__ import annotations

import tempfile
from pathlib import Path


def _check_can_create_in(path: Path, what: str) -> None:
    """Refuse `path` when its nearest existing ancestor is not a folder this process can write in."""
    ancestor = path.parent
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise NotADirectoryError(f"{path}: cannot write {what} there, {ancestor} is a file and not a folder")
    _check_writable(ancestor, path, what)


def _check_writable(folder: Path, path: Path, what: str) -> None:
    try:
        tempfile.TemporaryFile(dir=folder).close()
    except OSError as error:
        raise PermissionError(
            f"{path}: cannot write {what} there, {folder} is not writable ({error.strerror})"
        ) from error


def check_output_file(path: Path, what: str) -> Path:
    """`path` as a file to write (or overwrite) named `what` in messages, e.g. 'the map'."""
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{path}: is a folder; give {what} a file path instead")
    _check_can_create_in(path, what)
    return path


def check_new_folder(path: Path, what: str) -> Path:
    """`path` as a folder to create, named `what` in messages; it must not exist yet."""
    path = Path(path)
    if path.exists():
        raise FileExistsError(f"{path}: already exists; choose a new folder for {what}")
    _check_can_create_in(path, what)
    return path


def check_output_folder(path: Path, what: str) -> Path:
    """`path` as a folder to write `what` in; one that exists is written into (and reused)."""
    path = Path(path)
    if path.is_dir():
        _check_writable(path, path, what)
    elif path.exists():
        raise NotADirectoryError(f"{path}: is a file; give {what} a folder path instead")
    else:
        _check_can_create_in(path, what)
    return path
