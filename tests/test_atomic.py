import os
import stat

import pytest

from scrpriors.atomic import atomic_folder, write_atomically, write_text_atomically


@pytest.fixture
def umask_022():
    previous = os.umask(0o022)
    yield
    os.umask(previous)


def test_written_file_has_the_umask_permissions(tmp_path, umask_022):
    path = write_text_atomically(tmp_path / "results.json", "{}")
    assert stat.S_IMODE(path.stat().st_mode) == 0o644


def test_finished_folder_has_the_umask_permissions(tmp_path, umask_022):
    with atomic_folder(tmp_path / "scene") as staging:
        (staging / "a.txt").write_text("a")
    assert stat.S_IMODE((tmp_path / "scene").stat().st_mode) == 0o755


def test_failed_write_leaves_nothing(tmp_path):
    def fail(tmp):
        tmp.write_text("half")
        raise RuntimeError("interrupted")

    with pytest.raises(RuntimeError):
        write_atomically(tmp_path / "map.pt", fail)
    assert list(tmp_path.iterdir()) == []


def test_work_folder_drops_a_killed_writers_temp_files_and_another_runs_state(tmp_path):
    from scrpriors.resumable import WorkFolder

    work = WorkFolder(tmp_path / "out", "run A")
    work.save("state.pt", {"round": 3})
    (work.folder / ".state.pt.x1y2.tmp").write_bytes(b"")
    again = WorkFolder(tmp_path / "out", "run A")
    assert again.load("state.pt") == {"round": 3} and not list(again.folder.glob("*.tmp"))
    other = WorkFolder(tmp_path / "out", "run B")
    assert other.load("state.pt") is None
